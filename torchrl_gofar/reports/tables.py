"""The report's numbers and tables: statistics over seeds, ranks, Markdown and CSV.

:func:`summarize` turns runs (:mod:`torchrl_gofar.reports.runs`) into one
cell per (task, run label) and metric, mean and sample std over seeds, with
warnings about the runs themselves (unfinished and diverged runs, seeds or
algorithms trained on different datasets); :func:`format_markdown` lays them
out as the paper does (a row per task, a column per method, the best cell of
each row in bold, an average-rank row), each table followed by the paper's
numbers for the same tasks and algorithms (matched by algorithm name, whatever
the runs' labels), then GoFAR's ablation table and a closing "Runs" table
(seeds, unfinished and diverged runs, update counts, dataset checksums and
training wall time per task and method, and the machines the runs name).

GoFAR's ablation variants (HER, Binary, KL) are reported beside the GoFAR profile
they are built on, not as extra methods of the main tables (4-6):
:func:`split_ablations` decides which runs form the main comparison and which the
ablation table (7), :func:`main_comparison` restricts a summary to the former.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from torchrl_gofar.evaluation import METRICS
from torchrl_gofar.reports.paper import (
    BEST_HER_RATE,
    PAPER_ABLATION,
    PAPER_CITATION,
    PAPER_SEEDS,
    PAPER_TABLES,
    SEEDS_NOTE,
    PaperTable,
    paper_column,
    paper_tables_for,
)
from torchrl_gofar.reports.runs import (
    TASK_ORDER,
    Run,
    _order,
    _sort_key,
    check_duplicates,
    check_metrics,
    group_runs,
    order_labels,
)
from torchrl_gofar.reports.significance import SIGNIFICANCE_LEVEL, welch_t_test
from torchrl_gofar.training.algorithms import ALGORITHMS, display_name

__all__ = [
    "ABLATION_BASE",
    "DECIMALS",
    "DISPLAY_NAMES",
    "HIGHER_IS_BETTER",
    "METRIC_TITLES",
    "CellStats",
    "Summary",
    "ablation_section",
    "average_ranks",
    "format_cell",
    "format_markdown",
    "gofar_against_best_other",
    "main_comparison",
    "rank_values",
    "split_ablations",
    "summarize",
    "write_csv",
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
DISPLAY_NAMES: dict[str, str] = {name: spec.display for name, spec in ALGORITHMS.items()}

_TIE_TOL = 1e-12

#: the ablation variants (table 7's columns that are not in tables 4-6)
_ABLATION_ONLY = frozenset(PAPER_ABLATION.algorithms) - frozenset(
    PAPER_TABLES["discounted_return"].algorithms
)
#: the GoFAR profile the ablation configs are variants of (configs/algorithm/gofar_her.yaml,
#: gofar_binary.yaml, gofar_kl.yaml: the public code's settings, with which the authors made
#: table 7; tests/test_report.py checks the configs): the ablation table's GoFAR column
ABLATION_BASE = "gofar"

#: an empty table cell
_MISSING = "—"


# ---------------------------------------------------------------------------
# formatting and ranks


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

    ``means`` maps ``(task, algorithm)`` to a mean (an algorithm here is any
    column: the report ranks run labels); missing or non-finite cells are left
    out of that task's ranking. Algorithms with no cell are omitted.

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
    """Per-(task, run label) statistics of the runs' final metrics.

    Attributes:
        cells: ``(task, label) -> metric -> CellStats``.
        tasks, algorithms: those with at least one cell, in table order;
            ``algorithms`` holds the run labels (the methods: the algorithm
            names unless runs were labelled, see :func:`~torchrl_gofar.reports.runs.label_runs`).
        runs: every run (the curves use them all).
        warnings: problems worth a look (unfinished or diverged runs, differing datasets).
        diverged: ``(task, label) ->`` the number of its runs that diverged (left out of
            the cell's statistics; the tables print the count beside the cell).
        algorithm_of: label -> algorithm name (a label missing here is one).
        display_names: label -> table header (default: the algorithm's display name).
    """

    metrics: tuple[str, ...]
    tasks: tuple[str, ...]
    algorithms: tuple[str, ...]
    cells: dict[tuple[str, str], dict[str, CellStats]]
    runs: tuple[Run, ...]
    include_unfinished: bool = False
    warnings: list[str] = field(default_factory=list)
    algorithm_of: dict[str, str] = field(default_factory=dict)
    display_names: dict[str, str] = field(default_factory=dict)
    diverged: dict[tuple[str, str], int] = field(default_factory=dict)

    def table(self, metric: str) -> dict[tuple[str, str], CellStats]:
        """``(task, label) -> CellStats`` for one metric."""
        return {k: v[metric] for k, v in self.cells.items()}

    def algorithm(self, label: str) -> str:
        """The algorithm name of a run label."""
        return self.algorithm_of.get(label, label)

    def display(self, label: str) -> str:
        """A run label as a table header."""
        return self.display_names.get(label) or display_name(label)


def _std(values: np.ndarray) -> float:
    return float(np.std(values, ddof=1)) if len(values) > 1 else 0.0


def summarize(
    runs: Sequence[Run],
    *,
    metrics: Sequence[str] = METRICS,
    include_unfinished: bool = False,
) -> Summary:
    """Mean and std over seeds of each run's final metrics, per (task, run label).

    Finished runs use ``final.json``; unfinished ones are left out, or with
    ``include_unfinished`` enter with their last evaluation. The runs keep
    their labels (:func:`~torchrl_gofar.reports.runs.find_runs` gives them).
    """
    metrics = check_metrics(metrics)
    check_duplicates(runs)
    warnings = _unfinished_warnings(runs, include_unfinished)

    cells: dict[tuple[str, str], dict[str, CellStats]] = {}
    for key, group in group_runs(runs).items():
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
    warnings += _dataset_warnings(runs)

    algorithm_of = {r.label: r.algorithm for r in runs}
    diverged = {
        key: n
        for key, group in group_runs(runs).items()
        if (n := sum(r.diverged is not None for r in group))
    }
    return Summary(
        metrics=metrics,
        # a (task, label) whose every run diverged has no cell but still a place in the table
        tasks=tuple(_order({t for t, _ in [*cells, *diverged]}, TASK_ORDER)),
        algorithms=tuple(order_labels({a: algorithm_of[a] for _, a in [*cells, *diverged]})),
        cells=cells,
        runs=tuple(sorted(runs, key=_sort_key)),
        include_unfinished=include_unfinished,
        warnings=warnings,
        algorithm_of=algorithm_of,
        display_names={r.label: r.display for r in runs},
        diverged=diverged,
    )


# ---------------------------------------------------------------------------
# what the report says about the runs themselves


def _unfinished_warnings(runs: Sequence[Run], include_unfinished: bool) -> list[str]:
    warnings = []
    unfinished = [r for r in runs if not r.finished and r.diverged is None]
    if unfinished:
        how = "tables use their last evaluation" if include_unfinished else "curves only"
        listed = ", ".join(
            f"{r.name} (update {r.updates or 0}/{r.target_updates})" for r in unfinished
        )
        warnings.append(f"{len(unfinished)} unfinished run(s) without final.json ({how}): {listed}")
    lost = [r for r in runs if r.diverged is not None]
    if lost:
        listed = "; ".join(f"{r.name} ({_diverged_at(r)})" for r in lost)
        warnings.append(
            f"{len(lost)} run(s) diverged (a non-finite loss or weight stopped them; left out "
            f"of the tables, counted in their cells, curves up to the divergence): {listed}"
        )
    return warnings


def _diverged_at(run: Run) -> str:
    d = run.diverged or {}
    return f"update {d.get('update', '?')}/{run.target_updates}: {d.get('reason', '?')}"


def _dataset_warnings(runs: Sequence[Run]) -> list[str]:
    warnings = []
    for (task, label), group in group_runs(runs).items():
        shas = {r.dataset_sha256 for r in group} - {None}
        if len(shas) > 1:
            warnings.append(
                f"{task} / {label}: seeds used different datasets "
                f"({', '.join(sorted(s[:12] for s in shas))})"
            )
    for task in _order({r.task for r in runs}, TASK_ORDER):
        shas = {r.dataset_sha256 for r in runs if r.task == task} - {None}
        if len(shas) > 1:
            warnings.append(f"{task}: the algorithms were not all trained on the same dataset")
    return warnings


def _process_seconds(runs: Sequence[Run]) -> tuple[float, int]:
    """The finished runs' training seconds counted once per process (stacked members share
    their process's wall time) and the number of processes."""
    timed = [r for r in runs if r.finished and r.wall_time_s is not None]
    seconds = sum(r.wall_time_s / r.stacked_members for r in timed)
    return seconds, round(sum(1 / r.stacked_members for r in timed))


def _wall_cell(runs: Sequence[Run]) -> str:
    seconds, processes = _process_seconds(runs)
    if not processes:
        return _MISSING
    seeds = sum(r.finished and r.wall_time_s is not None for r in runs)
    unit = "process" if processes == 1 else "processes"
    return f"{seconds:,.0f} s ({processes} {unit}, {seeds} seed{'s' if seeds != 1 else ''})"


def _machines_note(runs: Sequence[Run]) -> list[str]:
    machines: dict[str, int] = {}
    for r in runs:
        if r.finished and r.machine:
            machines[r.machine] = machines.get(r.machine, 0) + 1
    if not machines:
        return []
    seconds, processes = _process_seconds(runs)
    listed = "; ".join(f"{m} ({n} runs)" for m, n in sorted(machines.items()))
    return [
        "",
        f"Machines (from `final.json`): {listed}. Wall time: `final.json`'s training time, "
        "counted once per process (stacked seeds share one); "
        f"{seconds / 3600:,.1f} h in all over {processes} processes (some ran side by side).",
    ]


def _runs_section(summary: Summary) -> list[str]:
    lines = [
        "## Runs",
        "",
        "| Task | Algorithm | Seeds | Unfinished | Diverged | Updates | Dataset sha256 "
        "| Same dataset | Wall time |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for (task, label), group in group_runs(summary.runs).items():
        finished = [r for r in group if r.finished]
        unfinished = [r for r in group if not r.finished and r.diverged is None]
        lost = [r for r in group if r.diverged is not None]
        shas = sorted({r.dataset_sha256 for r in group} - {None})
        same = "?" if not shas else ("yes" if len(shas) == 1 else "**no**")
        updates = sorted({r.updates for r in finished if r.updates is not None})
        cols = [
            task,
            summary.display(label),
            ", ".join(str(r.seed) for r in group),
            ", ".join(f"{r.seed} ({r.updates or 0}/{r.target_updates})" for r in unfinished)
            or _MISSING,
            ", ".join(f"{r.seed} (update {(r.diverged or {}).get('update', '?')})" for r in lost)
            or _MISSING,
            ", ".join(str(u) for u in updates) or _MISSING,
            ", ".join(f"`{s[:12]}`" for s in shas) or "?",
            same,
            _wall_cell(group),
        ]
        lines.append("| " + " | ".join(cols) + " |")
    return lines + _machines_note(summary.runs)


# ---------------------------------------------------------------------------
# the main comparison and the ablation table


def split_ablations(summary: Summary) -> tuple[list[str], list[str]]:
    """The run labels of the main comparison (tables 4-6) and of the ablation table (7).

    Ablation variants (GoFAR (HER), (Binary), (KL)) go to the ablation table only, with
    the GoFAR runs of their base profile (:data:`ABLATION_BASE`); those base runs stay in
    the main tables unless another GoFAR profile is there (the comparison's GoFAR:
    one GoFAR column per table, so the average ranks compare the paper's five methods).
    Without ablation variants every label is the main comparison's.

    >>> s = Summary((), (), ("gofar", "gofar_her", "gofar_paper", "wgcsl"), {}, ())
    >>> split_ablations(s)
    (['gofar_paper', 'wgcsl'], ['gofar', 'gofar_her'])
    """
    labels = list(summary.algorithms)
    ablations = [a for a in labels if paper_column(summary.algorithm(a)) in _ABLATION_ONLY]
    if not ablations:
        return labels, []
    base = [a for a in labels if summary.algorithm(a) == ABLATION_BASE]
    other_gofar = [
        a
        for a in labels
        if a not in ablations and a not in base and paper_column(summary.algorithm(a)) == "gofar"
    ]
    main = [a for a in labels if a not in ablations and (a not in base or not other_gofar)]
    return main, [a for a in labels if a in base or a in ablations]


def _restrict(summary: Summary, labels: Sequence[str]) -> Summary:
    """``summary`` with only ``labels`` as columns (and the tasks where they have a place)."""
    keep = set(labels)
    placed = {t for t, a in [*summary.cells, *summary.diverged] if a in keep}
    return dataclasses.replace(
        summary,
        algorithms=tuple(a for a in summary.algorithms if a in keep),
        tasks=tuple(t for t in summary.tasks if t in placed),
    )


def main_comparison(summary: Summary) -> Summary:
    """``summary`` with the main comparison's labels only (:func:`split_ablations`)."""
    return _restrict(summary, split_ablations(summary)[0])


# ---------------------------------------------------------------------------
# Markdown


def _markdown_table(
    tasks: Sequence[str],
    algorithms: Sequence[str],
    cells: Mapping[tuple[str, str], tuple[float, float, int | None]],
    *,
    higher_is_better: bool,
    fmt: Callable[..., str],
    names: Callable[[str], str] = display_name,
    notes: Mapping[tuple[str, str], str] | None = None,
) -> list[str]:
    # cells: (task, column) -> (mean, std, n or None); fmt(mean, std, n) -> str;
    # names(column) -> its header; notes: (task, column) -> text after the cell
    lines = [
        "| Task | " + " | ".join(names(a) for a in algorithms) + " |",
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
        starred = _significant_winner(ranks, {a: cells[(task, a)] for a in present})
        row = []
        for a in algorithms:
            if (task, a) not in cells:
                row.append(_MISSING + (notes or {}).get((task, a), ""))
                continue
            text = fmt(*cells[(task, a)]) + (" ⋆" if a == starred else "")
            text += (notes or {}).get((task, a), "")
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


def _significant_winner(
    ranks: Mapping[str, float], cells: Mapping[str, tuple[float, float, int | None]]
) -> str | None:
    """The row's single best column if Welch's test puts it significantly above the second
    best (the paper's star), else None; cells without a seed count (the paper's) never star."""
    order = sorted(ranks, key=ranks.__getitem__)
    if len(order) < 2 or ranks[order[0]] == ranks[order[1]]:
        return None
    (m1, s1, n1), (m2, s2, n2) = cells[order[0]], cells[order[1]]
    if n1 is None or n2 is None:
        return None
    p = welch_t_test(m1, s1, n1, m2, s2, n2).p
    return order[0] if p < SIGNIFICANCE_LEVEL else None


def gofar_against_best_other(summary: Summary, metric: str) -> list[str]:
    """Welch's test of each GoFAR label against the best non-GoFAR label of each task.

    GoFAR labels are those of the ``gofar`` / ``gofar_paper`` algorithms; the
    others exclude the GoFAR family (its ablations are not baselines).
    """
    higher = HIGHER_IS_BETTER[metric]
    pick = max if higher else min
    table = summary.table(metric)
    ours = [a for a in summary.algorithms if summary.algorithm(a) in ("gofar", "gofar_paper")]
    others = [a for a in summary.algorithms if not summary.algorithm(a).startswith("gofar")]
    lines = []
    for label in ours:
        for task in summary.tasks:
            rivals = [
                a for a in others if (task, a) in table and math.isfinite(table[(task, a)].mean)
            ]
            if (task, label) not in table or not rivals:
                continue
            rival = pick(rivals, key=lambda a: table[(task, a)].mean)
            g, o = table[(task, label)], table[(task, rival)]
            p = welch_t_test(g.mean, g.std, g.n, o.mean, o.std, o.n).p
            if g.mean == o.mean:
                verdict = "level"
            else:
                verdict = "better" if (g.mean > o.mean) == higher else "worse"
            if math.isfinite(p):
                verdict += ", significant" if p < SIGNIFICANCE_LEVEL else ", not significant"
            lines.append(
                f"| {task} | {summary.display(label)} | {summary.display(rival)} | "
                f"{g.mean - o.mean:+.{DECIMALS[metric]}f} | "
                f"{'—' if not math.isfinite(p) else f'{p:.3g}'} | {verdict} |"
            )
    if not lines:
        return []
    return [
        f"Welch's t-test of GoFAR against the best other method per task ({METRIC_TITLES[metric].lower()};"
        f" two-sided, ⋆ in the table above = best cell significantly above the second best at "
        f"{SIGNIFICANCE_LEVEL}):",
        "",
        "| Task | GoFAR | best other | difference | p | verdict |",
        "|---|---|---|---:|---:|---|",
        *lines,
        "",
    ]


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
    # ``algorithms``: algorithm names (the paper's columns), not run labels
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


def _paper_sections(summary: Summary, metric: str, her_noted: bool) -> tuple[list[str], bool]:
    """The paper's tables for ``metric`` (columns: the runs' algorithms, each once), and whether
    the HER note has been written (the rates hold for tables 4-6: say it once)."""
    algorithms = list(dict.fromkeys(paper_column(summary.algorithm(a)) for a in summary.algorithms))
    tables = paper_tables_for(metric)
    main = set(tables[0].algorithms) if tables else set()
    lines: list[str] = []
    for i, table in enumerate(tables):
        section = _paper_section(
            table, summary.tasks, algorithms, main if i else set(), her_note=not her_noted
        )
        her_noted = her_noted or any("HER relabelling" in line for line in section)
        lines += section
    return lines, her_noted


def format_markdown(
    summary: Summary, *, paper: bool = True, root: str | os.PathLike | None = None
) -> str:
    """The report as Markdown: warnings, one table per metric (+ the paper's), the runs.

    A column per run label; the paper's tables have a column per algorithm.
    """
    n_done = sum(r.finished for r in summary.runs)
    n_lost = sum(r.diverged is not None for r in summary.runs)
    n_open = len(summary.runs) - n_done - n_lost
    lines = ["# Results", ""]
    where = f" under `{root}`" if root is not None else ""
    lines += [
        f"{len(summary.runs)} runs{where} ({n_done} finished, {n_open} unfinished"
        + (f", {n_lost} diverged" if n_lost else "")
        + "). Cells: mean ± sample std over seeds (number of seeds) of each run's final "
        "evaluation"
        + (
            " (diverged runs are left out and counted beside the cell: +1 diverged)"
            if n_lost
            else ""
        )
        + "; **bold** = best in the row (ties all bold); ⋆ = best cell significantly "
        f"above the second best (Welch's t-test, two-sided, p < {SIGNIFICANCE_LEVEL}); "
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

    ablation_labels = split_ablations(summary)[1]
    main = main_comparison(summary)
    her_noted = False
    for metric in summary.metrics:
        better = "higher" if HIGHER_IS_BETTER[metric] else "lower"
        lines += [f"## {METRIC_TITLES[metric]} ({better} is better)", ""]
        if not main.cells or not main.algorithms:
            empty = "No finished runs yet." if not main.cells else "Only ablation variants (below)."
            lines += [empty, ""]
            continue
        lines += [*_our_table(main, metric), ""]
        if paper:
            section, her_noted = _paper_sections(main, metric, her_noted)
            lines += section
    tests = [line for metric in main.metrics for line in gofar_against_best_other(main, metric)]
    if tests:
        lines += ["## GoFAR against the best other method", "", *tests]
    if ablation_labels:
        lines += ablation_section(_restrict(summary, ablation_labels), paper=paper)
    lines += _runs_section(summary)
    return "\n".join(lines) + "\n"


def _our_table(summary: Summary, metric: str) -> list[str]:
    d = DECIMALS[metric]
    cells = {k: (c.mean, c.std, c.n) for k, c in summary.table(metric).items()}
    return _markdown_table(
        summary.tasks,
        summary.algorithms,
        cells,
        higher_is_better=HIGHER_IS_BETTER[metric],
        fmt=lambda mean, std, n, d=d: format_cell(mean, std, n, d),
        names=summary.display,
        notes={k: f" +{n} diverged" for k, n in summary.diverged.items()},
    )


def ablation_section(summary: Summary, *, paper: bool) -> list[str]:
    """Table 7's layout: GoFAR (its :data:`ABLATION_BASE` runs) beside its variants, one
    table per metric, the paper's table 7 after ours for its metric."""
    base = [a for a in summary.algorithms if summary.algorithm(a) == ABLATION_BASE]
    where = (
        f"GoFAR here is the `{ABLATION_BASE}` profile the variants are built on "
        "(configs/algorithm/gofar_her.yaml, gofar_binary.yaml, gofar_kl.yaml), so each "
        "column differs from it in one component"
    )
    lines = [
        "## GoFAR ablations (table 7)",
        "",
        where + ("." if base else f"; no `{ABLATION_BASE}` run yet."),
        "",
    ]
    for metric in summary.metrics:
        if not summary.cells:
            break
        better = "higher" if HIGHER_IS_BETTER[metric] else "lower"
        lines += [
            f"### {METRIC_TITLES[metric]} ({better} is better)",
            "",
            *_our_table(summary, metric),
        ]
        lines.append("")
        if paper and metric == PAPER_ABLATION.metric:
            columns = list(  # the paper's GoFAR column even before our base runs exist
                dict.fromkeys(
                    ["gofar", *(paper_column(summary.algorithm(a)) for a in summary.algorithms)]
                )
            )
            lines += _paper_section(
                PAPER_ABLATION,
                summary.tasks,
                columns,
                set(PAPER_TABLES["discounted_return"].algorithms),
                her_note=False,
            )
    return lines


def write_csv(summary: Summary, path: Path) -> None:
    """``results.csv``: a row per (task, run label, metric); the ``algorithm`` column holds
    the label."""
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["task", "algorithm", "metric", "mean", "std", "n", "seeds"])
        for task in summary.tasks:
            for label in summary.algorithms:
                for metric, c in summary.cells.get((task, label), {}).items():
                    seeds = " ".join(str(s) for s in c.seeds)
                    writer.writerow([task, label, metric, repr(c.mean), repr(c.std), c.n, seeds])
