"""Success of the scripted experts (and of random actions) over many seeds.

    python benchmarks/expert_success.py                    # 200 episodes per task
    python benchmarks/expert_success.py --tasks FetchPush --episodes 500
    # a policy that does nothing (zero actions) on a trainer's final evaluation episodes:
    # what a collapsed policy scores (the episodes whose goal is met from the start)
    python benchmarks/expert_success.py --tasks FetchPush --policies zero --episodes 100 --seed 1000

Episodes are seeded ``seed + k`` per batched round (see ``evaluate``), so the
table is reproducible. Prints a Markdown table for ``docs/data.md``.
"""

from __future__ import annotations

import argparse
import time

import torch

from torchrl_gofar.data.experts import EXPERT_TASKS
from torchrl_gofar.data.experts.base import ActionFunctionPolicy, RandomPolicy, scripted_expert
from torchrl_gofar.envs import get_task
from torchrl_gofar.evaluation import evaluate

POLICIES = ("expert", "random", "zero")


def _zero_actions(observation: torch.Tensor, goal: torch.Tensor, action_dim: int) -> torch.Tensor:
    return observation.new_zeros((*observation.shape[:-1], action_dim))


def _policy(label: str, task: str, action_dim: int):
    if label == "expert":
        return scripted_expert(task)
    if label == "random":
        return RandomPolicy(action_dim)
    return ActionFunctionPolicy(lambda o, g: _zero_actions(o, g, action_dim))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=list(EXPERT_TASKS))
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--num-envs", type=int, default=2)
    parser.add_argument(
        "--policies",
        nargs="+",
        choices=POLICIES,
        default=["expert", "random"],
        help="expert: the task's scripted expert; random: uniform actions; zero: no action",
    )
    args = parser.parse_args()
    print(f"{args.episodes} episodes per policy, seed {args.seed}, {args.num_envs} envs\n")
    print("| task | policy | success rate | final distance | discounted return | time (s) |")
    print("|---|---|---:|---:|---:|---:|")
    for name in args.tasks:
        task = get_task(name)
        for label in args.policies:
            policy = _policy(label, name, task.action_dim)
            start = time.perf_counter()
            s = evaluate(
                policy, name, episodes=args.episodes, seed=args.seed, num_envs=args.num_envs
            ).summary()
            print(
                f"| {name} | {label} | {s['success_rate']:.3f} ± {s['success_rate_std']:.3f} "
                f"| {s['final_distance']:.3f} ± {s['final_distance_std']:.3f} "
                f"| {s['discounted_return']:.2f} ± {s['discounted_return_std']:.2f} "
                f"| {time.perf_counter() - start:.0f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
