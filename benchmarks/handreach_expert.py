"""Success and speed of the scripted HandReach expert (and of random actions).

    python benchmarks/handreach_expert.py --episodes 200 --seed 0 --num-envs 2
    python benchmarks/handreach_expert.py --episodes 100 --contact-weight 0 --skip-random

Runs ``evaluate(policy, "HandReach", episodes=..., seed=..., num_envs=...)``
(episodes seeded ``seed + k`` per batched round) with one torch thread, and
reports the policy's own time per env step (wall and CPU time in
``policy(td)`` divided by the envs it acted for; on a shared machine the CPU
time is the steadier number). Options override :class:`HandReachExpert` arguments.
"""

from __future__ import annotations

import argparse
import time

import torch

from torchrl_gofar.data.experts.base import RandomPolicy
from torchrl_gofar.data.experts.hand_reach import HandReachExpert
from torchrl_gofar.evaluation import evaluate


class _Timed:
    """Wrap a policy, accumulating its wall time and the env steps it produced."""

    def __init__(self, policy) -> None:
        self.policy, self.seconds, self.cpu_seconds, self.steps = policy, 0.0, 0.0, 0

    def __call__(self, td):
        start, cpu_start = time.perf_counter(), time.process_time()
        out = self.policy(td)
        self.seconds += time.perf_counter() - start
        self.cpu_seconds += time.process_time() - cpu_start
        self.steps += max(1, td.batch_size.numel())
        return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--num-envs", type=int, default=2)
    parser.add_argument("--iterations", type=int, default=None)
    parser.add_argument("--clearance", type=float, default=None)
    parser.add_argument("--rtol", type=float, default=None)
    parser.add_argument("--contact-weight", type=float, default=None, help="0: no contact rows")
    parser.add_argument("--no-gravity", action="store_true", help="disable gravity compensation")
    parser.add_argument("--skip-random", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(1)
    options = {}
    if args.iterations is not None:
        options["iterations"] = args.iterations
    if args.clearance is not None:
        options["clearance"] = args.clearance
    if args.rtol is not None:
        options["rtol"] = args.rtol
    if args.contact_weight is not None:
        options["contact_weight"] = args.contact_weight
    if args.no_gravity:
        options["gravity_compensation"] = False
    policies = [("scripted expert", HandReachExpert(**options))]
    if not args.skip_random:
        policies.append(("random", RandomPolicy(20, generator=torch.Generator().manual_seed(0))))
    print(f"HandReach, {args.episodes} episodes, seed {args.seed}, {args.num_envs} envs\n")
    print(
        "| policy | success rate | final distance | policy ms / env step (wall, CPU) | total (s) |"
    )
    print("|---|---:|---:|---:|---:|")
    for label, policy in policies:
        timed = _Timed(policy)
        start = time.perf_counter()
        s = evaluate(
            timed, "HandReach", episodes=args.episodes, seed=args.seed, num_envs=args.num_envs
        ).summary()
        total = time.perf_counter() - start
        wall, cpu = (1000 * t / max(1, timed.steps) for t in (timed.seconds, timed.cpu_seconds))
        print(
            f"| {label} | {s['success_rate']:.3f} | {s['final_distance']:.4f} | "
            f"{wall:.2f}, {cpu:.2f} | {total:.0f} |"
        )


if __name__ == "__main__":
    main()
