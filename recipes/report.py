"""Tables (paper layout) and learning curves from a directory of training runs.

    # everything under runs/, written to runs/report/
    python recipes/report.py runs

    # success rate only, no figures, elsewhere; unfinished runs enter the tables
    python recipes/report.py runs --out /tmp/report --metrics success_rate \\
        --no-plots --include-unfinished

A run directory is any directory under RUNS_ROOT with a ``config.yaml``
(written by ``recipes/train.py``, with ``eval.csv`` and, once finished,
``final.json``). The Markdown report goes to stdout; ``results.md``,
``results.csv`` and ``curves_<task>.png`` go to ``--out``, and their paths and
any warnings (unfinished runs, differing datasets) to stderr. See
:mod:`torchrl_gofar.training.report`.
"""

from __future__ import annotations

import argparse
import sys

from torchrl_gofar.training.report import METRICS, build_report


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
    args = parser.parse_args(argv)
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
    for path in result.files:
        print(f"wrote {path}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
