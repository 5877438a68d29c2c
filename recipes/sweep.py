"""Run many training runs (algorithms x tasks x seeds) in parallel processes, resumably.

    python recipes/sweep.py --algorithms gofar wgcsl gcsl am ddpg \\
        --tasks FetchReach FetchPush FetchPickAndPlace --seeds 0 1 2 --root runs/fetch \\
        --dataset FetchReach=datasets/FetchReach-random-1M \\
        --dataset FetchPush=datasets/FetchPush-mix-1M -- updates=5000 eval.every=1000

Every run is ``python recipes/train.py`` with ``run_dir=<root>/<task>/<algorithm>/seed<k>``
(``--stack K``: K seeds per process, ``seeds=[...]``, one run directory each)
and ``resume=true``, so running the same command again skips finished runs and
continues interrupted ones from their last checkpoint. Arguments after ``--``
are Hydra overrides passed to every run. ``--jobs`` processes run at once
(default: one per CPU core, each with ``cores / jobs`` torch threads). Each
run's output goes to ``<run_dir>/stdout.log``. Runs are ordered seed-major so
that an early stop leaves whole seeds. Then: ``python recipes/report.py <root>``.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path

from tqdm import tqdm

TRAIN = Path(__file__).resolve().with_name("train.py")


def parse_datasets(items: list[str]) -> dict[str, str]:
    out = {}
    for item in items:
        task, sep, path = item.partition("=")
        if not sep or not task or not path:
            raise SystemExit(f"--dataset takes TASK=PATH, got {item!r}")
        if not Path(path).expanduser().exists():
            raise SystemExit(f"--dataset {task}: {path} does not exist")
        out[task] = path
    return out


def stack_size(args) -> int:
    """Seeds per process: ``--stack``, or for ``auto`` all seeds on a GPU or in bf16, else 1.

    Stacked members equal separate runs (tests/test_stacked.py). On a CPU in
    float32 they bring no speed (docs/performance.md: the update is
    compute-bound and batched matmuls are no faster), so separate processes keep
    the parallelism there; in bf16 4 stacked seeds ran 1.16x faster per member.
    """
    if args.stack != "auto":
        return max(1, int(args.stack))

    def last(key: str) -> str:
        values = [o.split("=", 1)[1] for o in args.overrides if o.split("=", 1)[0] == key]
        return values[-1] if values else ""

    stack = last("device").startswith("cuda") or last("precision") == "bf16"
    return len(args.seeds) if stack else 1


def plan(args, datasets: dict[str, str]) -> list[tuple[list[Path], list[str]]]:
    """``[(member run dirs, command), ...]``: one process per run, or per group of stacked seeds."""
    threads = args.threads or max(1, (os.cpu_count() or 1) // args.jobs)
    k = stack_size(args)
    groups = [args.seeds[i : i + k] for i in range(0, len(args.seeds), k)]
    runs = []
    for seeds, task, algo in itertools.product(groups, args.tasks, args.algorithms):
        dirs = [Path(args.root) / task / algo / f"seed{seed}" for seed in seeds]
        cmd = [
            sys.executable,
            str(TRAIN),
            f"algorithm={algo}",
            f"task={task}",
            f"seed={seeds[0]}",
            f"run_dir={dirs[0]}",
            f"num_threads={threads}",
            "resume=true",
            "progress=false",
        ]
        if len(seeds) > 1:
            cmd.append("seeds=[" + ",".join(map(str, seeds)) + "]")
        if task in datasets:
            cmd.append(f"dataset.path={datasets[task]}")
        runs.append((dirs, cmd + list(args.overrides)))
    return runs


def finished(run_dir: Path, overrides: list[str]) -> bool:
    """A run is done when it has ``final.json`` for the requested ``updates`` (a finished run
    asked for more updates is extended by ``resume=true``)."""
    final = run_dir / "final.json"
    if not final.exists():
        return False
    wanted = [o.split("=", 1)[1] for o in overrides if o.split("=", 1)[0] == "updates"]
    if not wanted:
        return True
    try:
        return int(json.loads(final.read_text())["updates"]) == int(wanted[-1])
    except (ValueError, KeyError, TypeError):
        return False  # an unreadable final.json: let train.py say what is wrong


def run_one(dirs: list[Path], cmd: list[str]) -> tuple[Path, int, float]:
    run_dir = dirs[0]
    run_dir.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    with open(run_dir / "stdout.log", "a") as log:
        log.write(f"$ {' '.join(cmd)}\n")
        log.flush()
        rc = subprocess.call(cmd, stdout=log, stderr=subprocess.STDOUT)
    return run_dir, rc, time.perf_counter() - start


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    overrides: list[str] = []
    if "--" in argv:
        cut = argv.index("--")
        argv, overrides = argv[:cut], argv[cut + 1 :]
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algorithms", nargs="+", default=["gofar"])
    parser.add_argument("--tasks", nargs="+", default=["FetchReach"])
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--root", default="runs/sweep")
    parser.add_argument("--dataset", action="append", default=[], metavar="TASK=PATH")
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--threads", type=int, default=None, help="torch threads per run")
    parser.add_argument(
        "--stack",
        default="auto",
        help="seeds per process, trained stacked (train.py seeds=[...]); auto: all on a GPU "
        "or with precision=bf16, else 1",
    )
    parser.add_argument("--dry-run", action="store_true", help="print the commands only")
    args = parser.parse_args(argv)
    args.overrides = overrides
    if args.jobs < 1:
        parser.error("--jobs must be >= 1")
    for o in overrides:
        if "=" not in o:
            parser.error(f"overrides after -- must be key=value, got {o!r}")
        if o.split("=")[0].lstrip("+") in ("algorithm", "task", "seed", "seeds", "run_dir"):
            parser.error(
                f"{o!r} is set by the sweep; use --algorithms / --tasks / --seeds / --root"
            )
    runs = plan(args, parse_datasets(args.dataset))
    if args.dry_run:
        for _, cmd in runs:
            print(" ".join(cmd))
        return 0
    if args.stack != "auto" and not str(args.stack).isdigit():
        parser.error(f"--stack takes a number or auto, got {args.stack!r}")
    todo = [(d, c) for d, c in runs if not all(finished(m, overrides) for m in d)]
    print(f"{len(runs)} runs, {len(runs) - len(todo)} already finished, {args.jobs} in parallel")
    failed = []
    with ThreadPoolExecutor(args.jobs) as pool, tqdm(total=len(todo), unit="run") as bar:
        futures = [pool.submit(run_one, d, c) for d, c in todo]
        for fut in as_completed(futures):
            run_dir, rc, seconds = fut.result()
            bar.update(1)
            status = "ok" if rc == 0 else f"FAILED (exit {rc})"
            bar.write(f"{run_dir}: {status} in {seconds:.0f} s")
            if rc != 0:
                failed.append(run_dir)
    if failed:
        print("failed runs (see their stdout.log):\n  " + "\n  ".join(map(str, failed)))
        return 1
    print(f"done; tables and plots: python recipes/report.py {args.root}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
