"""A run directory's own files: the lock, ``config.yaml``, ``eval.csv`` and a failed start's leftovers.

The layout is described in :mod:`torchrl_gofar.training.trainer`. This module
holds the file handling the :class:`~torchrl_gofar.training.Trainer` does on
it, with the errors it raises (:class:`RunError`):

* :func:`lock_run_dir` / :func:`hold_run_dir`: one process per run directory (an
  ``flock`` held for the life of the run), taken before anything in the directory
  is written: the recipe holds it before it writes ``.hydra/``, and a resume
  before it cuts ``eval.csv`` and the logger's CSVs back to the checkpoint, so a
  refused second process changes no byte of the live run;
* ``config.yaml`` is read safely (:func:`_load_yaml`: one line for a YAML error, a
  ``!!python`` tag or a non-mapping; an import path it names, such as
  ``algorithm.divergence=mypkg.divs:Name``, is refused unless the caller's own
  config names the same path or :data:`TRUSTED_IMPORTS_ENV` lists it);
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
import errno
import math
import os
import platform
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from torchrl_gofar._atomic import atomic_write_text, write_failure_hint
from torchrl_gofar.evaluation import METRICS

__all__ = [
    "EVAL_COLUMNS",
    "DIVERGED",
    "RunDiverged",
    "PLUGIN_KEYS",
    "RunError",
    "TRUSTED_IMPORTS_ENV",
    "append_eval_row",
    "drop_leftovers",
    "eval_csv",
    "hold_run_dir",
    "lock_run_dir",
    "release_run_dir",
    "run_dir_owner",
    "write_run_file",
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


#: config keys whose value may be an import path (``package.module:Name``), imported
#: when the config is resolved
PLUGIN_KEYS = ("algorithm.divergence",)
#: import paths (comma- or space-separated) that a run directory's ``config.yaml`` may
#: name without the caller's config naming them too (e.g. for ``load_trained``)
TRUSTED_IMPORTS_ENV = "TORCHRL_GOFAR_TRUSTED_IMPORTS"


def _dump_yaml(data: Mapping, path: Path) -> None:
    import yaml

    _atomic_write_text(path, yaml.safe_dump(dict(data), sort_keys=False))


def _dotted(config: Mapping, key: str) -> Any:
    node: Any = config
    for part in key.split("."):
        node = node.get(part) if isinstance(node, Mapping) else None
    return node


def _trusted_imports(given: Mapping | None) -> set[str]:
    trusted = set(os.environ.get(TRUSTED_IMPORTS_ENV, "").replace(",", " ").split())
    if given is not None:
        trusted |= {str(_dotted(given, k)).strip() for k in PLUGIN_KEYS if _dotted(given, k)}
    return trusted


def _load_yaml(path: Path, *, given: Mapping | None = None) -> dict:
    """A run's ``config.yaml``: a mapping, read with ``yaml.safe_load``; one-line errors.

    A ``!!python/...`` tag, malformed YAML or a non-mapping is a :class:`RunError`
    naming the file. An import path under :data:`PLUGIN_KEYS` (code that resolving
    the config would import) is refused unless ``given`` (the caller's own config,
    e.g. the command line's on resume) names the same path or the environment
    variable :data:`TRUSTED_IMPORTS_ENV` lists it: a shared run directory must not
    choose what this process imports.
    """
    import yaml

    try:
        with open(path) as f:
            data = yaml.safe_load(f)
    except yaml.YAMLError as err:
        problem = " ".join(str(err).split())[:200]
        raise RunError(
            f"{path} is not a readable run config (only plain YAML data is read; {problem})."
        ) from None
    except RecursionError:  # a crafted file nested deeper than the parser's stack
        raise RunError(
            f"{path} is not a readable run config (nested deeper than Python's recursion "
            "limit; a run's config is a few levels deep)."
        ) from None
    except OSError as err:
        raise RunError(f"cannot read {path} ({err.strerror or err}).") from None
    if not isinstance(data, dict):
        raise RunError(f"{path} is not a run config: a mapping, got {type(data).__name__}.")
    trusted = _trusted_imports(given)
    for key in PLUGIN_KEYS:
        value = _dotted(data, key)
        if isinstance(value, str) and ":" in value and value.strip() not in trusted:
            raise RunError(
                f"{path} names the import path {key}={value!r}, which is not imported from a "
                f"run directory: pass {key}={value} yourself (on the command line) if you "
                f"trust that module, or list it in ${TRUSTED_IMPORTS_ENV}."
            )
    return data


def _write_problem(err: BaseException) -> str:
    """What a failed write means, in words: read-only, a file-size limit, or a full disk."""
    if getattr(err, "errno", None) in (errno.EACCES, errno.EPERM, errno.EROFS):
        return "the run directory is read-only: choose a writable run_dir."
    return write_failure_hint(err)


def _atomic_write_text(path: Path, text: str) -> None:
    try:
        atomic_write_text(path, text)
    except OSError as err:
        raise RunError(f"could not write {path} ({err}); {_write_problem(err)}") from None


@dataclass
class _Held:
    handle: IO[str]
    pid: int
    claimed: bool  # by the run's Trainer (lock_run_dir); False: held ahead of it
    on_claim: Callable[[Path], None] | None = None


#: run directories locked by this process (realpath -> its open lock file)
_HELD: dict[str, _Held] = {}


def _held(run_dir: Path) -> tuple[str, _Held | None]:
    key = os.path.realpath(run_dir)
    held = _HELD.get(key)
    if held is not None and (held.handle.closed or held.pid != os.getpid()):
        del _HELD[key]  # released (closed), or inherited across a fork
        held = None
    return key, held


def _busy(run_dir: Path, owner: str) -> RunError:
    return RunError(
        f"{run_dir} is being trained by {owner or 'another process'}; wait for it to finish "
        "or choose another run_dir."
    )


def _acquire(run_dir: Path) -> IO[str]:
    import fcntl

    path = run_dir / ".lock"
    try:
        handle = open(path, "a+")  # noqa: SIM115 (held open: the lock lives as long as the file)
    except OSError as err:
        if err.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
            raise RunError(
                f"{run_dir} is read-only ({err.strerror}): training writes its lock, "
                "checkpoints, eval.csv and logs there; choose a writable run_dir (or copy "
                "the run to one)."
            ) from None
        raise RunError(f"cannot open {path} ({err}); {_write_problem(err)}") from None
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        handle.seek(0)
        owner = handle.read().strip()
        handle.close()
        raise _busy(run_dir, owner) from None
    handle.seek(0)
    handle.truncate()
    handle.write(f"pid {os.getpid()} on {platform.node()}\n")
    handle.flush()
    return handle


def _owner(held: _Held) -> str:
    held.handle.seek(0)
    return held.handle.read().strip()


def lock_run_dir(run_dir: Path) -> IO[str]:
    """Lock ``run_dir`` for this run; the open lock file, which holds the lock until closed.

    One run per run directory: a second one (another process, or another
    :class:`~torchrl_gofar.training.Trainer` in this one) would interleave its
    files with ours, so it gets a :class:`RunError` naming the owner. A lock this
    process took ahead of the run (:func:`hold_run_dir`) is handed over.
    """
    run_dir = Path(run_dir)
    key, held = _held(run_dir)
    if held is None:
        _HELD[key] = _Held(_acquire(run_dir), os.getpid(), claimed=True)
        return _HELD[key].handle
    if held.claimed:
        raise _busy(run_dir, _owner(held))
    held.claimed = True
    on_claim, held.on_claim = held.on_claim, None
    if on_claim is not None:
        on_claim(run_dir)
    return held.handle


def hold_run_dir(run_dir: Path, *, on_claim: Callable[[Path], None] | None = None) -> IO[str]:
    """Lock ``run_dir`` ahead of its run, which takes the lock over (:func:`lock_run_dir`).

    For what must happen before the run starts but only by the lock's holder: a
    resume cutting ``eval.csv`` back, a recipe refusing early what another
    process trains. ``on_claim(run_dir)`` runs when the run takes the lock over,
    i.e. once its config has been accepted for this directory (the recipe writes
    ``.hydra/`` then). Holding it twice is one hold (a second ``on_claim`` replaces
    the first); a directory whose run holds it already is a :class:`RunError`, as
    for another process.
    """
    run_dir = Path(run_dir)
    key, held = _held(run_dir)
    if held is None:
        held = _HELD[key] = _Held(_acquire(run_dir), os.getpid(), claimed=False)
    elif held.claimed:
        raise _busy(run_dir, _owner(held))
    if on_claim is not None:
        held.on_claim = on_claim
    return held.handle


def write_run_file(run_dir: Path, name: str, text: str) -> Path:
    """Write ``run_dir/name`` atomically, as the holder of the run directory's lock.

    Raises:
        RunError: this process does not hold ``run_dir``'s lock (it must not write
            there), or the write failed (read-only, full disk: said so).
    """
    run_dir = Path(run_dir)
    if _held(run_dir)[1] is None:
        raise RunError(f"{run_dir} is not locked by this process; {name} was not written.")
    path = run_dir / name
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise RunError(f"could not create {path.parent} ({err}); {_write_problem(err)}") from None
    _atomic_write_text(path, text)
    return path


def run_dir_owner(run_dir: Path) -> str | None:
    """Who holds ``run_dir``'s lock (``"pid N on HOST"``), or ``None`` if nobody does.

    Reads only: for a caller that must not write into a live run, such as
    ``recipes/sweep.py`` before it opens a run's ``stdout.log``.
    """
    import fcntl

    try:
        handle = open(Path(run_dir) / ".lock")  # noqa: SIM115 (closed below)
    except OSError:
        return None  # no lock file: never trained, so nobody trains it now
    with handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return handle.read().strip() or "another process"
        fcntl.flock(handle, fcntl.LOCK_UN)
    _, held = _held(Path(run_dir))
    return _owner(held) if held is not None else None


def release_run_dir(run_dirs: Iterable[Path]) -> None:
    """Release the holds of :func:`hold_run_dir` that no run took over (after a failure)."""
    for run_dir in run_dirs:
        key, held = _held(Path(run_dir))
        if held is not None and not held.claimed:
            held.handle.close()
            del _HELD[key]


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
    try:
        with open(path, "a", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=EVAL_COLUMNS)
            if new:
                writer.writeheader()
            writer.writerow({k: row[k] for k in EVAL_COLUMNS})
    except OSError as err:
        raise RunError(f"could not write {path} ({err}); {_write_problem(err)}") from None


def _eval_rows(path: Path) -> list[dict[str, str]]:
    """``eval.csv``'s rows as text; a file edited into another shape is a :class:`RunError`."""
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        missing = [c for c in EVAL_COLUMNS if c not in (reader.fieldnames or [])]
        rows = list(reader)
    if missing and (rows or reader.fieldnames):
        raise RunError(f"{path} lacks the column(s) {missing}; restore it, or delete it.")
    for line, row in enumerate(rows, start=2):
        for key in EVAL_COLUMNS:
            value = row.get(key)
            try:
                float(value) if key not in ("update", "episodes") else int(value)
            except (TypeError, ValueError):
                raise RunError(
                    f"{path}, line {line}: {key}={value!r} is not a number; restore the file, "
                    "or delete it."
                ) from None
    return rows


def truncate_eval_csv(path: Path, keep: int) -> list[dict[str, Any]] | None:
    """Cut ``eval.csv`` at ``path`` back to its first ``keep`` rows; those rows (``None``: no file).

    The rows written after a checkpoint are redone by the resumed run. The run
    directory's lock is held first (:func:`hold_run_dir`): a resume refused because
    the run is live never cuts the live run's file.
    """
    hold_run_dir(path.parent)
    if not path.exists():
        return None
    rows = _eval_rows(path)[:keep]
    kept = [
        {k: (float(r[k]) if k not in ("update", "episodes") else int(r[k])) for k in EVAL_COLUMNS}
        for r in rows
    ]
    text = ",".join(EVAL_COLUMNS) + "\n"
    text += "".join(",".join(r[k] for k in EVAL_COLUMNS) + "\n" for r in rows)
    _atomic_write_text(path, text)
    return kept
