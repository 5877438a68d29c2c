"""A run directory's own files: the lock, ``config.yaml``, ``eval.csv`` and a failed start's leftovers.

The layout is described in :mod:`torchrl_gofar.training.trainer`. This module
holds the file handling the :class:`~torchrl_gofar.training.Trainer` does on
it, with the errors it raises (:class:`RunError`):

* :func:`lock_run_dir`: one process per run directory (an ``flock`` held for
  the life of the run);
* ``config.yaml`` and every other text file written atomically
  (``_dump_yaml`` / ``_load_yaml`` / ``_atomic_write_text``; a full disk is
  a :class:`RunError`);
* ``eval.csv``: its columns (:data:`EVAL_COLUMNS`), appending a row, and
  cutting it back to the rows a checkpoint knows of (:func:`truncate_eval_csv`);
* :func:`drop_leftovers`: the metrics of a start that died before its first
  checkpoint, deleted before the run starts over;
* ``diverged.json`` (:func:`write_diverged` / :func:`read_diverged`): the record
  of a run stopped by a non-finite loss or weight (:class:`RunDiverged`). It is
  terminal: resuming the run would replay the same batches from the same
  checkpoint into the same divergence, so ``resume=true`` reports it instead of
  training again, sweeps skip it and reports list it.
"""

from __future__ import annotations

import csv
import math
import os
import platform
from collections.abc import Mapping
from pathlib import Path
from typing import IO, Any

from torchrl_gofar._atomic import atomic_write_text
from torchrl_gofar.evaluation import METRICS

__all__ = [
    "EVAL_COLUMNS",
    "DIVERGED",
    "RunDiverged",
    "RunError",
    "append_eval_row",
    "drop_leftovers",
    "eval_csv",
    "lock_run_dir",
    "read_diverged",
    "truncate_eval_csv",
    "write_diverged",
]

#: a diverged run's record, next to its config.yaml
DIVERGED = "diverged.json"

EVAL_COLUMNS = (
    "update",
    "wall_time_s",
    "episodes",
    *(column for m in METRICS for column in (m, f"{m}_std")),
)


class RunError(RuntimeError):
    """The run directory is in a state the request cannot continue from."""


class RunDiverged(RunError):
    """A run stopped on a non-finite loss or weight; ``record`` is its ``diverged.json``."""

    def __init__(self, message: str, record: Mapping[str, Any]):
        super().__init__(message)
        self.record = dict(record)

    def __reduce__(self):  # picklable (Ray, multiprocessing): both arguments, not just args
        return type(self), (str(self), self.record)


def write_diverged(run_dir: Path, record: Mapping[str, Any]) -> None:
    """Write ``diverged.json`` (atomically; non-finite floats as strings, valid JSON)."""
    import json

    def clean(v):
        if isinstance(v, float) and not math.isfinite(v):
            return str(v)  # "nan", "inf": JSON has no literal for them
        return {k: clean(x) for k, x in v.items()} if isinstance(v, dict) else v

    _atomic_write_text(run_dir / DIVERGED, json.dumps(clean(dict(record)), indent=2) + "\n")


def read_diverged(run_dir: Path) -> dict[str, Any] | None:
    """The run's ``diverged.json``, or ``None`` if it has none (or an unreadable one)."""
    import json

    path = run_dir / DIVERGED
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return record if isinstance(record, dict) else None


def _dump_yaml(data: Mapping, path: Path) -> None:
    import yaml

    _atomic_write_text(path, yaml.safe_dump(dict(data), sort_keys=False))


def _load_yaml(path: Path) -> dict:
    import yaml

    with open(path) as f:
        return yaml.safe_load(f)


def _atomic_write_text(path: Path, text: str) -> None:
    try:
        atomic_write_text(path, text)
    except OSError as err:
        raise RunError(f"could not write {path} ({err}); is the disk full?") from None


def lock_run_dir(run_dir: Path) -> IO[str]:
    """Lock ``run_dir`` for this process; the open lock file, which holds the lock until closed.

    One process per run directory: a second one would interleave its files
    with ours, so it gets a :class:`RunError` naming the owner.
    """
    import fcntl

    path = run_dir / ".lock"
    handle = open(path, "a+")  # noqa: SIM115 (held open: the lock lives as long as the file)
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        handle.seek(0)
        owner = handle.read().strip() or "another process"
        handle.close()
        raise RunError(
            f"{run_dir} is being trained by {owner}; wait for it to finish or "
            "choose another run_dir."
        ) from None
    handle.seek(0)
    handle.truncate()
    handle.write(f"pid {os.getpid()} on {platform.node()}\n")
    handle.flush()
    return handle


def eval_csv(run_dir: Path) -> Path:
    """The run's ``eval.csv``."""
    return run_dir / "eval.csv"


def drop_leftovers(run_dir: Path) -> bool:
    """Delete ``eval.csv`` and ``logs/`` of a start with no checkpoint; whether there were any.

    A run killed before its first checkpoint starts again from update 0: the
    evaluations and logs it wrote would otherwise be repeated.
    """
    stale = [p for p in (eval_csv(run_dir), run_dir / "logs") if p.exists()]
    for path in stale:
        if path.is_dir():
            import shutil

            shutil.rmtree(path)
        else:
            path.unlink()
    return bool(stale)


def append_eval_row(path: Path, row: Mapping[str, Any]) -> None:
    """Append one evaluation to ``eval.csv`` at ``path`` (with the header if it is new)."""
    new = not path.exists()
    with open(path, "a", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=EVAL_COLUMNS)
        if new:
            writer.writeheader()
        writer.writerow({k: row[k] for k in EVAL_COLUMNS})


def truncate_eval_csv(path: Path, keep: int) -> list[dict[str, Any]] | None:
    """Cut ``eval.csv`` at ``path`` back to its first ``keep`` rows; those rows (``None``: no file).

    The rows written after a checkpoint are redone by the resumed run.
    """
    if not path.exists():
        return None
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))[:keep]
    kept = [
        {k: (float(v) if k not in ("update", "episodes") else int(v)) for k, v in r.items()}
        for r in rows
    ]
    text = ",".join(EVAL_COLUMNS) + "\n"
    text += "".join(",".join(r[k] for k in EVAL_COLUMNS) + "\n" for r in rows)
    _atomic_write_text(path, text)
    return kept
