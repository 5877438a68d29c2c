"""Copy the small files of training runs somewhere they can be committed.

A run directory holds checkpoints (megabytes) next to the few files a report
needs: ``config.yaml``, ``eval.csv`` and, once finished, ``final.json`` (or
``diverged.json`` for a run stopped by a non-finite loss; plus
the CSV logger's ``logs/scalars/``, which the diagnostics figure reads).
:func:`export_run_summaries` copies exactly those, in the same layout under a
destination (e.g. ``docs/results/runs/``), so that ``recipes/report.py`` on
the destination regenerates the tables and curves from committed files, and
a sweep interrupted on another machine leaves its finished runs behind.

Copies are atomic (a reader never sees half a file) and skip files whose
bytes are already there, so exporting after every run is cheap.

>>> import tempfile, pathlib
>>> src = pathlib.Path(tempfile.mkdtemp())
>>> run = src / "FetchReach" / "gofar" / "seed0"
>>> (run / "checkpoints").mkdir(parents=True)
>>> for name in ("config.yaml", "eval.csv", "final.json", "checkpoints/last.pt"):
...     _ = (run / name).write_text(name)
>>> dest = pathlib.Path(tempfile.mkdtemp())
>>> [p.relative_to(dest).as_posix() for p in export_run_summaries(src, dest)]
['FetchReach/gofar/seed0/config.yaml', 'FetchReach/gofar/seed0/eval.csv', 'FetchReach/gofar/seed0/final.json']
>>> export_run_summaries(src, dest)  # nothing changed: nothing copied
[]
"""

from __future__ import annotations

import os
from pathlib import Path

from torchrl_gofar._atomic import atomic_path
from torchrl_gofar.reports.runs import _hidden

__all__ = ["SUMMARY_FILES", "export_run_summaries"]

#: the files of a run directory that the report reads (logs only with ``logs=True``)
SUMMARY_FILES = ("config.yaml", "eval.csv", "final.json", "diverged.json")


def _run_dirs(root: Path) -> list[Path]:
    # a run directory has a config.yaml; Hydra's hidden copies (.hydra/) are not runs,
    # by the same rule as find_runs
    return sorted(
        c.parent for c in root.rglob("config.yaml") if not _hidden(c.parent.relative_to(root))
    )


def _copy_if_changed(src: Path, dest: Path) -> bool:
    data = src.read_bytes()
    if dest.is_file() and dest.read_bytes() == data:
        return False
    dest.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(dest) as tmp:
        tmp.write_bytes(data)
    return True


def export_run_summaries(
    runs_root: str | os.PathLike,
    dest: str | os.PathLike,
    *,
    logs: bool = False,
    finished_only: bool = False,
) -> list[Path]:
    """Copy every run's :data:`SUMMARY_FILES` (and with ``logs`` its ``logs/scalars/*.csv``)
    from ``runs_root`` to the same relative path under ``dest``; return the files written.

    ``finished_only`` skips runs without ``final.json`` or ``diverged.json`` (by default an unfinished
    run's config and evaluations are copied too: the report shows them as
    unfinished, in the curves only); an unfinished run is never copied over a summary that
    holds ``final.json`` (it lands once it finishes).

    Raises:
        FileNotFoundError: if ``runs_root`` is not a directory.
        ValueError: if ``dest`` lies inside a run directory of ``runs_root`` (the
            copy would be found as a second run) or has no run directory.
    """
    root, out = Path(runs_root).resolve(), Path(dest).resolve()
    if not root.is_dir():
        raise FileNotFoundError(f"runs root {root} does not exist (or is not a directory)")
    runs = _run_dirs(root)
    if not runs:
        raise ValueError(f"no run directory (a directory with config.yaml) under {root}")
    if any(out == r or r in out.parents for r in runs):
        raise ValueError(f"destination {out} lies inside a run directory of {root}")
    written = []
    for run in runs:
        if out == run or out in run.parents:
            continue  # an earlier export under runs_root itself
        ended = any((run / f).is_file() for f in ("final.json", "diverged.json"))
        if finished_only and not ended:
            continue
        if not ended and (out / run.relative_to(root) / "final.json").is_file():
            continue  # never replace a finished summary by an unfinished copy (a retrained run)
        files = [run / name for name in SUMMARY_FILES if (run / name).is_file()]
        if logs:
            files += sorted((run / "logs" / "scalars").rglob("*.csv"))
        for src in files:
            target = out / src.relative_to(root)
            if _copy_if_changed(src, target):
                written.append(target)
    return written
