"""How far bf16 training drifts from fp32, next to the drift float rounding alone causes (not a test).

    python benchmarks/bf16_drift.py --dataset datasets/FetchPush-mix-300k --updates 400

Three GoFAR runs from the same initial weights and the same batches (same
seed): fp32, bf16 (``precision=bf16``), and an fp32 control whose initial
weights are perturbed by 1e-7 (relative, per element) -- the size of one
float32 rounding. After ``--updates`` updates it prints, per network, the
relative L2 distance ``||w - w_fp32|| / ||w_fp32||`` of the bf16 run and of
the control. GoFAR's training amplifies any perturbation (Adam at lr 1e-3 on
a dual objective), so the control is the yardstick: bf16 matters if it
drifts far more than rounding does *and* the full-length runs differ in
success (docs/performance.md has both).
"""

from __future__ import annotations

import argparse
import tempfile

import torch

from torchrl_gofar.training import Trainer

NETWORKS = {
    "actor": "loss.actor_network_params",
    "value": "loss.value_network_params",
    "discriminator": "discriminator_loss.discriminator_network_params",
}


def run(cfg: dict, updates: int, perturb: float = 0.0) -> dict[str, torch.Tensor]:
    trainer = Trainer(cfg, log=lambda *_: None)
    if perturb:
        g = torch.Generator().manual_seed(12345)
        with torch.no_grad():
            for p in trainer.algorithm.parameters():
                p.mul_(1 + perturb * torch.randn(p.shape, generator=g))
    torch.manual_seed(0)
    for k in range(updates):
        trainer.stepper(k)
    return {k: v.clone() for k, v in trainer.algorithm.state_dict().items()}


def distance(a: dict, b: dict, prefix: str) -> float:
    keys = [k for k in a if k.startswith(prefix) and "normalizer" not in k and "target" not in k]
    num = sum(float((a[k] - b[k]).pow(2).sum()) for k in keys)
    den = sum(float(a[k].pow(2).sum()) for k in keys)
    return (num / den) ** 0.5


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", required=True)
    parser.add_argument("--task", default="FetchPush")
    parser.add_argument("--algorithm", default="gofar")
    parser.add_argument("--updates", type=int, default=400)
    args = parser.parse_args()
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as root:
        base = {
            "algorithm": {"name": args.algorithm},
            "task": {"name": args.task},
            "dataset": {"path": args.dataset, "verify": False},
            "log": {"backend": "none"},
            "progress": False,
        }
        fp32 = run({**base, "run_dir": f"{root}/a"}, args.updates)
        bf16 = run({**base, "run_dir": f"{root}/b", "precision": "bf16"}, args.updates)
        control = run({**base, "run_dir": f"{root}/c"}, args.updates, perturb=1e-7)
    print(f"{args.algorithm}, {args.updates} updates, relative L2 distance from the fp32 run:\n")
    print("| network | bf16 | fp32, init perturbed by 1e-7 |")
    print("|---|---|---|")
    for name, prefix in NETWORKS.items():
        if any(k.startswith(prefix) for k in fp32):
            print(
                f"| {name} | {distance(fp32, bf16, prefix):.2%} | "
                f"{distance(fp32, control, prefix):.2%} |"
            )


if __name__ == "__main__":
    main()
