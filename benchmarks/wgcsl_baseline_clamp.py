"""How much the public code's clamp of WGCSL's baseline would change the weights (not a test).

The public GoFAR code's WGCSL (``rl_modules/gcsl_agent.py``) clamps the
baseline ``v = Q(s, pi(s))`` of its advantage ``A = y - v`` to
``[-1/(1-gamma), 0]``; ``WGCSLLoss`` does not. This loads a trained run's
checkpoint, samples batches as the run did, and reports the fraction of
positive baselines and the mean relative change of the weights
``min(exp(A), max_weight)`` that the clamp would make::

    python benchmarks/wgcsl_baseline_clamp.py runs/main/FetchPush/wgcsl/seed0 --batches 10
"""

from __future__ import annotations

import argparse
import statistics

import torch
import yaml

from torchrl_gofar.training import load_trained


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", help="a finished WGCSL run directory (config.yaml, checkpoint)")
    parser.add_argument("--batches", type=int, default=10)
    args = parser.parse_args()
    torch.set_num_threads(1)
    cfg = yaml.safe_load(open(f"{args.run_dir}/config.yaml"))
    if cfg["algorithm"]["name"] != "wgcsl":
        parser.error(f"{args.run_dir} is a {cfg['algorithm']['name']} run, not wgcsl")
    with load_trained(args.run_dir) as t:
        update = t.update_count
        loss, gamma = t.algorithm.loss, cfg["algorithm"]["gamma"]
        low, cap = -1.0 / (1.0 - gamma), cfg["algorithm"]["max_weight"]
        positive, change, largest = [], [], []
        for _ in range(args.batches):
            td = t.replay_buffer.sample()
            with torch.no_grad():
                target = loss.td_target(td)
                action = loss._act(td, loss.actor_network_params, deterministic=True)
                v = loss._q(td, action, loss.qvalue_network_params)
                w = (target - v).exp().clamp(0, cap)
                w_clamped = (target - v.clamp(low, 0.0)).exp().clamp(0, cap)
            positive.append((v > 0).float().mean().item())
            change.append(((w - w_clamped).abs().mean() / w.mean()).item())
            largest.append(v.max().item())
    print(
        f"{args.run_dir} at update {update}, {args.batches} batches of "
        f"{cfg['batch_size']}: Q(s, pi(s)) > 0 for {statistics.mean(positive):.1%} "
        f"(largest {max(largest):.3f}); the clamp changes the weights by "
        f"{statistics.mean(change):.2%} of their mean"
    )


if __name__ == "__main__":
    main()
