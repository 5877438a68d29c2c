"""What a trained policy does with its actions on the dataset's states, beside the data's.

Methods that regress onto the data's actions (GoFAR, GCSL, WGCSL) can only weight what
the data did; an actor-critic (DDPG, AM) follows its critic's gradient wherever it
leads. On random data (uniform actions in ``[-1, 1]``) a weighted regression's target is
a weighted mean of random actions, close to zero unless the weights single out a few
transitions. For each finished run this loads ``checkpoints/last.pt`` and the run's
dataset and reports, on dataset transitions with their own goals, the mean ``|a|`` of
the evaluated (deterministic) policy's actions and of the data's, the share of action
components at the bounds (``|a| > 0.9``) and the mean ``||pi(s) - a||``::

    python benchmarks/policy_actions.py runs/main/DClawTurn/ddpg/seed0 \\
        runs/main/DClawTurn/gcsl/seed0 --samples 20000

Not a test: a diagnostic of checkpoints (one torch thread; seconds per run).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_gofar.training import load_trained

SATURATED = 0.9


def _actions(run_dir: Path, samples: int, seed: int) -> tuple[str, torch.Tensor, torch.Tensor]:
    """The run's algorithm, its policy's actions and the data's on ``samples`` transitions."""
    with load_trained(run_dir) as t:
        data = t.dataset.data
        gen = torch.Generator().manual_seed(seed)
        rows = torch.randint(0, data.shape[0], (samples,), generator=gen)
        batch = data.select("observation", "desired_goal", "action")[rows]
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            pi = t.algorithm.policy(batch.clone(False)).get("action")
    return t.cfg["algorithm"]["name"], pi, batch.get("action")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dirs", type=Path, nargs="+", help="finished runs (config, checkpoint)")
    parser.add_argument("--samples", type=int, default=20000, help="dataset transitions to score")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(
        "| run | algorithm | success | policy mean abs(a) | data mean abs(a) "
        f"| policy share abs(a) > {SATURATED} | data share | mean norm(pi(s) - a) |"
    )
    print("|---|---|---:|---:|---:|---:|---:|---:|")
    for run_dir in args.run_dirs:
        final_path = run_dir / "final.json"
        if not final_path.is_file():
            parser.error(f"{run_dir} has no final.json: the run is not finished")
        success = json.loads(final_path.read_text())["metrics"]["success_rate"]
        algorithm, pi, a = _actions(run_dir, args.samples, args.seed)
        print(
            f"| {run_dir} | {algorithm} | {success:.2f} "
            f"| {pi.abs().mean():.3f} | {a.abs().mean():.3f} "
            f"| {(pi.abs() > SATURATED).float().mean():.1%} "
            f"| {(a.abs() > SATURATED).float().mean():.1%} "
            f"| {(pi - a).norm(dim=-1).mean():.2f} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
