"""GoFAR fidelity benchmark: our GoFAR profiles and WGCSL against the authors' GoFAR, same data.

Trains (resumably, through ``recipes/sweep.py``) every algorithm x seed on one
dataset, evaluating every ``--eval-every`` updates on ``--episodes`` fixed
episodes, then writes a success / final-distance table per checkpoint with
the authors' code's numbers beside ours, and a learning-curve figure.

The reference numbers are the public GoFAR code (github JasonMa2016/GoFAR,
``--method gofar`` with its defaults) trained on our FetchPush mixture
(``recipes/collect.py --task FetchPush --transitions 300000 --mixture
expert=0.1 random=0.9``, sha256 ``8f1db83c...``), one seed, its policies scored
by ``torchrl_gofar.evaluate`` on the same 100 episodes (measured by an earlier
session; see the GoFAR fidelity issue and ``shared/REFERENCE.md``).

    python benchmarks/gofar_fidelity.py --dataset datasets/FetchPush-mix-300k \\
        --algorithms gofar gofar_paper wgcsl --seeds 0 1 2 --updates 40000

``--report-only`` skips training and tabulates what the runs hold so far;
``--compare "cosine lr=runs/fidelity_ablation/lr_schedule_cosine:gofar"`` adds
other runs (e.g. an ablation's) as columns.
"""

from __future__ import annotations

import argparse
import csv
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

#: authors' code on FetchPush-mix-300k (sha256 8f1db83c...): update -> (success, final distance)
AUTHORS_FETCHPUSH_300K = {
    2500: (0.06, 0.180),
    5000: (0.25, 0.142),
    7500: (0.20, 0.121),
    10000: (0.47, 0.079),
    15000: (0.71, 0.043),
    20000: (0.34, 0.098),
}


def read_evals(run_dir: Path) -> dict[int, tuple[float, float, int]]:
    """``{update: (success, final distance, episodes)}`` from a run's ``eval.csv``."""
    path = run_dir / "eval.csv"
    if not path.exists():
        return {}
    with open(path, newline="") as f:
        return {
            int(r["update"]): (
                float(r["success_rate"]),
                float(r["final_distance"]),
                int(r["episodes"]),
            )
            for r in csv.DictReader(f)
        }


def _cell(values: list[float], decimals: int) -> str:
    if not values:
        return "–"
    mean = float(np.mean(values))
    if len(values) == 1:
        return f"{mean:.{decimals}f} (1)"
    return f"{mean:.{decimals}f} ± {float(np.std(values, ddof=1)):.{decimals}f} ({len(values)})"


def table(
    root: Path,
    task: str,
    algorithms: list[str],
    seeds: list[int],
    compare: list[tuple[str, Path, str]] = (),
) -> tuple[str, dict]:
    """The table; ``compare`` adds ``(label, root, algorithm)`` columns (e.g. ablation runs)."""
    columns = [(a, root, a) for a in algorithms] + list(compare)
    evals = {
        label: {s: read_evals(r / task / a / f"seed{s}") for s in seeds} for label, r, a in columns
    }
    algorithms = list(evals)
    updates = sorted({u for a in evals.values() for e in a.values() for u in e})
    authors = AUTHORS_FETCHPUSH_300K if task == "FetchPush" else {}
    head = ["updates"] + (["authors' GoFAR (1 seed)"] if authors else []) + algorithms
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for u in updates:
        row = [f"{u:,}"]
        if authors:
            ref = authors.get(u)
            row.append(f"{ref[0]:.2f} / {ref[1]:.3f}" if ref else "–")
        for a in algorithms:
            succ = [e[u][0] for e in evals[a].values() if u in e]
            dist = [e[u][1] for e in evals[a].values() if u in e]
            row.append(f"{_cell(succ, 2)} / {_cell(dist, 3)}" if succ else "–")
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines), evals


def plot(evals: dict, task: str, path: Path) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.5, 4.2), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    for i, (a, by_seed) in enumerate(evals.items()):
        runs = [e for e in by_seed.values() if e]
        if not runs:
            continue
        common = sorted(set.intersection(*(set(e) for e in runs)))
        values = np.array([[e[u][0] for u in common] for e in runs])
        mean = values.mean(0)
        std = values.std(0, ddof=1) if len(runs) > 1 else np.zeros_like(mean)
        ax.plot(common, mean, marker="o", ms=3, color=f"C{i}", label=f"{a} ({len(runs)} seeds)")
        ax.fill_between(common, mean - std, mean + std, color=f"C{i}", alpha=0.2)
    if task == "FetchPush":
        xs = sorted(AUTHORS_FETCHPUSH_300K)
        ax.plot(
            xs,
            [AUTHORS_FETCHPUSH_300K[u][0] for u in xs],
            "k--",
            marker="s",
            ms=4,
            label="authors' code (1 seed)",
        )
    ax.set_xlabel("gradient updates (batch 512)")
    ax.set_ylabel("success rate (100 fixed episodes)")
    ax.set_title(f"{task}: GoFAR fidelity, mean ± std over seeds")
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="FetchPush")
    p.add_argument("--dataset", required=True, help="an EpisodicDataset directory")
    p.add_argument("--algorithms", nargs="+", default=["gofar", "gofar_paper", "wgcsl"])
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    p.add_argument("--updates", type=int, default=40000)
    p.add_argument("--eval-every", type=int, default=2500)
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--root", default="runs/fidelity")
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--figure", default=None, help="PNG path (default: <root>/fidelity_<task>.png)")
    p.add_argument("--report-only", action="store_true")
    p.add_argument(
        "--compare",
        action="append",
        default=[],
        metavar="LABEL=ROOT:ALGORITHM",
        help="add the runs under ROOT (e.g. an ablation's) as a column",
    )
    args, extra = p.parse_known_args(argv)
    root = Path(args.root)
    if not args.report_only:
        cmd = [
            sys.executable,
            str(ROOT / "recipes" / "sweep.py"),
            "--algorithms",
            *args.algorithms,
            "--tasks",
            args.task,
            "--seeds",
            *map(str, args.seeds),
            "--root",
            str(root),
            "--dataset",
            f"{args.task}={args.dataset}",
            "--jobs",
            str(args.jobs),
            "--threads",
            "1",  # one thread per process: measured 2.5x faster than 2 on a busy 2-core machine
            "--",
            f"updates={args.updates}",
            f"eval.every={args.eval_every}",
            f"eval.episodes={args.episodes}",
            f"eval.final_episodes={args.episodes}",
            f"checkpoint.every={args.eval_every}",
            *extra,
        ]
        rc = subprocess.call(cmd)
        if rc != 0:
            print(f"sweep exited with {rc}; tabulating what exists", file=sys.stderr)
    compare = []
    for item in args.compare:
        label, _, where = item.partition("=")
        where, _, algo = where.rpartition(":")
        if not label or not where or not algo:
            p.error(f"--compare takes LABEL=ROOT:ALGORITHM, got {item!r}")
        compare.append((label, Path(where), algo))
    text, evals = table(root, args.task, args.algorithms, args.seeds, compare)
    print(f"{args.task}: success / final distance, mean ± std (seeds)\n\n{text}")
    figure = Path(args.figure) if args.figure else root / f"fidelity_{args.task}.png"
    plot(evals, args.task, figure)
    print(f"\nfigure: {figure}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
