"""Environment throughput: raw simulator vs our TorchRL envs (1 copy, 2 serial, 2 parallel).

Usage::

    python benchmarks/env_throughput.py                      # every registered task
    python benchmarks/env_throughput.py --tasks FetchReach HandReach --steps 2000 \\
        --repeats 5 --markdown

For each task it reports environment steps per second (summed over copies) of

* ``raw``: the bare simulator with uniformly random actions, resetting when an
  episode ends (no TorchRL). The raw env comes from, in order, the task's own
  ``raw_env`` attribute if a backend adds one to its ``GoalTask``, or the
  module-level dict ``RAW_FACTORIES`` in ``torchrl_gofar/envs/gym_robotics.py``
  (task name -> zero-argument callable returning a gymnasium env). Other
  backends may add entries to that dict; tasks without one are measured
  without a raw baseline (``n/a``). A raw env must offer gymnasium's
  ``reset(seed=...)`` / ``step(action)`` / ``action_space`` API.
* ``torchrl x1``: ``make_env(name)``, ``env.rollout(..., break_when_any_done=False)``
  with random actions (TorchRL resets finished episodes itself);
* ``serial x2``: ``make_env(name, num_envs=2)`` (a ``SerialEnv``);
* ``parallel x2``: ``make_env(name, num_envs=2, parallel=True)`` (a ``ParallelEnv``,
  one worker process per copy);
* ``x1 / raw``: the wrapper's speed relative to the raw simulator.

Every measurement runs ``--steps`` environment steps in total (so batched modes
run ``steps / 2`` batched steps), after a short warm-up; construction and
worker start-up are not timed. The modes are interleaved and repeated
``--repeats`` times and the median is reported, because other processes may
share the machine. The main process uses ``--threads`` torch threads (1 by
default; ``ParallelEnv`` changes it when it starts workers, so it is restored).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable

import torch

MODES = ("raw", "torchrl x1", "serial x2", "parallel x2")


def raw_factory(task) -> Callable | None:
    """The zero-argument raw-env factory of a task (any backend's RAW_FACTORIES), or None."""
    factory = getattr(task, "raw_env", None)
    if factory is not None:
        return factory
    from torchrl_gofar.envs import dclaw, dm_control_tasks, gym_robotics, ogbench_tasks

    for module in (gym_robotics, dclaw, dm_control_tasks, ogbench_tasks):
        factory = getattr(module, "RAW_FACTORIES", {}).get(task.name)
        if factory is not None:
            return factory
    return None


class RawRunner:
    """Steps a raw simulator env with random actions (gymnasium or dm_env API)."""

    def __init__(self, factory: Callable, seed: int = 0) -> None:
        import numpy as np

        self.env = factory()
        self.dm_env = hasattr(self.env, "action_spec")  # dm_control: TimeStep API
        if self.dm_env:
            spec = self.env.action_spec()
            rng = np.random.default_rng(seed)
            self.sample = lambda: rng.uniform(spec.minimum, spec.maximum).astype(spec.dtype)
            self.env.reset()
        else:
            self.env.action_space.seed(seed)
            self.sample = self.env.action_space.sample
            self.env.reset(seed=seed)

    def run(self, steps: int) -> None:
        env, sample = self.env, self.sample
        for _ in range(steps):
            if self.dm_env:
                if env.step(sample()).last():
                    env.reset()
                continue
            _, _, terminated, truncated, _ = env.step(sample())
            if terminated or truncated:
                env.reset()

    def close(self) -> None:
        close = getattr(self.env, "close", None)
        if close is not None:
            close()


class TorchRLRunner:
    """Rolls out one of our TorchRL envs with random actions."""

    def __init__(self, name: str, num_envs: int, parallel: bool, seed: int = 0) -> None:
        from torchrl_gofar.envs import make_env

        self.num_envs = num_envs
        self.env = make_env(name, num_envs=num_envs, parallel=parallel, seed=seed)

    def run(self, steps: int) -> None:
        self.env.rollout(max(1, steps // self.num_envs), break_when_any_done=False)

    def close(self) -> None:
        self.env.close()


def _make_runner(mode: str, task):
    if mode == "raw":
        factory = raw_factory(task)
        return None if factory is None else RawRunner(factory)
    num_envs = 1 if mode == "torchrl x1" else 2
    return TorchRLRunner(task.name, num_envs, parallel=mode == "parallel x2")


def _timed(runner, steps: int) -> float:
    start = time.perf_counter()
    runner.run(steps)
    return steps / (time.perf_counter() - start)


def benchmark_task(task, *, steps: int, repeats: int, threads: int, warmup: int = 100):
    """``{mode: [steps/s per repeat]}`` (``None`` where a mode is unavailable / failed)."""
    runners, results = {}, {}
    for mode in MODES:
        try:
            runner = _make_runner(mode, task)
            if runner is not None:
                runner.run(warmup)
        except Exception as err:  # report and carry on with the other modes
            print(f"  {task.name} {mode}: {type(err).__name__}: {err}", file=sys.stderr)
            runner = None
        torch.set_num_threads(threads)  # ParallelEnv sets its own thread count
        runners[mode] = runner
        results[mode] = [] if runner is not None else None
    try:
        for _ in range(repeats):
            for mode, runner in runners.items():
                if runner is not None:
                    results[mode].append(_timed(runner, steps))
    finally:
        for runner in runners.values():
            if runner is not None:
                runner.close()
    return results


def _median(values):
    return None if not values else statistics.median(values)


def _fmt(value, spread=None) -> str:
    if value is None:
        return "n/a"
    text = f"{value:,.0f}"
    if spread:
        text += f" ({min(spread):,.0f}-{max(spread):,.0f})"
    return text


def machine_conditions(threads: int) -> str:
    import gymnasium
    import mujoco
    import torchrl

    try:
        import gymnasium_robotics

        gr = gymnasium_robotics.__version__
    except Exception:  # pragma: no cover - optional
        gr = "n/a"
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    return (
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPU cores, "
        f"Python {platform.python_version()}, torch {torch.__version__} "
        f"({threads} main-process thread(s)), torchrl {torchrl.__version__}, "
        f"gymnasium {gymnasium.__version__}, gymnasium-robotics {gr}, mujoco {mujoco.__version__}; "
        f"load average before the run: {load}"
    )


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--tasks", nargs="+", default=None, help="task names (default: all)")
    parser.add_argument("--steps", type=int, default=1000, help="env steps per measurement")
    parser.add_argument("--repeats", type=int, default=3, help="repeats (median reported)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads, main process")
    parser.add_argument("--markdown", action="store_true", help="print a Markdown table")
    parser.add_argument("--spread", action="store_true", help="also print min-max per cell")
    args = parser.parse_args(argv)

    from torchrl_gofar.envs import available_tasks, get_task

    torch.set_num_threads(args.threads)
    names = args.tasks or available_tasks()
    conditions = machine_conditions(args.threads)
    rows = []
    for name in names:
        task = get_task(name)
        print(f"# {name} ...", file=sys.stderr, flush=True)
        results = benchmark_task(task, steps=args.steps, repeats=args.repeats, threads=args.threads)
        medians = {mode: _median(results[mode]) for mode in MODES}
        raw, x1 = medians["raw"], medians["torchrl x1"]
        ratio = None if raw is None or x1 is None else x1 / raw
        rows.append((name, medians, results, ratio))

    header = ["task", *[f"{m} (steps/s)" for m in MODES], "x1 / raw"]
    table = []
    for name, medians, results, ratio in rows:
        cells = [_fmt(medians[m], results[m] if args.spread else None) for m in MODES]
        table.append([name, *cells, "n/a" if ratio is None else f"{ratio:.2f}"])
    print(f"# {conditions}")
    print(f"# {args.steps} env steps per measurement, median of {args.repeats} repeats")
    if args.markdown:
        print("| " + " | ".join(header) + " |")
        print("|" + "|".join(["---"] + ["---:"] * (len(header) - 1)) + "|")
        for row in table:
            print("| " + " | ".join(row) + " |")
    else:
        widths = [max(len(str(r[i])) for r in [header, *table]) for i in range(len(header))]
        for row in [header, *table]:
            print("  ".join(str(c).rjust(w) for c, w in zip(row, widths, strict=True)))
    for name, medians, _, _ in rows:
        serial, parallel = medians["serial x2"], medians["parallel x2"]
        if serial and parallel:
            faster = "serial" if serial >= parallel else "parallel"
            print(
                f"# {name}: {faster} x2 is faster ({max(serial, parallel) / min(serial, parallel):.2f}x)"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
