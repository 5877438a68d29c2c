"""Tables (paper layout) and learning curves from a directory of training runs.

    # everything under runs/, written to runs/report/
    python recipes/report.py runs

    # success rate only, no figures, elsewhere; unfinished runs enter the tables
    python recipes/report.py runs --out /tmp/report --metrics success_rate \\
        --no-plots --include-unfinished

    # the tables also between the markers of a hand-written document
    python recipes/report.py docs/results/runs --out docs/results/main --embed docs/results.md

A run directory is any directory under RUNS_ROOT with a ``config.yaml``
(written by ``recipes/train.py``, with ``eval.csv`` and, once finished,
``final.json``). The Markdown report goes to stdout; ``results.md``,
``results.csv`` and ``curves_<task>.png`` go to ``--out``, and their paths and
any warnings (unfinished runs, differing datasets) to stderr. ``--embed DOC``
also writes the report (without its title, headings one level down) between
DOC's ``<!-- report:begin ... -->`` and ``<!-- report:end -->`` lines
(:mod:`torchrl_gofar.reports.embed`). See
:mod:`torchrl_gofar.reports.report`.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from torchrl_gofar.evaluation import METRICS
from torchrl_gofar.reports.embed import embed_report
from torchrl_gofar.reports.report import build_report


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs_root", help="directory holding the run directories (any depth)")
    parser.add_argument("--out", default=None, help="output directory (default RUNS_ROOT/report)")
    parser.add_argument(
        "--metrics", nargs="+", choices=METRICS, default=list(METRICS), help="metrics to report"
    )
    parser.add_argument(
        "--include-unfinished",
        action="store_true",
        help="tables also use runs without final.json (their last evaluation)",
    )
    parser.add_argument("--no-paper", action="store_true", help="omit the paper's tables")
    parser.add_argument("--no-plots", action="store_true", help="do not draw learning curves")
    parser.add_argument(
        "--embed",
        default=None,
        metavar="DOC",
        help="also write the report between DOC's report:begin / report:end marker lines",
    )
    parser.add_argument(
        "--embed-levels", type=int, default=1, help="heading levels to shift the embedded report"
    )
    args = parser.parse_args(argv)
    doc = None
    if args.embed is not None:  # before the report is written: a bad DOC changes nothing
        doc = Path(args.embed)
        try:
            embed_report("", doc.read_text(), levels=args.embed_levels)
        except (OSError, ValueError) as err:
            print(f"error: --embed {doc}: {err}", file=sys.stderr)
            return 2
    try:
        result = build_report(
            args.runs_root,
            args.out,
            metrics=args.metrics,
            include_unfinished=args.include_unfinished,
            paper=not args.no_paper,
            plots=not args.no_plots,
        )
    except (FileNotFoundError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(result.markdown, end="")
    if doc is not None:
        tmp = doc.with_name(doc.name + ".tmp")
        tmp.write_text(embed_report(result.markdown, doc.read_text(), levels=args.embed_levels))
        os.replace(tmp, doc)
        result.files.append(doc)
    for path in result.files:
        print(f"wrote {path}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
