"""Result tables and learning curves from a directory of training runs.

A *run directory* is any directory (at any depth under the runs root, usually
``<root>/<task>/<algorithm>/seed<k>/``) that holds ``config.yaml`` with at least
``algorithm.name``, ``task.name``, ``seed`` and ``updates``. It also holds
``eval.csv`` (one row per evaluation: ``update, wall_time_s, episodes`` and each
metric with its ``_std`` over evaluation episodes) and, once the run finished,
``final.json`` (the final metrics, the update count and the dataset checksum).

:func:`build_report` writes, into the output directory:

* ``results.md``: one table per metric in the paper's layout (a row per task, a
  column per method, cells ``mean ± std (n)`` over seeds, the best cell of
  each row in bold, an average-rank row), each followed by the paper's numbers
  for the same tasks and algorithms, and a summary of the runs (seeds, updates,
  dataset checksums);
* ``results.csv``: the same numbers in long format;
* ``curves_<task>.png``: the three metrics against gradient updates, mean ± std
  over seeds per method;
* ``summary_<metric>.png``: every task's final success rate (else the last metric
  asked for) per method beside the paper's value (:func:`plot_summary`);
* ``diagnostics_<task>.png``: for GoFAR-family runs with CSV logs, the
  discriminator's logits, V(s) beside its fixed point, the weight-zero
  fraction and the residual quantiles (:func:`plot_training_diagnostics`).

A method is a *run label* (:func:`~torchrl_gofar.reports.runs.label_runs`):
the algorithm name, or ``config.yaml``'s ``label``, or, for runs of one
algorithm, task and seed that differ in config, the name with the differing
keys (``gofar [divergence=kl]``). The paper's tables match by algorithm name.

Unfinished runs (no ``final.json``) appear in the curves only, unless
``include_unfinished=True`` (then their last evaluation enters the tables).

The parts, in :mod:`torchrl_gofar.reports`: :mod:`~torchrl_gofar.reports.runs`
(loading and labelling runs), :mod:`~torchrl_gofar.reports.tables` (statistics,
ranks, warnings, Markdown, CSV), :mod:`~torchrl_gofar.reports.plots` (figures),
:mod:`~torchrl_gofar.reports.paper` (the paper's numbers) and
:mod:`~torchrl_gofar.reports.significance` (Welch's test); this module writes
the report's files.

From the command line: ``python recipes/report.py RUNS_ROOT``.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from torchrl_gofar.evaluation import METRICS
from torchrl_gofar.reports.plots import (
    plot_learning_curves,
    plot_summary,
    plot_training_diagnostics,
)
from torchrl_gofar.reports.runs import check_metrics, find_runs
from torchrl_gofar.reports.tables import Summary, format_markdown, summarize, write_csv

__all__ = ["ReportResult", "build_report"]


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
    metrics = check_metrics(metrics)
    root = Path(runs_root)
    out = Path(out_dir) if out_dir is not None else root / "report"
    runs = find_runs(root, metrics=metrics)
    summary = summarize(runs, metrics=metrics, include_unfinished=include_unfinished)
    markdown = format_markdown(summary, paper=paper, root=root)
    out.mkdir(parents=True, exist_ok=True)
    files = [out / "results.md", out / "results.csv"]
    files[0].write_text(markdown)
    write_csv(summary, files[1])
    if plots:
        files += plot_learning_curves(runs, out, metrics=metrics)
        files += plot_training_diagnostics(runs, out)
        # the paper's headline metric when reported, else the last one asked for
        headline = "success_rate" if "success_rate" in metrics else metrics[-1]
        files += plot_summary(summary, out, metric=headline)
    if not quiet:
        for w in summary.warnings:
            print(f"warning: {w}", file=sys.stderr)
    return ReportResult(markdown, summary, files, list(summary.warnings))
