"""Which runs form the main comparison (tables 4-6) and which the ablation table (7).

GoFAR's ablation variants (HER, Binary, KL) are reported beside the GoFAR profile they
are built on, not as extra methods of the main tables: :func:`split_ablations` decides,
:func:`main_comparison` restricts a summary to the main comparison's runs.
:mod:`~torchrl_gofar.training.report_tables` lays both out.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import TYPE_CHECKING

from torchrl_gofar.training.paper_results import PAPER_ABLATION, PAPER_TABLES, paper_column

if TYPE_CHECKING:
    from torchrl_gofar.training.report_tables import Summary

__all__ = ["ABLATION_BASE", "ablation_section", "main_comparison", "split_ablations"]

#: the ablation variants (table 7's columns that are not in tables 4-6)
_ABLATION_ONLY = frozenset(PAPER_ABLATION.algorithms) - frozenset(
    PAPER_TABLES["discounted_return"].algorithms
)
#: the GoFAR profile the ablation configs are variants of (configs/algorithm/gofar_her.yaml,
#: gofar_binary.yaml, gofar_kl.yaml: the public code's settings, with which the authors made
#: table 7; tests/test_report.py checks the configs): the ablation table's GoFAR column
ABLATION_BASE = "gofar"


def split_ablations(summary: Summary) -> tuple[list[str], list[str]]:
    """The run labels of the main comparison (tables 4-6) and of the ablation table (7).

    Ablation variants (GoFAR (HER), (Binary), (KL)) go to the ablation table only, with
    the GoFAR runs of their base profile (:data:`ABLATION_BASE`); those base runs stay in
    the main tables unless another GoFAR profile is there (the comparison's GoFAR:
    one GoFAR column per table, so the average ranks compare the paper's five methods).
    Without ablation variants every label is the main comparison's.

    >>> from torchrl_gofar.training.report_tables import Summary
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


def ablation_section(summary: Summary, *, paper: bool) -> list[str]:
    """Table 7's layout: GoFAR (its :data:`ABLATION_BASE` runs) beside its variants, one
    table per metric, the paper's table 7 after ours for its metric."""
    # the tables' layout lives in report_tables, which imports this module
    from torchrl_gofar.training.report_tables import (
        HIGHER_IS_BETTER,
        METRIC_TITLES,
        _our_table,
        _paper_section,
    )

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
