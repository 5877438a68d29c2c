"""What Ray costs on one machine: a 3-seed x 2-method sweep and a collection, local vs Ray.

    python benchmarks/ray_overhead.py                        # defaults below
    python benchmarks/ray_overhead.py --updates 600 --transitions 100000

Sweep: ``recipes/sweep.py`` with the local process backend (``--jobs 2``, one
torch thread each), then the same runs through Ray Tune (a local Ray with
2 CPUs, one CPU per trial), on a small random FetchReach dataset collected
first (not timed). The final metrics of the two backends are compared (they
must be identical). Ray's share: starting Ray, the time from ``Tuner.fit`` to
each trial's first line, the time its trials spent in ``tune.report``
(metrics and checkpoint copies), and the wall-time difference.

Collection: the same random FetchReach collection (``--transitions``) with
the local process pool (2 workers) and as Ray tasks on the same local Ray;
the checksums must be equal.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SWEEP = ROOT / "recipes" / "sweep.py"


def load_sweep():
    spec = importlib.util.spec_from_file_location("recipe_sweep", SWEEP)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def finals(root: Path) -> dict[str, dict]:
    return {
        str(p.parent.relative_to(root)): json.loads(p.read_text())
        for p in sorted(root.glob("FetchReach/*/seed*/final.json"))
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algorithms", nargs="+", default=["gcsl", "wgcsl"])
    parser.add_argument("--seeds", nargs="+", default=["0", "1", "2"])
    parser.add_argument("--updates", type=int, default=400)
    parser.add_argument("--dataset-transitions", type=int, default=10_000)
    parser.add_argument("--transitions", type=int, default=50_000, help="of the collection")
    parser.add_argument("--out", type=Path, default=None, help="working directory (default: temp)")
    args = parser.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    work = args.out or Path(tempfile.mkdtemp(prefix="ray_overhead_"))
    work.mkdir(parents=True, exist_ok=True)
    print(f"working in {work}; load before: {os.getloadavg()}", flush=True)

    from torchrl_gofar.data import EpisodicDataset, collect
    from torchrl_gofar.training.datasets import dataset_cache_path

    cache = work / "cache"
    data = dataset_cache_path("FetchReach", "random", args.dataset_transitions, 0, cache)
    if not data.exists():
        collect(
            "FetchReach",
            "random",
            num_transitions=args.dataset_transitions,
            path=data,
            num_workers=2,
            progress=False,
        )
    every = max(1, args.updates // 4)
    overrides = [
        f"updates={args.updates}",
        "batch_size=256",
        "algorithm.hidden=[64,64]",
        f"dataset.transitions={args.dataset_transitions}",
        f"dataset.cache_dir={cache}",
        f"eval.every={every}",
        "eval.episodes=5",
        "eval.final_episodes=10",
        "eval.num_envs=1",
        f"checkpoint.every={every}",
    ]
    runs = len(args.algorithms) * len(args.seeds)
    common = ["--algorithms", *args.algorithms, "--seeds", *args.seeds]

    # ------------------------------------------------------------------ sweep, local
    local_root = work / "local"
    t0 = time.perf_counter()
    done = subprocess.run(
        [
            sys.executable,
            str(SWEEP),
            *common,
            "--root",
            str(local_root),
            "--jobs",
            "2",
            "--threads",
            "1",
            "--",
            *overrides,
        ],
        capture_output=True,
        text=True,
    )
    local_wall = time.perf_counter() - t0
    assert done.returncode == 0, done.stdout + done.stderr
    local = finals(local_root)

    # ------------------------------------------------------------------ sweep, Ray
    import ray

    t0 = time.perf_counter()
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    ray_init = time.perf_counter() - t0
    storage = work / "ray"
    fit_start = time.time()
    t0 = time.perf_counter()
    rc = load_sweep().main(
        ["--backend", "ray", *common, "--storage", str(storage), "--", *overrides]
    )
    ray_wall = time.perf_counter() - t0
    assert rc == 0
    on_ray = finals(storage)
    trials = []
    for result in sorted((storage / "tune" / "sweep").glob("*/result.json")):
        last = json.loads(result.read_text().strip().splitlines()[-1])
        trials.append(last)
    first_entry = min(t["trial_started"] for t in trials) - fit_start
    report_s = [t["report_seconds"] for t in trials]
    reports = [t["reports"] for t in trials]  # before the final one (which is not timed)
    same = {k: v["metrics"] for k, v in local.items()} == {
        k: v["metrics"] for k, v in on_ray.items()
    }
    train_local = sum(f["wall_time_s"] for f in local.values())
    train_ray = sum(f["wall_time_s"] for f in on_ray.values())

    # ------------------------------------------------------------------ collection
    t0 = time.perf_counter()
    c_local = collect(
        "FetchReach",
        "random",
        num_transitions=args.transitions,
        path=work / "collect_local",
        num_workers=2,
        progress=False,
    )
    collect_local = time.perf_counter() - t0
    t0 = time.perf_counter()
    collect(
        "FetchReach",
        "random",
        num_transitions=args.transitions,
        path=work / "collect_ray",
        backend="ray",
        progress=False,
    )
    collect_ray = time.perf_counter() - t0
    same_data = EpisodicDataset.load(work / "collect_ray").checksum == c_local.checksum
    ray.shutdown()

    n = c_local.num_transitions
    print(f"\nload after: {os.getloadavg()}")
    print(
        f"\n## sweep: {runs} runs ({' x '.join(args.algorithms)} x seeds {args.seeds}), "
        f"{args.updates} updates each, 2 at a time\n"
    )
    print("| | local (sweep.py --jobs 2) | Ray Tune (2 CPUs, 1 per trial) |")
    print("|---|---:|---:|")
    print(f"| wall time of the sweep | {local_wall:.1f} s | {ray_wall:.1f} s |")
    print(
        f"| of it training (sum over runs, final.json) | {train_local:.1f} s | {train_ray:.1f} s |"
    )
    print(f"| starting Ray (ray.init) | — | {ray_init:.1f} s |")
    print(f"| sweep start to the first trial's first line | — | {first_entry:.1f} s |")
    print(
        f"| in tune.report per trial ({sum(reports) / len(reports):.0f} evaluation reports, each "
        f"with a checkpoint copy) | — | "
        f"{sum(report_s) / len(report_s):.2f} s |"
    )
    print(f"| identical final metrics | | {'yes' if same else 'NO'} |")
    print(f"\n## collection: {n} FetchReach random transitions\n")
    print("| | local (2 workers) | Ray (2 CPUs, one task per shard) |")
    print("|---|---:|---:|")
    print(f"| wall time | {collect_local:.1f} s | {collect_ray:.1f} s |")
    print(f"| transitions/s | {n / collect_local:,.0f} | {n / collect_ray:,.0f} |")
    print(f"| same checksum | | {'yes' if same_data else 'NO'} |")


if __name__ == "__main__":
    main()
