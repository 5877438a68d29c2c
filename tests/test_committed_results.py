"""The main comparison's tables in docs/ are what the committed run summaries give.

``docs/results/runs/`` holds the small files of every finished run of the
paper-budget comparison (``docs/results/runs/launch_main.sh``);
``docs/results/main/`` holds the report made from them by one command::

    python recipes/report.py docs/results/runs --out docs/results/main

This test makes the report again from the committed summaries and requires
the same tables, so no number in the docs can drift from the runs behind it.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from torchrl_gofar.reports.report import build_report

REPO = Path(__file__).resolve().parents[1]
RUNS = Path("docs/results/runs")
MAIN = REPO / "docs" / "results" / "main"


def test_main_comparison_tables_regenerate_from_the_committed_summaries(tmp_path, monkeypatch):
    if not any((REPO / RUNS).rglob("final.json")):
        pytest.skip("no finished run of the main comparison is committed yet")
    monkeypatch.chdir(REPO)  # the report names its root as given: the same relative path
    result = build_report(RUNS, tmp_path, plots=False, quiet=True)
    assert result.summary.cells, "the committed summaries gave an empty report"
    for name in ("results.md", "results.csv"):
        committed = MAIN / name
        assert committed.exists(), f"{committed} is missing: run the report command above"
        assert (tmp_path / name).read_text() == committed.read_text(), (
            f"{committed} differs from the report of {RUNS}; run: python recipes/report.py "
            f"{RUNS} --out {os.path.relpath(MAIN, REPO)}"
        )


def test_the_tables_in_results_md_are_the_committed_report():
    """docs/results.md embeds docs/results/main/results.md between its markers, verbatim."""
    from torchrl_gofar.reports.embed import embed_report

    doc = (REPO / "docs" / "results.md").read_text()
    report = (MAIN / "results.md").read_text()
    assert embed_report(report, doc) == doc, (
        "the tables in docs/results.md differ from docs/results/main/results.md; run: python "
        f"recipes/report.py {RUNS} --out {os.path.relpath(MAIN, REPO)} --embed docs/results.md"
    )
