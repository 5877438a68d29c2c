"""Result tables and learning curves from a directory of training runs.

A *run directory* is any directory (at any depth under the runs root, usually
``<root>/<task>/<algorithm>/seed<k>/``) that holds ``config.yaml`` with at least
``algorithm.name``, ``task.name``, ``seed`` and ``updates``. It also holds
``eval.csv`` (one row per evaluation: ``update, wall_time_s, episodes`` and each
metric with its ``_std`` over evaluation episodes) and, once the run finished,
``final.json`` (the final metrics, the update count and the dataset checksum).

:func:`build_report` writes, into the output directory:

* ``results.md``: one table per metric in the paper's layout (a row per task, a
  column per algorithm, cells ``mean ± std (n)`` over seeds, the best cell of
  each row in bold, an average-rank row), each followed by the paper's numbers
  for the same tasks and algorithms, and a summary of the runs (seeds, updates,
  dataset checksums);
* ``results.csv``: the same numbers in long format;
* ``curves_<task>.png``: the three metrics against gradient updates, mean ± std
  over seeds per algorithm;
* ``diagnostics_<task>.png``: for GoFAR-family runs with CSV logs, the
  discriminator's logits, V(s) beside its fixed point, the weight-zero
  fraction and the residual quantiles (:func:`plot_training_diagnostics`).

Unfinished runs (no ``final.json``) appear in the curves only, unless
``include_unfinished=True`` (then their last evaluation enters the tables).

From the command line: ``python recipes/report.py RUNS_ROOT``.
"""

from __future__ import annotations

import csv
import json
import math
import os
import re
import sys
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from torchrl_gofar.evaluation import METRICS
from torchrl_gofar.training.algorithms import ALGORITHMS, display_name
from torchrl_gofar.training.paper_results import (
    BEST_HER_RATE,
    PAPER_CITATION,
    PAPER_SEEDS,
    SEEDS_NOTE,
    PaperTable,
    paper_tables_for,
)

__all__ = [
    "ALGORITHM_ORDER",
    "DISPLAY_NAMES",
    "METRICS",
    "TASK_ORDER",
    "CellStats",
    "ReportResult",
    "Run",
    "Summary",
    "average_ranks",
    "build_report",
    "display_name",
    "find_runs",
    "format_cell",
    "format_markdown",
    "load_run",
    "load_train_scalars",
    "plot_learning_curves",
    "plot_training_diagnostics",
    "rank_values",
    "summarize",
]

HIGHER_IS_BETTER: dict[str, bool] = {
    "discounted_return": True,
    "final_distance": False,
    "success_rate": True,
}
DECIMALS: dict[str, int] = {"discounted_return": 2, "final_distance": 3, "success_rate": 2}
METRIC_TITLES: dict[str, str] = {
    "discounted_return": "Discounted return",
    "final_distance": "Final distance",
    "success_rate": "Success rate",
}

#: table column order: the registry's (the paper's methods first, in its order)
ALGORITHM_ORDER: tuple[str, ...] = tuple(ALGORITHMS)
TASK_ORDER: tuple[str, ...] = (
    "FetchReach",
    "FetchPush",
    "FetchPickAndPlace",
    "FetchSlide",
    "HandReach",
    "DClawTurn",
)
DISPLAY_NAMES: dict[str, str] = {name: spec.display for name, spec in ALGORITHMS.items()}

_TIE_TOL = 1e-12
_MISSING = "—"
_RUN_LAYOUT = (
    "a run directory contains config.yaml (with algorithm.name, task.name, seed, updates), "
    "eval.csv (one row per evaluation) and, once finished, final.json"
)


# ---------------------------------------------------------------------------
# ordering and formatting


def _order(names: Iterable[str], canonical: Sequence[str]) -> list[str]:
    # canonical names first, in their order; any others alphabetically
    names = set(names)
    known = [n for n in canonical if n in names]
    return known + sorted(names - set(canonical))


def _num(x: float, decimals: int) -> str:
    if not math.isfinite(x):
        return str(x)
    s = f"{x:.{decimals}f}"
    return s.lstrip("-") if float(s) == 0 else s  # no "-0.00"


def format_cell(mean: float, std: float, n: int | None, decimals: int) -> str:
    """``"mean ± std (n)"`` (without ``(n)`` when ``n`` is None; no ``± std`` for one seed,
    where a std over seeds does not exist).

    >>> format_cell(28.2, 0.61, 3, 2)
    '28.20 ± 0.61 (3)'
    >>> format_cell(0.0071, 0.0004, None, 3)
    '0.007 ± 0.000'
    >>> format_cell(0.5, 0.0, 1, 2)
    '0.50 (1 seed)'
    """
    if n == 1:
        return f"{_num(mean, decimals)} (1 seed)"
    cell = f"{_num(mean, decimals)} ± {_num(std, decimals)}"
    return cell if n is None else f"{cell} ({n})"


def _paper_num(x: float, decimals: int) -> str:
    # the paper prints some cells with more digits (0.0043, 0.047): keep them
    d = decimals
    while d < 6 and abs(round(x, d) - x) > 1e-12:
        d += 1
    return _num(x, d)


def _close(a: float, b: float, tol: float) -> bool:
    return abs(a - b) <= tol * max(1.0, abs(a), abs(b))


def rank_values(
    values: Sequence[float], *, higher_is_better: bool, tol: float = _TIE_TOL
) -> list[float]:
    """Rank ``values`` (1 = best); values equal within ``tol`` share their average rank.

    >>> rank_values([3.0, 1.0, 3.0], higher_is_better=True)
    [1.5, 3.0, 1.5]
    >>> rank_values([0.2, 0.1, 0.3], higher_is_better=False)
    [2.0, 1.0, 3.0]
    """
    vals = [float(v) for v in values]
    order = sorted(range(len(vals)), key=lambda i: -vals[i] if higher_is_better else vals[i])
    ranks = [0.0] * len(vals)
    i = 0
    while i < len(order):
        j = i
        while j + 1 < len(order) and _close(vals[order[j + 1]], vals[order[j]], tol):
            j += 1
        for k in range(i, j + 1):
            ranks[order[k]] = (i + j) / 2 + 1
        i = j + 1
    return ranks


def average_ranks(
    means: Mapping[tuple[str, str], float],
    tasks: Sequence[str],
    algorithms: Sequence[str],
    *,
    higher_is_better: bool,
) -> dict[str, float]:
    """Per task, rank the algorithms present; average each algorithm's ranks over its tasks.

    ``means`` maps ``(task, algorithm)`` to a mean; missing or non-finite cells
    are left out of that task's ranking. Algorithms with no cell are omitted.

    >>> means = {("A", "x"): 1.0, ("A", "y"): 2.0, ("B", "x"): 5.0, ("B", "y"): 5.0}
    >>> average_ranks(means, ["A", "B"], ["x", "y"], higher_is_better=True)
    {'x': 1.75, 'y': 1.25}
    """
    per_alg: dict[str, list[float]] = {a: [] for a in algorithms}
    for task in tasks:
        present = [a for a in algorithms if (task, a) in means and math.isfinite(means[(task, a)])]
        ranks = rank_values([means[(task, a)] for a in present], higher_is_better=higher_is_better)
        for a, r in zip(present, ranks, strict=True):
            per_alg[a].append(r)
    return {a: float(np.mean(r)) for a, r in per_alg.items() if r}


# ---------------------------------------------------------------------------
# loading runs


@dataclass(frozen=True, eq=False)
class Run:
    """One training run, as read from its directory.

    Attributes:
        path: the run directory.
        name: the directory relative to the runs root (for messages and tables).
        task, algorithm, seed: from ``config.yaml``.
        target_updates: ``updates`` from ``config.yaml`` (the planned count).
        curve: ``"update"`` and each metric column of ``eval.csv`` as arrays,
            sorted by update (empty arrays when there is no evaluation yet).
        final: the parsed ``final.json``, or ``None`` for an unfinished run.
    """

    path: Path
    name: str
    task: str
    algorithm: str
    seed: int
    target_updates: int
    curve: dict[str, np.ndarray]
    final: dict[str, Any] | None

    @property
    def finished(self) -> bool:
        return self.final is not None

    @property
    def updates(self) -> int | None:
        """Updates done: ``final.json``'s count, else the last evaluated update."""
        if self.final is not None:
            return int(self.final.get("updates", self.target_updates))
        return int(self.curve["update"][-1]) if len(self.curve["update"]) else None

    @property
    def dataset_sha256(self) -> str | None:
        dataset = (self.final or {}).get("dataset") or {}
        sha = dataset.get("sha256") if isinstance(dataset, dict) else None
        return str(sha) if sha else None

    def final_metrics(self, *, include_unfinished: bool = False) -> dict[str, float] | None:
        """The metrics that enter the tables: ``final.json``'s, or (if allowed) the last eval row."""
        if self.final is not None:
            items = self.final["metrics"].items()
            return {k: float(v) for k, v in items if isinstance(v, int | float)}
        if include_unfinished and len(self.curve["update"]):
            return {k: float(v[-1]) for k, v in self.curve.items() if k != "update"}
        return None


def _load_config(path: Path) -> dict[str, Any]:
    try:
        config = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise ValueError(f"malformed {path}: {err}") from err
    if not isinstance(config, dict):
        raise ValueError(f"malformed {path}: expected a mapping, got {type(config).__name__}")

    def name_of(key: str) -> str:
        value = config.get(key)
        # the recipe writes ``{name: ..., <params>}``; accept a bare name too
        value = value.get("name") if isinstance(value, dict) else value
        if not isinstance(value, str) or not value:
            raise ValueError(f"malformed {path}: missing {key}.name")
        return value

    out = {"task": name_of("task"), "algorithm": name_of("algorithm")}
    for key in ("seed", "updates"):
        value = config.get(key)
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"malformed {path}: {key!r} must be an integer, got {value!r}")
        out[key] = value
    return out


def _load_eval(path: Path, metrics: Sequence[str]) -> dict[str, np.ndarray]:
    columns = ["update", *metrics]
    empty = {c: np.zeros(0) for c in columns}
    if not path.exists() or path.stat().st_size == 0:
        return empty  # a run that has not evaluated yet
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        missing = [c for c in columns if c not in (reader.fieldnames or [])]
        if missing:
            raise ValueError(f"malformed {path}: missing column(s) {', '.join(missing)}")
        rows: dict[int, list[float]] = {}
        for line, row in enumerate(reader, start=2):
            try:
                values = [float(row[c]) for c in columns]
            except (TypeError, ValueError) as err:
                raise ValueError(f"malformed {path}, line {line}: {err}") from err
            if values[0] != int(values[0]):
                raise ValueError(f"malformed {path}, line {line}: update {values[0]} not integral")
            rows[int(values[0])] = values  # a resumed run may re-evaluate: keep the last
    if not rows:
        return empty
    table = np.array([rows[u] for u in sorted(rows)], dtype=float)
    return {c: table[:, i] for i, c in enumerate(columns)}


def _load_final(path: Path, metrics: Sequence[str], config: Mapping[str, Any]) -> dict | None:
    if not path.exists():
        return None
    try:
        final = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"malformed {path}: {err}") from err
    if not isinstance(final, dict) or not isinstance(final.get("metrics"), dict):
        raise ValueError(f"malformed {path}: no 'metrics' mapping")
    for m in metrics:
        value = final["metrics"].get(m)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueError(f"malformed {path}: metrics.{m} must be a number, got {value!r}")
    for key in ("task", "algorithm", "seed"):
        if key in final and final[key] != config[key]:
            raise ValueError(
                f"inconsistent {path}: {key}={final[key]!r} but config.yaml says {config[key]!r}"
            )
    return final


def load_run(
    run_dir: str | os.PathLike,
    *,
    root: str | os.PathLike | None = None,
    metrics: Sequence[str] = METRICS,
) -> Run:
    """Read one run directory (see the module docstring for its files).

    Raises:
        ValueError: naming the file, if ``config.yaml``, ``eval.csv`` or
            ``final.json`` is malformed.
    """
    run_dir = Path(run_dir)
    config = _load_config(run_dir / "config.yaml")
    name = str(run_dir.relative_to(root)) if root is not None else str(run_dir)
    return Run(
        path=run_dir,
        name=name,
        task=config["task"],
        algorithm=config["algorithm"],
        seed=config["seed"],
        target_updates=config["updates"],
        curve=_load_eval(run_dir / "eval.csv", metrics),
        final=_load_final(run_dir / "final.json", metrics, config),
    )


def _check_duplicates(runs: Iterable[Run]) -> None:
    seen: dict[tuple[str, str, int], Run] = {}
    for run in runs:
        key = (run.task, run.algorithm, run.seed)
        if key in seen:
            raise ValueError(
                f"two runs of task={key[0]} algorithm={key[1]} seed={key[2]}: "
                f"{seen[key].path} and {run.path}"
            )
        seen[key] = run


def _sort_key(run: Run) -> tuple:
    def pos(name: str, canonical: Sequence[str]) -> tuple[int, str]:
        return (canonical.index(name), "") if name in canonical else (len(canonical), name)

    return (*pos(run.task, TASK_ORDER), *pos(run.algorithm, ALGORITHM_ORDER), run.seed)


def _hidden(rel: Path) -> bool:
    return any(part.startswith(".") for part in rel.parts)


def find_runs(root: str | os.PathLike, *, metrics: Sequence[str] = METRICS) -> list[Run]:
    """All run directories under ``root`` (at any depth), sorted by task, algorithm, seed.

    Directories whose path (below ``root``) has a hidden component are skipped.

    Raises:
        FileNotFoundError: if ``root`` does not exist.
        ValueError: if there is no run directory, a file is malformed, or two
            runs share (task, algorithm, seed).
    """
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"runs root {root} does not exist (or is not a directory)")
    # hidden directories are not runs: Hydra keeps a copy of config.yaml in ``.hydra/``
    configs = sorted(
        c for c in root.rglob("config.yaml") if not _hidden(c.parent.relative_to(root))
    )
    if not configs:
        raise ValueError(f"no run directories under {root}: {_RUN_LAYOUT}")
    runs = [load_run(c.parent, root=root, metrics=metrics) for c in configs]
    _check_duplicates(runs)
    return sorted(runs, key=_sort_key)


# ---------------------------------------------------------------------------
# summary


@dataclass(frozen=True)
class CellStats:
    """One table cell: mean and sample std (ddof=1; 0 for one seed) over seeds."""

    mean: float
    std: float
    n: int
    seeds: tuple[int, ...]


@dataclass
class Summary:
    """Per-(task, algorithm) statistics of the runs' final metrics.

    Attributes:
        cells: ``(task, algorithm) -> metric -> CellStats``.
        tasks, algorithms: those with at least one cell, in table order.
        runs: every run (the curves use them all).
        warnings: problems worth a look (unfinished runs, differing datasets).
    """

    metrics: tuple[str, ...]
    tasks: tuple[str, ...]
    algorithms: tuple[str, ...]
    cells: dict[tuple[str, str], dict[str, CellStats]]
    runs: tuple[Run, ...]
    include_unfinished: bool = False
    warnings: list[str] = field(default_factory=list)

    def table(self, metric: str) -> dict[tuple[str, str], CellStats]:
        """``(task, algorithm) -> CellStats`` for one metric."""
        return {k: v[metric] for k, v in self.cells.items()}


def _check_metrics(metrics: Sequence[str]) -> tuple[str, ...]:
    unknown = [m for m in metrics if m not in METRICS]
    if unknown or not metrics:
        raise ValueError(f"unknown metric(s) {unknown}: choose from {', '.join(METRICS)}")
    return tuple(metrics)


def _std(values: np.ndarray) -> float:
    return float(np.std(values, ddof=1)) if len(values) > 1 else 0.0


def _groups(runs: Iterable[Run]) -> dict[tuple[str, str], list[Run]]:
    groups: dict[tuple[str, str], list[Run]] = {}
    for run in sorted(runs, key=_sort_key):
        groups.setdefault((run.task, run.algorithm), []).append(run)
    return groups


def summarize(
    runs: Sequence[Run],
    *,
    metrics: Sequence[str] = METRICS,
    include_unfinished: bool = False,
) -> Summary:
    """Mean and std over seeds of each run's final metrics, per (task, algorithm).

    Finished runs use ``final.json``; unfinished ones are left out, or with
    ``include_unfinished`` enter with their last evaluation.
    """
    metrics = _check_metrics(metrics)
    _check_duplicates(runs)
    warnings: list[str] = []

    unfinished = [r for r in runs if not r.finished]
    if unfinished:
        how = "tables use their last evaluation" if include_unfinished else "curves only"
        listed = ", ".join(
            f"{r.name} (update {r.updates or 0}/{r.target_updates})" for r in unfinished
        )
        warnings.append(f"{len(unfinished)} unfinished run(s) without final.json ({how}): {listed}")

    cells: dict[tuple[str, str], dict[str, CellStats]] = {}
    for key, group in _groups(runs).items():
        used = [(r, r.final_metrics(include_unfinished=include_unfinished)) for r in group]
        used = [(r, m) for r, m in used if m is not None]
        if include_unfinished:
            skipped = [r.name for r in group if not r.finished and not len(r.curve["update"])]
            if skipped:
                warnings.append(f"no evaluation yet, left out: {', '.join(skipped)}")
        if not used:
            continue
        seeds = tuple(r.seed for r, _ in used)
        cells[key] = {}
        for m in metrics:
            values = np.array([vals[m] for _, vals in used], dtype=float)
            cells[key][m] = CellStats(float(np.mean(values)), _std(values), len(values), seeds)
        updates = sorted({r.updates for r, _ in used if r.updates is not None})
        if len(updates) > 1:
            warnings.append(f"{key[0]} / {key[1]}: seeds ran different update counts {updates}")

    for (task, algorithm), group in _groups(runs).items():
        shas = {r.dataset_sha256 for r in group} - {None}
        if len(shas) > 1:
            warnings.append(
                f"{task} / {algorithm}: seeds used different datasets "
                f"({', '.join(sorted(s[:12] for s in shas))})"
            )
    for task in _order({r.task for r in runs}, TASK_ORDER):
        shas = {r.dataset_sha256 for r in runs if r.task == task} - {None}
        if len(shas) > 1:
            warnings.append(f"{task}: the algorithms were not all trained on the same dataset")

    return Summary(
        metrics=metrics,
        tasks=tuple(_order({t for t, _ in cells}, TASK_ORDER)),
        algorithms=tuple(_order({a for _, a in cells}, ALGORITHM_ORDER)),
        cells=cells,
        runs=tuple(sorted(runs, key=_sort_key)),
        include_unfinished=include_unfinished,
        warnings=warnings,
    )


# ---------------------------------------------------------------------------
# Markdown


def _markdown_table(
    tasks: Sequence[str],
    algorithms: Sequence[str],
    cells: Mapping[tuple[str, str], tuple[float, float, int | None]],
    *,
    higher_is_better: bool,
    fmt: Callable[..., str],
) -> list[str]:
    # cells: (task, algorithm) -> (mean, std, n or None); fmt(mean, std, n) -> str
    lines = [
        "| Task | " + " | ".join(display_name(a) for a in algorithms) + " |",
        "|---|" + "---:|" * len(algorithms),
    ]
    means = {k: v[0] for k, v in cells.items()}
    for task in tasks:
        present = [a for a in algorithms if (task, a) in cells and math.isfinite(means[(task, a)])]
        ranks = dict(
            zip(
                present,
                rank_values([means[(task, a)] for a in present], higher_is_better=higher_is_better),
                strict=True,
            )
        )
        best = min(ranks.values(), default=None)
        row = []
        for a in algorithms:
            if (task, a) not in cells:
                row.append(_MISSING)
                continue
            text = fmt(*cells[(task, a)])
            bold = best is not None and ranks.get(a) == best  # NaN cells are never best
            row.append(f"**{text}**" if bold else text)
        lines.append(f"| {task} | " + " | ".join(row) + " |")
    avg = average_ranks(means, tasks, algorithms, higher_is_better=higher_is_better)
    best_avg = min(avg.values(), default=None)
    row = []
    for a in algorithms:
        if a not in avg:
            row.append(_MISSING)
        else:
            # average ranks are sums of halves over counts: compare loosely
            bold = _close(avg[a], best_avg, 1e-9)
            row.append(f"**{avg[a]:.2f}**" if bold else f"{avg[a]:.2f}")
    lines.append("| Average rank | " + " | ".join(row) + " |")
    return lines


def _her_note(table: PaperTable, tasks: Sequence[str], algorithms: Sequence[str]) -> str | None:
    parts = []
    for a in algorithms:
        if a not in BEST_HER_RATE or a not in table.algorithms:
            continue
        rates = {t: BEST_HER_RATE[a][t] for t in tasks if t in BEST_HER_RATE[a]}
        distinct = sorted(set(rates.values()))
        if len(distinct) == 1:
            parts.append(f"{display_name(a)} {distinct[0]}")
        else:
            parts.append(f"{display_name(a)} " + ", ".join(f"{r} ({t})" for t, r in rates.items()))
    if not parts:
        return None
    return "Best HER relabelling rate of the paper's baselines (table 4): " + "; ".join(parts) + "."


def _paper_section(
    table: PaperTable,
    tasks: Sequence[str],
    algorithms: Sequence[str],
    main_algorithms: set[str],
    *,
    her_note: bool,
) -> list[str]:
    tasks = [t for t in tasks if t in table.values]
    algorithms = [a for a in algorithms if a in table.algorithms]
    # the ablation table only when an ablation variant is present (its GoFAR
    # column is a separate set of runs, not a second reference for gofar)
    if not tasks or not algorithms or not set(algorithms) - main_algorithms:
        return []
    cells = {(t, a): (*table.values[t][a], None) for t in tasks for a in algorithms}
    decimals = DECIMALS[table.metric]

    def fmt(mean: float, std: float, _n: None) -> str:
        return f"{_paper_num(mean, decimals)} ± {_paper_num(std, decimals)}"

    lines = [
        f"**Paper ({PAPER_CITATION}, table {table.number})**: {table.caption}, "
        f"mean ± std over {PAPER_SEEDS} seeds, for the tasks and algorithms above. "
        "Bold and average rank are recomputed over these cells only.",
        "",
        *_markdown_table(
            tasks,
            algorithms,
            cells,
            higher_is_better=HIGHER_IS_BETTER[table.metric],
            fmt=fmt,
        ),
        "",
    ]
    if table.average_rank is not None:
        own = ", ".join(
            f"{display_name(a)} {table.average_rank[a]:g}"
            for a in algorithms
            if a in table.average_rank
        )
        lines += [
            f"The paper's own average-rank row covers all {len(table.tasks)} tasks and "
            f"{len(table.algorithms)} methods: {own}.",
            "",
        ]
    note = _her_note(table, tasks, algorithms) if her_note else None
    if note:
        lines += [note, ""]
    return lines


def _runs_section(summary: Summary) -> list[str]:
    lines = [
        "## Runs",
        "",
        "| Task | Algorithm | Seeds | Unfinished | Updates | Dataset sha256 | Same dataset |",
        "|---|---|---|---|---|---|---|",
    ]
    for (task, algorithm), group in _groups(summary.runs).items():
        finished = [r for r in group if r.finished]
        unfinished = [r for r in group if not r.finished]
        shas = sorted({r.dataset_sha256 for r in group} - {None})
        same = "?" if not shas else ("yes" if len(shas) == 1 else "**no**")
        updates = sorted({r.updates for r in finished if r.updates is not None})
        cols = [
            task,
            display_name(algorithm),
            ", ".join(str(r.seed) for r in group),
            ", ".join(f"{r.seed} ({r.updates or 0}/{r.target_updates})" for r in unfinished)
            or _MISSING,
            ", ".join(str(u) for u in updates) or _MISSING,
            ", ".join(f"`{s[:12]}`" for s in shas) or "?",
            same,
        ]
        lines.append("| " + " | ".join(cols) + " |")
    return lines


def format_markdown(
    summary: Summary, *, paper: bool = True, root: str | os.PathLike | None = None
) -> str:
    """The report as Markdown: warnings, one table per metric (+ the paper's), the runs."""
    n_done = sum(r.finished for r in summary.runs)
    n_open = len(summary.runs) - n_done
    lines = ["# Results", ""]
    where = f" under `{root}`" if root is not None else ""
    lines += [
        f"{len(summary.runs)} runs{where} ({n_done} finished, {n_open} unfinished). "
        "Cells: mean ± sample std over seeds (number of seeds) of each run's final "
        "evaluation; **bold** = best in the row (ties all bold); "
        f"{_MISSING} = no run. Average rank: per task, 1 = best (ties share the average "
        "rank), averaged over the tasks an algorithm has.",
        "",
    ]
    if not summary.include_unfinished and n_open:
        lines += ["Unfinished runs appear in the learning curves only.", ""]
    for w in summary.warnings:
        lines += [f"> **Warning:** {w}", ""]
    if paper:
        lines += [f"Paper seed counts: {SEEDS_NOTE}.", ""]

    her_noted = False

    for metric in summary.metrics:
        better = "higher" if HIGHER_IS_BETTER[metric] else "lower"
        lines += [f"## {METRIC_TITLES[metric]} ({better} is better)", ""]
        if not summary.cells:
            lines += ["No finished runs yet.", ""]
            continue
        d = DECIMALS[metric]
        cells = {k: (c.mean, c.std, c.n) for k, c in summary.table(metric).items()}
        lines += _markdown_table(
            summary.tasks,
            summary.algorithms,
            cells,
            higher_is_better=HIGHER_IS_BETTER[metric],
            fmt=lambda mean, std, n, d=d: format_cell(mean, std, n, d),
        )
        lines.append("")
        if paper:
            tables = paper_tables_for(metric)
            main = set(tables[0].algorithms) if tables else set()
            for i, table in enumerate(tables):
                section = _paper_section(
                    table,
                    summary.tasks,
                    summary.algorithms,
                    main if i else set(),
                    her_note=not her_noted,  # the rates hold for tables 4-6: say it once
                )
                her_noted = her_noted or any("HER relabelling" in line for line in section)
                lines += section
    lines += _runs_section(summary)
    return "\n".join(lines) + "\n"


def _write_csv(summary: Summary, path: Path) -> None:
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["task", "algorithm", "metric", "mean", "std", "n", "seeds"])
        for task in summary.tasks:
            for algorithm in summary.algorithms:
                for metric, c in summary.cells.get((task, algorithm), {}).items():
                    seeds = " ".join(str(s) for s in c.seeds)
                    writer.writerow(
                        [task, algorithm, metric, repr(c.mean), repr(c.std), c.n, seeds]
                    )


# ---------------------------------------------------------------------------
# learning curves


def _aligned(runs: Sequence[Run], metric: str) -> tuple[np.ndarray, np.ndarray] | None:
    # the values of each seed at the updates all seeds evaluated at
    common = runs[0].curve["update"]
    for r in runs[1:]:
        common = np.intersect1d(common, r.curve["update"])
    if not len(common):
        return None
    stacked = np.stack([r.curve[metric][np.searchsorted(r.curve["update"], common)] for r in runs])
    return common, stacked


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]", "_", name)


def plot_learning_curves(
    runs: Sequence[Run], out_dir: str | os.PathLike, *, metrics: Sequence[str] = METRICS
) -> list[Path]:
    """Write ``curves_<task>.png`` per task: each metric vs update, mean ± std over seeds.

    Seeds are aligned on the updates they all evaluated at; when they share
    none, each seed is drawn faintly instead. Headless (no pyplot, Agg canvas).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    metrics = _check_metrics(metrics)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    algorithms = _order({r.algorithm for r in runs}, ALGORITHM_ORDER)
    palette = [f"C{i % 10}" for i in range(len(algorithms))]
    colors = dict(zip(algorithms, palette, strict=True))  # same colour on every task
    paths = []
    for task in _order({r.task for r in runs}, TASK_ORDER):
        groups = {
            a: [r for r in g if len(r.curve["update"])]
            for (t, a), g in _groups(runs).items()
            if t == task
        }
        groups = {a: g for a, g in groups.items() if g}
        fig = Figure(figsize=(5 * len(metrics), 4), layout="constrained")
        FigureCanvasAgg(fig)
        axes = fig.subplots(1, len(metrics), squeeze=False)[0]
        for ax, metric in zip(axes, metrics, strict=True):
            for a, group in groups.items():
                label = f"{display_name(a)} ({len(group)})"
                aligned = _aligned(group, metric)
                if aligned is None:
                    for i, r in enumerate(group):
                        ax.plot(
                            r.curve["update"],
                            r.curve[metric],
                            color=colors[a],
                            alpha=0.35,
                            label=f"{label}, unaligned" if i == 0 else None,
                        )
                    continue
                x, values = aligned
                mean = values.mean(axis=0)
                std = values.std(axis=0, ddof=1) if len(values) > 1 else np.zeros_like(mean)
                ax.plot(x, mean, color=colors[a], marker="o", markersize=2.5, label=label)
                ax.fill_between(x, mean - std, mean + std, color=colors[a], alpha=0.2)
            ax.set_xlabel("gradient updates")
            ax.set_title(METRIC_TITLES[metric])
            ax.grid(alpha=0.3)
        if groups:
            axes[0].legend(title="algorithm (seeds)", fontsize="small")
            counts = sorted({len(g) for g in groups.values()})
            seeds = f"{counts[0]}" if len(counts) == 1 else f"{counts[0]}-{counts[-1]}"
            fig.suptitle(f"{task}: mean ± std over {seeds} seed(s) per algorithm")
        else:
            fig.suptitle(f"{task}: no evaluations yet")
        path = out_dir / f"curves_{_safe(task)}.png"
        fig.savefig(path, dpi=100)
        paths.append(path)
    return paths


#: training diagnostics of the GoFAR family, read from the CSV logger's files
#: (``<run>/logs/scalars/train/<name>.csv``): (panel title, [(series, label, style)])
DIAGNOSTIC_PANELS = (
    (
        "discriminator mean logit",
        [
            ("discriminator/logits_positive", "positive pairs (g, g)", "-"),
            ("discriminator/logits_negative", "data pairs (ag, g)", "--"),
        ],
    ),
    (
        "V(s) and its chi^2 fixed point",
        [
            ("value_mean", "mean V(s)", "-"),
            ("value_fixed_point", "(1 + mean r) / (1 - gamma)", ":"),
        ],
    ),
    ("policy weight zero fraction", [("weight_zero_fraction", "w = 0", "-")]),
    (
        "TD residual quantiles",
        [
            ("residual_q10", "q10", ":"),
            ("residual_q50", "median", "-"),
            ("residual_q90", "q90", "--"),
        ],
    ),
)


def load_train_scalars(run: Run, names: Sequence[str]) -> dict[str, np.ndarray]:
    """``{name: [[step, value], ...]}`` from a run's CSV logger files (missing ones left out)."""
    out = {}
    for name in names:
        path = run.path / "logs" / "scalars" / "train" / f"{name}.csv"
        if not path.exists():
            continue
        try:
            data = np.loadtxt(path, delimiter=",", ndmin=2)
        except ValueError:  # a partly written last line of a running job
            rows = [ln.split(",") for ln in path.read_text().splitlines()]
            data = np.array([r for r in rows if len(r) == 2], dtype=float).reshape(-1, 2)
        if len(data):
            out[name] = data[np.argsort(data[:, 0], kind="stable")]
    return out


def _seed_mean(curves: Sequence[np.ndarray], smooth: int) -> tuple[np.ndarray, np.ndarray]:
    # the mean over the seeds that logged each step (seeds may be at different points),
    # then a centred moving average over ``smooth`` log points (single batches are noisy)
    steps = np.unique(np.concatenate([c[:, 0] for c in curves]))
    table = np.full((len(curves), len(steps)), np.nan)
    for i, c in enumerate(curves):
        table[i, np.searchsorted(steps, c[:, 0])] = c[:, 1]
    mean = np.nanmean(table, axis=0)
    if smooth > 1 and len(mean) >= smooth:
        kernel = np.ones(smooth) / smooth
        padded = np.pad(mean, (smooth // 2, smooth - 1 - smooth // 2), mode="edge")
        mean = np.convolve(padded, kernel, mode="valid")
    return steps, mean


def plot_training_diagnostics(
    runs: Sequence[Run], out_dir: str | os.PathLike, *, smooth: int = 5
) -> list[Path]:
    """Write ``diagnostics_<task>.png`` for tasks with GoFAR-family runs that logged diagnostics.

    Panels: the discriminator's mean logit on positive and on data pairs; mean
    V(s) next to its predicted fixed point ``(1 + mean r) / (1 - gamma)``; the
    policy weights' zero fraction; the TD residual's 10/50/90% quantiles. One
    colour per algorithm: the mean over the seeds that logged each step, as a
    moving average over ``smooth`` logged points.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    names = [series for _, lines in DIAGNOSTIC_PANELS for series, _, _ in lines]
    out_dir = Path(out_dir)
    paths = []
    for task in _order({r.task for r in runs}, TASK_ORDER):
        logged = {}
        for (t, a), group in _groups(runs).items():
            if t != task:
                continue
            scalars = [load_train_scalars(r, names) for r in group]
            scalars = [sc for sc in scalars if "value_fixed_point" in sc]
            if scalars:
                logged[a] = scalars
        if not logged:
            continue
        out_dir.mkdir(parents=True, exist_ok=True)
        fig = Figure(figsize=(5 * len(DIAGNOSTIC_PANELS), 4), layout="constrained")
        FigureCanvasAgg(fig)
        axes = fig.subplots(1, len(DIAGNOSTIC_PANELS), squeeze=False)[0]
        algorithms = _order(logged, ALGORITHM_ORDER)
        for ax, (title, lines) in zip(axes, DIAGNOSTIC_PANELS, strict=True):
            for i, a in enumerate(algorithms):
                for series, label, style in lines:
                    curves = [sc[series] for sc in logged[a] if series in sc]
                    if not curves:
                        continue
                    steps, mean = _seed_mean(curves, smooth)
                    ax.plot(
                        steps,
                        mean,
                        linestyle=style,
                        color=f"C{i % 10}",
                        label=f"{display_name(a)}: {label}",
                    )
            ax.set_xlabel("gradient updates")
            ax.set_title(title)
            ax.grid(alpha=0.3)
            ax.legend(fontsize="x-small")
        counts = sorted({len(v) for v in logged.values()})
        fig.suptitle(
            f"{task}: training diagnostics, mean over up to {counts[-1]} seed(s), "
            f"moving average of {smooth} logged batches"
        )
        path = out_dir / f"diagnostics_{_safe(task)}.png"
        fig.savefig(path, dpi=100)
        paths.append(path)
    return paths


# ---------------------------------------------------------------------------
# all together


@dataclass
class ReportResult:
    """What :func:`build_report` produced."""

    markdown: str
    summary: Summary
    files: list[Path]
    warnings: list[str]


def build_report(
    runs_root: str | os.PathLike,
    out_dir: str | os.PathLike | None = None,
    *,
    metrics: Sequence[str] = METRICS,
    include_unfinished: bool = False,
    paper: bool = True,
    plots: bool = True,
    quiet: bool = False,
) -> ReportResult:
    """Find the runs under ``runs_root`` and write ``results.md``, ``results.csv`` and curves.

    ``out_dir`` defaults to ``<runs_root>/report``. Warnings (unfinished runs,
    differing datasets) go to stderr unless ``quiet``, and into the Markdown.
    """
    metrics = _check_metrics(metrics)
    root = Path(runs_root)
    out = Path(out_dir) if out_dir is not None else root / "report"
    runs = find_runs(root, metrics=metrics)
    summary = summarize(runs, metrics=metrics, include_unfinished=include_unfinished)
    markdown = format_markdown(summary, paper=paper, root=root)
    out.mkdir(parents=True, exist_ok=True)
    files = [out / "results.md", out / "results.csv"]
    files[0].write_text(markdown)
    _write_csv(summary, files[1])
    if plots:
        files += plot_learning_curves(runs, out, metrics=metrics)
        files += plot_training_diagnostics(runs, out)
    if not quiet:
        for w in summary.warnings:
            print(f"warning: {w}", file=sys.stderr)
    return ReportResult(markdown, summary, files, list(summary.warnings))
