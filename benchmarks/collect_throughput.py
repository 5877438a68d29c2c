"""Collection transitions/s with 0 (in-process), 1 and 2 worker processes vs the raw simulator.

    python benchmarks/collect_throughput.py --task FetchReach --episodes 200

The raw rate steps the bare simulator with random actions in this process;
the collection rates include everything `torchrl_gofar.data.collection` does
(TorchRL rollouts, shard files, worker start-up, building the dataset).
"""

from __future__ import annotations

import argparse
import time

from torchrl_gofar.data import collect
from torchrl_gofar.envs import get_task


def raw_rate(task_name: str, steps: int) -> float:
    import importlib.util
    from pathlib import Path

    path = Path(__file__).with_name("env_throughput.py")
    spec = importlib.util.spec_from_file_location("env_throughput", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    factory = bench.raw_factory(get_task(task_name))
    if factory is None:
        return float("nan")
    runner = bench.RawRunner(factory)
    runner.run(50)
    start = time.perf_counter()
    runner.run(steps)
    rate = steps / (time.perf_counter() - start)
    runner.close()
    return rate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="FetchReach")
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--workers", type=int, nargs="+", default=[0, 1, 2])
    args = parser.parse_args()
    task = get_task(args.task)
    n = args.episodes * task.max_steps
    print(f"{args.task}: {args.episodes} random episodes ({n} transitions)\n")
    print("| mode | transitions/s |")
    print("|---|---:|")
    print(f"| raw simulator, 1 process | {raw_rate(args.task, n):,.0f} |", flush=True)
    for w in args.workers:
        start = time.perf_counter()
        collect(
            args.task,
            "random",
            num_episodes=args.episodes,
            num_workers=w,
            shard_episodes=max(1, args.episodes // 8),
            progress=False,
        )
        rate = n / (time.perf_counter() - start)
        label = "in-process" if w == 0 else f"{w} worker process{'es' if w > 1 else ''}"
        print(f"| collect, {label} | {rate:,.0f} |", flush=True)


if __name__ == "__main__":
    main()
