"""Relabeled samples/s: HindsightRelabel on a TensorDictReplayBuffer vs HERReplayBuffer.

Both buffers hold the same synthetic FetchPush-sized dataset (obs 25, goal 3,
action 4, 50-step episodes) in memory and relabel with the "future" strategy
at the same ratio, recomputing the Fetch reward. Run:

    python benchmarks/relabel_throughput.py                     # 1M transitions
    python benchmarks/relabel_throughput.py --transitions 200000 --batch-sizes 512

Each figure is the median over ``--repeats`` timed blocks of ``--iters``
samples, after a warm-up. This measures sampling + relabeling only.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time

import torch
from tensordict import TensorDict
from torchrl.data import HERReplayBuffer, LazyTensorStorage, TensorDictReplayBuffer

from torchrl_gofar.data.relabel import HindsightRelabel
from torchrl_gofar.envs.common import threshold_goal_fns

OBS, GOAL, ACT, T = 25, 3, 4, 50


def synthetic(transitions: int) -> TensorDict:
    episodes = transitions // T
    n = episodes * T
    g = torch.Generator().manual_seed(0)
    ag = torch.cumsum(torch.randn(episodes, T + 1, GOAL, generator=g) * 0.01, 1).reshape(-1, GOAL)
    ag = ag.reshape(episodes, T + 1, GOAL)
    goal = torch.rand(episodes, 1, GOAL, generator=g).expand(-1, T, -1).reshape(n, GOAL)
    step = torch.arange(T).repeat(episodes)
    last = (step == T - 1)[:, None]
    return TensorDict(
        {
            "observation": torch.randn(n, OBS, generator=g),
            "achieved_goal": ag[:, :-1].reshape(n, GOAL),
            "desired_goal": goal,
            "action": torch.rand(n, ACT, generator=g) * 2 - 1,
            "episode": torch.arange(episodes).repeat_interleave(T),
            "step": step,
            "next": {
                "observation": torch.randn(n, OBS, generator=g),
                "achieved_goal": ag[:, 1:].reshape(n, GOAL),
                "desired_goal": goal,
                "reward": -torch.ones(n, 1),
                "done": last,
                "terminated": torch.zeros(n, 1, dtype=torch.bool),
                "truncated": last,
                "is_success": torch.zeros(n, 1, dtype=torch.bool),
            },
        },
        [n],
    )


def timed(fn, iters: int, repeats: int, batch: int) -> float:
    for _ in range(3):
        fn()
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(iters):
            fn()
        rates.append(iters * batch / (time.perf_counter() - t0))
    return statistics.median(rates)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--transitions", type=int, default=1_000_000)
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[512, 4096])
    parser.add_argument("--ratio", type=float, default=0.8)
    parser.add_argument("--iters", type=int, default=50)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=None)
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)

    data = synthetic(args.transitions)
    n = data.shape[0]
    reward_fn, success_fn, _ = threshold_goal_fns(0.05)
    start = torch.arange(0, n, T)
    length = torch.full_like(start, T)

    ours = TensorDictReplayBuffer(storage=LazyTensorStorage(n))
    ours.extend(data)
    ours.append_transform(
        HindsightRelabel(
            data["next", "achieved_goal"],
            start,
            length,
            data["observation"][start],
            data["achieved_goal"][start],
            reward_fn,
            success_fn,
            strategy="future",
            relabel_ratio=args.ratio,
        )
    )

    her = HERReplayBuffer(
        reward_fn=lambda td: reward_fn(td["next", "achieved_goal"], td["desired_goal"])[:, None],
        her_ratio=args.ratio,
        strategy="future",
        storage=LazyTensorStorage(n),
    )
    her.extend(data)

    print(
        f"{n} transitions, future relabeling at ratio {args.ratio}; torch {torch.__version__}, "
        f"{torch.get_num_threads()} threads, {platform.processor() or platform.machine()}"
    )
    print("| batch | HindsightRelabel (samples/s) | HERReplayBuffer (samples/s) | ratio |")
    print("|---:|---:|---:|---:|")
    for b in args.batch_sizes:
        r_ours = timed(lambda b=b: ours.sample(b), args.iters, args.repeats, b)
        r_her = timed(lambda b=b: her.sample(b), args.iters, args.repeats, b)
        print(f"| {b} | {r_ours:,.0f} | {r_her:,.0f} | {r_ours / r_her:.1f}x |")


if __name__ == "__main__":
    main()
