"""The report's figures: learning curves and GoFAR training diagnostics, one figure per task.

* ``curves_<task>.png`` (:func:`plot_learning_curves`): the metrics against
  gradient updates, mean ± std over seeds per run label;
* ``summary_<metric>.png`` (:func:`plot_summary`): every task's final
  metric per run label (bars, mean ± std over seeds) beside the paper's
  value for the same algorithm (tables 4-6, black markers);
* ``diagnostics_<task>.png`` (:func:`plot_training_diagnostics`): for
  GoFAR-family runs with CSV logs (:func:`load_train_scalars`), the
  discriminator's logits, V(s) beside its fixed point, the weight-zero
  fraction and the residual quantiles.

Headless: matplotlib's Agg canvas, no pyplot; matplotlib is imported only when
a figure is drawn.
"""

from __future__ import annotations

import os
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from torchrl_gofar.evaluation import METRICS
from torchrl_gofar.reports.paper import PAPER_TABLES, paper_column
from torchrl_gofar.reports.runs import (
    TASK_ORDER,
    Run,
    _order,
    check_metrics,
    group_runs,
    order_labels,
)
from torchrl_gofar.reports.tables import METRIC_TITLES, Summary, main_comparison

__all__ = [
    "DIAGNOSTIC_PANELS",
    "load_train_scalars",
    "plot_learning_curves",
    "plot_summary",
    "plot_training_diagnostics",
]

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


def _figure(panels: int) -> tuple[Any, Any]:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(5 * panels, 4), layout="constrained")
    FigureCanvasAgg(fig)
    return fig, fig.subplots(1, panels, squeeze=False)[0]


def readable_limits(ax: Any, metric: str) -> None:
    """Axis ranges a reader can use even for one evaluation per run.

    Matplotlib centres a lone point in a range of a few percent of its value
    (a 10k-update point shows 9,500-10,500 and a success of 0.30 shows
    0.28-0.32); the update axis then starts at 0, and a success rate always
    spans [0, 1].
    """
    xs = np.concatenate([line.get_xdata() for line in ax.get_lines()] or [np.zeros(0)])
    if len(np.unique(xs)) == 1:
        ax.set_xlim(0, max(float(xs[0]) * 1.1, 1.0))
    if metric == "success_rate":
        ax.set_ylim(-0.03, 1.03)


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]", "_", name)


def _colors(runs: Sequence[Run]) -> dict[str, str]:
    # one colour per run label, the same on every task
    labels = order_labels({r.label: r.algorithm for r in runs})
    return {label: f"C{i % 10}" for i, label in enumerate(labels)}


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


def _plot_curve(ax: Any, group: Sequence[Run], metric: str, color: str) -> None:
    """One run label's seeds on one metric's axes: mean ± std, or each seed faintly."""
    label = f"{group[0].display} ({len(group)})"
    aligned = _aligned(group, metric)
    if aligned is None:
        for i, r in enumerate(group):
            ax.plot(
                r.curve["update"],
                r.curve[metric],
                color=color,
                alpha=0.35,
                label=f"{label}, unaligned" if i == 0 else None,
            )
        return
    x, values = aligned
    mean = values.mean(axis=0)
    std = values.std(axis=0, ddof=1) if len(values) > 1 else np.zeros_like(mean)
    ax.plot(x, mean, color=color, marker="o", markersize=2.5, label=label)
    ax.fill_between(x, mean - std, mean + std, color=color, alpha=0.2)


def plot_learning_curves(
    runs: Sequence[Run], out_dir: str | os.PathLike, *, metrics: Sequence[str] = METRICS
) -> list[Path]:
    """Write ``curves_<task>.png`` per task: each metric vs update, mean ± std over seeds,
    a line per run label.

    Seeds are aligned on the updates they all evaluated at; when they share
    none, each seed is drawn faintly instead. Headless (no pyplot, Agg canvas).
    """
    metrics = check_metrics(metrics)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    colors = _colors(runs)
    paths = []
    for task in _order({r.task for r in runs}, TASK_ORDER):
        groups = {
            label: [r for r in g if len(r.curve["update"])]
            for (t, label), g in group_runs(runs).items()
            if t == task
        }
        groups = {label: g for label, g in groups.items() if g}
        fig, axes = _figure(len(metrics))
        for ax, metric in zip(axes, metrics, strict=True):
            for label, group in groups.items():
                _plot_curve(ax, group, metric, colors[label])
            readable_limits(ax, metric)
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


# ---------------------------------------------------------------------------
# training diagnostics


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


def _logged_diagnostics(runs: Sequence[Run], task: str) -> dict[str, list[dict[str, np.ndarray]]]:
    """``label -> [the diagnostics of each seed that logged them]`` for one task."""
    names = [series for _, lines in DIAGNOSTIC_PANELS for series, _, _ in lines]
    logged = {}
    for (t, label), group in group_runs(runs).items():
        if t != task:
            continue
        scalars = [load_train_scalars(r, names) for r in group]
        scalars = [sc for sc in scalars if "value_fixed_point" in sc]
        if scalars:
            logged[label] = scalars
    return logged


def plot_training_diagnostics(
    runs: Sequence[Run], out_dir: str | os.PathLike, *, smooth: int = 5
) -> list[Path]:
    """Write ``diagnostics_<task>.png`` for tasks with GoFAR-family runs that logged diagnostics.

    Panels: the discriminator's mean logit on positive and on data pairs; mean
    V(s) next to its predicted fixed point ``(1 + mean r) / (1 - gamma)``; the
    policy weights' zero fraction; the TD residual's 10/50/90% quantiles. One
    colour per run label: the mean over the seeds that logged each step, as a
    moving average over ``smooth`` logged points.
    """
    out_dir = Path(out_dir)
    displays = {r.label: r.display for r in runs}
    paths = []
    for task in _order({r.task for r in runs}, TASK_ORDER):
        logged = _logged_diagnostics(runs, task)
        if not logged:
            continue
        out_dir.mkdir(parents=True, exist_ok=True)
        fig, axes = _figure(len(DIAGNOSTIC_PANELS))
        labels = order_labels({r.label: r.algorithm for r in runs if r.label in logged})
        for ax, (title, lines) in zip(axes, DIAGNOSTIC_PANELS, strict=True):
            for i, label in enumerate(labels):
                for series, what, style in lines:
                    curves = [sc[series] for sc in logged[label] if series in sc]
                    if not curves:
                        continue
                    steps, mean = _seed_mean(curves, smooth)
                    ax.plot(
                        steps,
                        mean,
                        linestyle=style,
                        color=f"C{i % 10}",
                        label=f"{displays[label]}: {what}",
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
# summary figure


def plot_summary(
    summary: Summary, out_dir: str | os.PathLike, *, metric: str = "success_rate"
) -> list[Path]:
    """One figure, ``summary_<metric>.png``: per task a bar per run label (mean ± std over
    seeds) and, on each bar whose algorithm is in the paper's main table, the paper's
    value (black marker ± std); the main comparison's labels only (ablation variants are
    in the report's table 7). Returns the written path (none without cells)."""
    summary = main_comparison(summary)
    if metric not in summary.metrics or not summary.cells or not summary.algorithms:
        return []
    paper = PAPER_TABLES.get(metric)
    labels, tasks = list(summary.algorithms), list(summary.tasks)
    fig, (ax,) = _figure(1)
    fig.set_size_inches(max(6.0, 1.2 * len(tasks) * max(1, len(labels)) / 2), 4)
    width = 0.8 / len(labels)
    table = summary.table(metric)
    paper_drawn = False
    for i, label in enumerate(labels):
        x = np.arange(len(tasks)) + (i - (len(labels) - 1) / 2) * width
        cells = [table.get((t, label)) for t in tasks]
        mean = [c.mean if c else np.nan for c in cells]
        std = [c.std if c else 0.0 for c in cells]
        ax.bar(x, mean, width, yerr=std, color=f"C{i % 10}", label=summary.display(label))
        algorithm = paper_column(summary.algorithm(label))
        if paper is None or algorithm not in paper.algorithms:
            continue
        ref = [paper.values.get(t, {}).get(algorithm, (np.nan, 0.0)) for t in tasks]
        ax.errorbar(
            x,
            [r[0] for r in ref],
            yerr=[r[1] for r in ref],
            fmt="D",
            color="black",
            markersize=4,
            capsize=2,
            label=None if paper_drawn else "paper (tables 4-6)",
        )
        paper_drawn = True
    ax.set_xticks(np.arange(len(tasks)), tasks, rotation=20)
    ax.set_ylabel(METRIC_TITLES.get(metric, metric))
    if metric == "success_rate":
        ax.set_ylim(0, 1.05)
    ax.legend(fontsize="x-small", ncols=2)
    path = Path(out_dir) / f"summary_{_safe(metric)}.png"
    fig.savefig(path, dpi=110)
    return [path]
