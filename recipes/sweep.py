"""Run many training runs (algorithms x tasks x seeds) in parallel processes, resumably.

    python recipes/sweep.py --algorithms gofar wgcsl gcsl am ddpg \\
        --tasks FetchReach FetchPush FetchPickAndPlace --seeds 0 1 2 --root runs/fetch \\
        --dataset FetchReach=datasets/FetchReach-random-1M \\
        --dataset FetchPush=datasets/FetchPush-mix-1M -- updates=5000 eval.every=1000

Every run is ``python recipes/train.py`` with ``run_dir=<root>/<task>/<algorithm>/seed<k>``
(``--stack K``: K seeds per process, ``seeds=[...]``, one run directory each)
and ``resume=true``, so running the same command again skips finished runs and
continues interrupted ones from their last checkpoint (``--summaries DIR`` copies
each finished process's small files, config, evaluations and logs, to DIR for
committing: ``python recipes/report.py DIR`` then works from them; a run missing from
the root whose summary there is finished is skipped, as in a fresh checkout). Arguments
after ``--`` are Hydra overrides passed to every run. ``--jobs`` processes run at once
(default: one per CPU core, each with ``cores / jobs`` torch threads). Each
run's output goes to ``<run_dir>/stdout.log``. Runs are ordered seed-major so
that an early stop leaves whole seeds. Then: ``python recipes/report.py <root>``.

``--backend ray`` runs the same runs as Ray Tune trials, on one machine or a
cluster (``--address auto``), with ``--storage`` (default ``--root``) holding
the run directories in the same layout, and adds hyper-parameter search:

    python recipes/sweep.py --backend ray --algorithms gofar --seeds 0 \\
        --search algorithm.lr_actor=loguniform:1e-4,1e-3 --search batch_size=grid:256,512 \\
        --samples 8 --asha -- updates=20000 eval.every=2000

Running the same command again continues the experiment (finished trials are
skipped); see docs/distributed.md.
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
    """Seeds per process: ``--stack``, or for ``auto`` all seeds on a GPU, else 1.

    Stacked members equal separate runs (tests/test_stacked.py); they train in
    lockstep in one process, which saves processes and dataset copies but no
    compute (docs/performance.md#stacked-seeds). On a CPU separate processes keep
    the parallelism; on a GPU one process per group shares one CUDA context.
    """
    if args.stack != "auto":
        return max(1, int(args.stack))

    def last(key: str) -> str:
        values = [o.split("=", 1)[1] for o in args.overrides if o.split("=", 1)[0] == key]
        return values[-1] if values else ""

    return len(args.seeds) if last("device").startswith("cuda") else 1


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


def _wanted_updates(overrides: list[str]) -> int | None:
    wanted = [o.split("=", 1)[1] for o in overrides if o.split("=", 1)[0] == "updates"]
    try:
        return int(wanted[-1]) if wanted else None
    except ValueError:
        return None


def finished(run_dir: Path, overrides: list[str]) -> bool:
    """A run is done when it has ``final.json`` for the requested ``updates`` (a finished run
    asked for more updates is extended by ``resume=true``)."""
    final = run_dir / "final.json"
    if not final.exists():
        return False
    wanted = _wanted_updates(overrides)
    if wanted is None:
        return True
    try:
        return int(json.loads(final.read_text())["updates"]) == wanted
    except (ValueError, KeyError, TypeError):
        return False  # an unreadable final.json: let train.py say what is wrong


def diverged(run_dir: Path, overrides: list[str]) -> dict | None:
    """The run's ``diverged.json`` if it diverged before the requested ``updates``: terminal,
    since resuming replays the same batches into the same divergence (not retried; delete
    the run directory, or change the config, to train it again)."""
    from torchrl_gofar.training.run_dir import read_diverged

    record = read_diverged(run_dir)
    if record is None:
        return None
    wanted = _wanted_updates(overrides)
    try:
        return record if wanted is None or int(record.get("update")) <= wanted else None
    except (TypeError, ValueError):
        return record


def done(run_dir: Path, overrides: list[str]) -> bool:
    return finished(run_dir, overrides) or diverged(run_dir, overrides) is not None


def summary_of(run_dir: Path, root: str, summaries: str | None) -> Path | None:
    """Where ``--summaries`` keeps ``run_dir``'s small files (same layout under the root)."""
    if not summaries:
        return None
    try:
        return Path(summaries) / run_dir.relative_to(root)
    except ValueError:
        return None


def finished_in_summaries(run_dir: Path, overrides: list[str], root: str, summaries) -> bool:
    """A run absent from the root whose committed summary holds its ``final.json`` at the
    requested updates is finished: a fresh checkout (runs/ is not committed) skips it
    instead of training it again, and never exports a partial copy over the summary."""
    summary = summary_of(run_dir, root, summaries)
    return (
        summary is not None
        and not (run_dir / "final.json").exists()
        and finished(summary, overrides)
    )


def run_one(dirs: list[Path], cmd: list[str]) -> tuple[Path, int, float]:
    from torchrl_gofar.training.run_dir import run_dir_owner

    run_dir = dirs[0]
    owners = [(d, run_dir_owner(d)) for d in dirs]
    busy = [f"{d} is being trained by {owner}" for d, owner in owners if owner]
    if busy:  # another sweep (or train.py) trains it: write nothing into the live run
        print("; ".join(busy), file=sys.stderr)
        return run_dir, 1, 0.0
    run_dir.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    with open(run_dir / "stdout.log", "a") as log:
        log.write(f"$ {' '.join(cmd)}\n")
        log.flush()
        rc = subprocess.call(cmd, stdout=log, stderr=subprocess.STDOUT)
    return run_dir, rc, time.perf_counter() - start


def export_summaries(root: str, dest: str, write) -> None:
    """Copy the small files of every run under ``root`` to ``dest`` (docs/results/runs)."""
    from torchrl_gofar.reports.run_summaries import export_run_summaries

    written = export_run_summaries(root, dest, logs=True)
    if written:
        write(f"summaries: {len(written)} files updated under {dest}")


RAY_ONLY = ("search", "samples", "asha", "searcher", "address", "storage")


def base_configs(args, datasets: dict[str, str], threads: int) -> dict[tuple[str, str], dict]:
    """The Hydra recipe's config of every (task, algorithm), with the sweep's overrides."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from torchrl_gofar.training.defaults import CONFIG_DIR

    common = [f"num_threads={threads}", "progress=false", *args.overrides]
    if args.gpus_per_trial > 0 and not any(o.startswith("device=") for o in args.overrides):
        common.append("device=cuda")
    bases = {}
    with initialize_config_dir(str(CONFIG_DIR), version_base="1.3"):
        for task, algo in itertools.product(args.tasks, args.algorithms):
            over = [f"algorithm={algo}", f"task={task}", *common]
            if task in datasets:
                over.append(f"dataset.path={datasets[task]}")
            cfg = compose("config", over)
            cfg = OmegaConf.to_container(cfg, resolve=True)
            cfg.pop("hydra", None)
            bases[(task, algo)] = cfg
    return bases


def main_ray(args, datasets: dict[str, str]) -> int:
    from torchrl_gofar._ray import RayNotInstalledError, require_ray

    try:
        require_ray(tune=True)
    except RayNotInstalledError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    from torchrl_gofar.data import DatasetError
    from torchrl_gofar.training import ConfigError
    from torchrl_gofar.tune.search_space import parse_search_space
    from torchrl_gofar.tune.sweep import tune_sweep

    storage = args.storage or args.root
    threads = args.threads or max(1, int(args.cpus_per_trial))
    try:
        search = parse_search_space(args.search)
        bases = base_configs(args, datasets, threads)
        if args.dry_run:
            print(f"{len(bases)} configs x {len(args.seeds)} seeds; search: {args.search or '-'}")
            return 0
        result = tune_sweep(
            bases,
            args.seeds,
            storage=storage,
            name=args.name,
            search=search,
            search_specs=args.search,
            num_samples=args.samples,
            searcher=args.searcher,
            asha=args.asha,
            grace_updates=args.grace_updates,
            reduction_factor=args.reduction_factor,
            metric=args.metric,
            # auto: a trial on a GPU trains all its seeds stacked, as on the local backend
            stack=len(args.seeds)
            if args.stack == "auto" and args.gpus_per_trial > 0
            else stack_size(args),
            cpus_per_trial=args.cpus_per_trial,
            gpus_per_trial=args.gpus_per_trial,
            max_failures=args.max_failures,
            max_concurrent=args.max_concurrent,
            random_seed=args.search_seed,
            address=args.address,
        )
    except (ValueError, ConfigError, DatasetError, FileNotFoundError) as err:
        print(f"error: {err}", file=sys.stderr)  # a bad request: one line, no traceback
        return 2
    except Exception as err:  # Hydra's override errors are its own classes
        if type(err).__module__.startswith(("hydra", "omegaconf")):
            print(f"error: {err}", file=sys.stderr)
            return 2
        raise
    print(result.markdown, end="")
    print(
        f"trials: {result.experiment}/trials.csv; best configs: {result.experiment}/best_configs.md"
    )
    if result.errors:
        print("failed trials (see their stdout.log and Ray's error.txt):")
        for trial, error in result.errors:
            print(f"  {trial}: {error}")
        return 1
    lost = [r for r in result.rows if r["status"] == "diverged"]
    if lost:
        print("diverged trials (a non-finite loss stopped them; see diverged.json in their runs):")
        for r in lost:
            print(f"  {r['trial_dir']}")
    if result.unfinished:
        print(f"interrupted: {result.unfinished} trials unfinished; the same command continues")
        return 1
    if not args.search and args.samples == 1:
        print(f"done; tables and plots: python recipes/report.py {storage}")
    return 0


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
        help="seeds per process, trained in lockstep (train.py seeds=[...]); auto: all on a "
        "GPU, else 1",
    )
    parser.add_argument("--dry-run", action="store_true", help="print the commands only")
    parser.add_argument(
        "--summaries",
        default=None,
        metavar="DIR",
        help="after every finished process, copy the runs' config.yaml, eval.csv, final.json "
        "and logs/scalars into DIR (same layout; e.g. docs/results/runs, to commit)",
    )
    ray = parser.add_argument_group("Ray backend (docs/distributed.md)")
    ray.add_argument("--backend", choices=["local", "ray"], default="local")
    ray.add_argument("--address", default=None, help="Ray cluster: auto, ray://HOST:10001, ...")
    ray.add_argument(
        "--storage",
        default=None,
        help="run directories and Tune state: a path every node sees, or a URI (default --root)",
    )
    ray.add_argument("--name", default="sweep", help="Tune experiment name (under storage/tune)")
    ray.add_argument("--cpus-per-trial", type=float, default=1.0)
    ray.add_argument("--gpus-per-trial", type=float, default=0.0)
    ray.add_argument("--max-failures", type=int, default=3, help="retries of a failed trial")
    ray.add_argument("--max-concurrent", type=int, default=None)
    ray.add_argument(
        "--search",
        action="append",
        default=[],
        metavar="KEY=KIND:VALUES",
        help="search a config key: grid:a,b  choice:a,b  uniform:lo,hi  loguniform:lo,hi  "
        "randint:lo,hi",
    )
    ray.add_argument("--samples", type=int, default=1, help="samples of the search space")
    ray.add_argument("--searcher", choices=["random", "optuna"], default="random")
    ray.add_argument("--search-seed", type=int, default=0)
    ray.add_argument("--asha", action="store_true", help="stop the worst trials early (ASHA)")
    ray.add_argument("--grace-updates", type=int, default=None, help="ASHA's first rung")
    ray.add_argument("--reduction-factor", type=int, default=2)
    ray.add_argument(
        "--metric",
        default="success_score",
        choices=["success_score", "success_rate", "final_distance", "discounted_return"],
        help="what ASHA and the table rank by; success_score: success rate, ties broken by "
        "final distance",
    )
    args = parser.parse_args(argv)
    args.overrides = overrides
    if args.jobs < 1:
        parser.error("--jobs must be >= 1")
    from torchrl_gofar.envs import available_tasks
    from torchrl_gofar.training import available_algorithms

    # before any run starts (or a dry run prints commands that would all fail)
    for flag, given, known in (
        ("--algorithms", args.algorithms, available_algorithms()),
        ("--tasks", args.tasks, available_tasks()),
    ):
        unknown = [x for x in given if x not in known]
        if unknown:
            parser.error(f"{flag}: unknown {unknown}; choose from {', '.join(known)}")
    for o in overrides:
        if "=" not in o:
            parser.error(f"overrides after -- must be key=value, got {o!r}")
        if o.split("=")[0].lstrip("+") in ("algorithm", "task", "seed", "seeds", "run_dir"):
            parser.error(
                f"{o!r} is set by the sweep; use --algorithms / --tasks / --seeds / --root"
            )
    if args.stack != "auto" and not str(args.stack).isdigit():
        parser.error(f"--stack takes a number or auto, got {args.stack!r}")
    if args.backend == "ray":
        if args.summaries:
            parser.error("--summaries is for the local backend (Ray trials write to --storage)")
        if args.samples < 1 or args.max_failures < 0:
            parser.error("--samples must be >= 1 and --max-failures >= 0")
        return main_ray(
            args, {t: str(Path(p).resolve()) for t, p in parse_datasets(args.dataset).items()}
        )
    given = [f"--{k}" for k in RAY_ONLY if getattr(args, k) not in (None, [], False, 1, "random")]
    if given:
        parser.error(f"{', '.join(given)} need --backend ray")
    runs = plan(args, parse_datasets(args.dataset))
    if args.dry_run:
        for _, cmd in runs:
            print(" ".join(cmd))
        return 0
    in_summaries = {
        m
        for d, _ in runs
        for m in d
        if finished_in_summaries(m, overrides, args.root, args.summaries)
    }
    todo = [(d, c) for d, c in runs if not all(done(m, overrides) or m in in_summaries for m in d)]
    print(f"{len(runs)} runs, {len(runs) - len(todo)} already finished, {args.jobs} in parallel")
    if in_summaries:
        print(f"{len(in_summaries)} of them finished in the summaries under {args.summaries}")
    failed = []
    with ThreadPoolExecutor(args.jobs) as pool, tqdm(total=len(todo), unit="run") as bar:
        futures = {pool.submit(run_one, d, c): d for d, c in todo}
        for fut in as_completed(futures):
            run_dir, rc, seconds = fut.result()
            bar.update(1)
            # a process whose runs all finished or diverged is done: a divergence is a result
            ok = rc == 0 or all(done(m, overrides) for m in futures[fut])
            status = "ok" if rc == 0 else ("diverged" if ok else f"FAILED (exit {rc})")
            bar.write(f"{run_dir}: {status} in {seconds:.0f} s")
            if not ok:
                failed.append(run_dir)
            if args.summaries:
                export_summaries(args.root, args.summaries, bar.write)
    lost = [(m, diverged(m, overrides)) for d, _ in runs for m in d]
    lost = [(m, r) for m, r in lost if r is not None]
    if lost:
        print(
            "diverged runs (not retried; reports list them and leave them out of the tables):\n  "
            + "\n  ".join(f"{m}: update {r.get('update')}, {r.get('reason')}" for m, r in lost)
        )
    if failed:
        print("failed runs (see their stdout.log):\n  " + "\n  ".join(map(str, failed)))
        return 1
    print(f"done; tables and plots: python recipes/report.py {args.root}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
