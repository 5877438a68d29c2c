"""Reports on training runs: tables in the paper's layout, learning curves, the paper's numbers.

``recipes/report.py`` is a thin front end over :func:`build_report`; see
``docs/recipes.md``. The modules, each one concept:

* :mod:`~torchrl_gofar.reports.runs`: run directories loaded, labelled and grouped;
* :mod:`~torchrl_gofar.reports.tables`: statistics over seeds, ranks, which runs form
  the main comparison and which the ablation table, Markdown and CSV;
* :mod:`~torchrl_gofar.reports.plots`: the figures (matplotlib, imported when one is drawn);
* :mod:`~torchrl_gofar.reports.paper`: the published results, as data;
* :mod:`~torchrl_gofar.reports.significance`: Welch's t-test (the tables' stars);
* :mod:`~torchrl_gofar.reports.embed`: a report kept between two markers of a document;
* :mod:`~torchrl_gofar.reports.run_summaries`: runs' small files copied for a commit;
* :mod:`~torchrl_gofar.reports.report`: :func:`build_report`, the report's files.

The names below load their module on first use, so that ``import torchrl_gofar.reports``
imports neither torch nor matplotlib.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from torchrl_gofar._lazy import lazy_exports

if TYPE_CHECKING:
    from torchrl_gofar.reports.embed import embed_report
    from torchrl_gofar.reports.plots import (
        plot_learning_curves,
        plot_summary,
        plot_training_diagnostics,
    )
    from torchrl_gofar.reports.report import ReportResult, build_report
    from torchrl_gofar.reports.run_summaries import export_run_summaries
    from torchrl_gofar.reports.runs import Run, find_runs, label_runs, load_run
    from torchrl_gofar.reports.significance import welch_t_test
    from torchrl_gofar.reports.tables import (
        CellStats,
        Summary,
        average_ranks,
        format_markdown,
        rank_values,
        summarize,
        write_csv,
    )

#: each public name and the submodule that defines it
_WHERE = {
    "embed_report": "embed",
    **dict.fromkeys(("plot_learning_curves", "plot_summary", "plot_training_diagnostics"), "plots"),
    **dict.fromkeys(("ReportResult", "build_report"), "report"),
    "export_run_summaries": "run_summaries",
    **dict.fromkeys(("Run", "find_runs", "label_runs", "load_run"), "runs"),
    "welch_t_test": "significance",
    **dict.fromkeys(
        (
            "CellStats",
            "Summary",
            "average_ranks",
            "format_markdown",
            "rank_values",
            "summarize",
            "write_csv",
        ),
        "tables",
    ),
}

__all__ = [
    "CellStats",
    "ReportResult",
    "Run",
    "Summary",
    "average_ranks",
    "build_report",
    "embed_report",
    "export_run_summaries",
    "find_runs",
    "format_markdown",
    "label_runs",
    "load_run",
    "plot_learning_curves",
    "plot_summary",
    "plot_training_diagnostics",
    "rank_values",
    "summarize",
    "welch_t_test",
    "write_csv",
]


__getattr__, __dir__ = lazy_exports(__name__, _WHERE, __all__)
