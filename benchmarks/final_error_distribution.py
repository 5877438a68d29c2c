"""How far from the goal a trained policy's episodes end: the distribution behind a success rate.

A success rate counts the episodes that end within the task's threshold; two
policies (or two versions of a task) with the same mean final distance can
have very different success rates when their final distances sit just above
or just below the threshold. This reloads a finished run's final weights,
replays the trainer's final evaluation (the same seeded episodes, so its
success rate must equal the run's ``final.json``: printed side by side as a
check) and reports the quantiles of the per-episode final distance and the
fraction of episodes ending within each of ``--within``::

    python benchmarks/final_error_distribution.py runs/main/DClawTurn/gofar_paper/seed0 \
        --within 0.1 0.2 0.3 0.5
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from torchrl_gofar.evaluation import evaluate
from torchrl_gofar.training import load_trained


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "run_dirs", nargs="+", help="finished run directories (config.yaml, final.json)"
    )
    parser.add_argument("--within", type=float, nargs="+", default=[0.1, 0.2, 0.3, 0.5])
    parser.add_argument(
        "--episodes", type=int, default=None, help="default: the run's final_episodes"
    )
    args = parser.parse_args()
    torch.set_num_threads(1)
    for run_dir in map(Path, args.run_dirs):
        final = run_dir / "final.json"
        if not final.exists():
            parser.error(f"{run_dir} has no final.json: not a finished run")
        with load_trained(run_dir) as t:
            e = t.cfg["eval"]
            episodes = args.episodes or e["final_episodes"]
            with torch.no_grad():  # the trainer's final evaluation: same seed, same batching
                result = evaluate(
                    t.algorithm.policy,
                    t.task.name,
                    episodes=episodes,
                    seed=e["seed"],
                    gamma=t.cfg["algorithm"]["gamma"],
                    num_envs=e["num_envs"],
                )
        d = result.final_distance.to(torch.float64)
        q = torch.quantile(d, torch.tensor([0.1, 0.25, 0.5, 0.75, 0.9], dtype=torch.float64))
        recorded = json.loads(final.read_text())["metrics"]["success_rate"]
        print(
            f"{run_dir} ({t.task.name}, {result.episodes} episodes): success "
            f"{result.success.double().mean():.3f} (final.json {recorded:.3f}); final distance "
            f"mean {d.mean():.3f}, quantiles 10/25/50/75/90% "
            + " / ".join(f"{v:.3f}" for v in q.tolist())
        )
        print(
            "  within: "
            + ", ".join(f"<= {w:g}: {(d <= w).double().mean():.2f}" for w in args.within)
        )


if __name__ == "__main__":
    main()
