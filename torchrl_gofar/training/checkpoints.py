"""Checkpoints of a run: what they hold, writing and reading them, and whether a run may resume.

* :data:`CHECKPOINT`: where a run directory keeps its checkpoint;
* ``_rng_state`` / ``_set_rng_state``: every random state the training loop
  consumes (torch, numpy, Python, CUDA), as tensors and plain Python data
  only, so :func:`read_checkpoint` can load with ``weights_only=True``;
* :func:`write_checkpoint` (atomic: a crash or a full disk keeps the previous
  one) and :func:`read_checkpoint` (a damaged file or one holding code objects
  is a :class:`~torchrl_gofar.training.RunError` saying what to do);
* :func:`check_resumable`: whether the run directory's ``config.yaml`` lets
  this config start, resume or report the run;
* :func:`truncate_logger_csvs`: rolling the CSV logger back to a checkpoint.

The :class:`~torchrl_gofar.training.Trainer` builds and restores the
checkpoint's content (:meth:`~torchrl_gofar.training.Trainer.save_checkpoint`,
:meth:`~torchrl_gofar.training.Trainer.load_checkpoint`).
"""

from __future__ import annotations

import math
import os
import pickle
import random
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from torchrl_gofar._atomic import atomic_path
from torchrl_gofar.training.config import RESUMABLE_CHANGES, ConfigError, config_differences
from torchrl_gofar.training.run_dir import (
    RunError,
    _atomic_write_text,
    _load_yaml,
    _write_problem,
    hold_run_dir,
)

__all__ = [
    "CHECKPOINT",
    "check_checkpoint",
    "check_resumable",
    "read_checkpoint",
    "truncate_logger_csvs",
    "write_checkpoint",
]

CHECKPOINT = Path("checkpoints") / "last.pt"


def _rng_state() -> dict[str, Any]:
    # numpy's key array as a tensor: the checkpoint then holds only tensors and plain
    # Python data, which torch.load(weights_only=True) reads without running pickled code
    name, keys, pos, has_gauss, cached = np.random.get_state()  # noqa: NPY002 (third-party code may use the legacy global RNG)
    state = {
        "torch": torch.get_rng_state(),
        "numpy": (name, torch.from_numpy(keys.astype(np.int64)), pos, has_gauss, cached),
        "python": random.getstate(),
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def _set_rng_state(state: Mapping[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    name, keys, pos, has_gauss, cached = state["numpy"]
    keys = keys.numpy().astype(np.uint32)
    np.random.set_state((name, keys, pos, has_gauss, cached))  # noqa: NPY002
    random.setstate(state["python"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def _first_line(err: BaseException) -> str:
    return (str(err).strip().splitlines() or [type(err).__name__])[0][:200]


def write_checkpoint(path: Path, state: Mapping[str, Any]) -> None:
    """``torch.save(state)`` to ``path`` atomically; a failed write keeps the previous checkpoint."""
    path.parent.mkdir(parents=True, exist_ok=True)
    try:  # a crash mid-save leaves the previous checkpoint intact
        with atomic_path(path) as tmp:
            torch.save(state, tmp)
    except (OSError, RuntimeError) as err:  # ENOSPC surfaces as either
        why = _write_problem(err)
        raise RunError(
            f"could not write the checkpoint {path} ({_first_line(err)}); {why} The previous "
            "checkpoint is intact: fix that and resume."
        ) from None


#: what every checkpoint of a run holds: key -> (what it must be, its check)
_FIELDS: dict[str, tuple[str, Any]] = {
    "update": ("an integer >= 0", lambda v: _count(v)),
    "eval_rows": ("an integer >= 0", lambda v: _count(v)),
    "wall_time_s": (
        "a finite number >= 0",
        lambda v: isinstance(v, int | float) and not isinstance(v, bool) and 0 <= v < math.inf,
    ),
    "algorithm": ("a mapping", lambda v: isinstance(v, Mapping)),
    "rng": (
        "a mapping with the torch, numpy and python states",
        lambda v: isinstance(v, Mapping) and {"torch", "numpy", "python"} <= set(v),
    ),
}


def _count(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= 0


def check_checkpoint(path: str | Path, state: Any) -> dict[str, Any]:
    """``state`` if it has a run checkpoint's fields with their types, else a :class:`RunError`
    naming ``path``.

    Counters (``update``, ``eval_rows``) must be integers >= 0, ``wall_time_s`` a
    finite number >= 0, ``algorithm`` and ``rng`` mappings: a checkpoint that says
    ``update = -50`` is refused, not resumed "at update -50".
    """
    if not isinstance(state, dict):
        raise RunError(
            f"{path} is not a checkpoint of this run (it holds a {type(state).__name__}, not "
            "a mapping); restore it, or delete it to train this run from the start."
        )
    for key, (what, ok) in _FIELDS.items():
        if key not in state:
            raise RunError(
                f"{path} is not a checkpoint of this run: it has no {key!r}; restore it, or "
                "delete it to train this run from the start."
            )
        if not ok(state[key]):
            shown = (
                repr(state[key])
                if isinstance(state[key], int | float | str)
                else type(state[key]).__name__
            )
            raise RunError(
                f"{path} is not a checkpoint of this run: {key!r} must be {what}, got "
                f"{shown[:80]}; restore it, or delete it to train this run from the start."
            )
    return state


def read_checkpoint(path: Path, device: torch.device) -> dict[str, Any]:
    """The checkpoint at ``path``, loaded onto ``device`` as data only (``weights_only=True``).

    A damaged file, one that holds code objects, one that is not a run checkpoint
    (:func:`check_checkpoint`: missing or mistyped fields, negative counters) and a
    symlink to anything else are each a one-line :class:`RunError` naming ``path``.
    """
    shown = f"{path} (a link to {os.path.realpath(path)})" if os.path.islink(path) else str(path)
    damaged = (
        f"{shown} is not a readable checkpoint (truncated or damaged: {{}}); restore it, or "
        "delete it to train this run from the start."
    )
    try:
        # weights_only: a checkpoint is data; a crafted pickle must not run code here
        state = torch.load(path, map_location=device, weights_only=True)
    except pickle.UnpicklingError as err:
        if not re.search(r"GLOBAL|Unsupported class|__reduce", str(err)):  # not a code object
            raise RunError(damaged.format(_first_line(err))) from None
        raise RunError(
            f"{shown} holds objects other than tensors and plain Python data, so it was "
            "refused (loading it could run arbitrary code). Checkpoints written by this "
            "version never do; one written by an older version cannot be resumed."
        ) from err
    except (RuntimeError, EOFError, OSError, ValueError, IndexError, KeyError, TypeError) as err:
        raise RunError(damaged.format(_first_line(err))) from None
    except (AttributeError, UnicodeDecodeError, MemoryError, OverflowError) as err:
        raise RunError(damaged.format(f"{type(err).__name__}: {_first_line(err)}")) from None
    return check_checkpoint(shown, state)


def check_resumable(cfg: dict[str, Any], run_dir: Path) -> None:
    """Refuse ``cfg`` if ``run_dir`` holds another run, or a run it may not resume.

    A new directory passes (``resume=true`` on one starts the run). Without
    ``resume``, the same finished (or diverged) run passes with ``cfg["resume"]``
    set to ``True``, so that it is reported instead of retrained. ``run_dir`` being
    a file, and an import path in its ``config.yaml`` that ``cfg`` does not name
    (see :func:`~torchrl_gofar.training.run_dir._load_yaml`), are refused too.
    """
    run_dir = Path(run_dir)
    for node in (run_dir, *run_dir.parents):
        if node.exists():
            if not node.is_dir():
                where = "is" if node == run_dir else f"is under {str(node)!r}, which is"
                raise RunError(f"run_dir={str(run_dir)!r} {where} a file, not a directory.")
            break
    saved = run_dir / "config.yaml"
    if not saved.exists():  # a new run (resume=true on a new directory starts one)
        return
    old = _load_yaml(saved, given=cfg)
    if not cfg["resume"]:
        same = not [d for d in config_differences(old, cfg) if d not in ("resume", "progress")]
        if same and any((run_dir / f).exists() for f in ("final.json", "diverged.json")):
            # the same finished (or diverged) run: report it instead of retraining
            cfg["resume"] = True
            return
        raise RunError(
            f"run directory {str(run_dir)!r} already holds a run: pass resume=true to "
            "continue it, or choose another run_dir."
        )
    diffs = [d for d in config_differences(old, cfg) if not d.startswith(RESUMABLE_CHANGES)]
    if cfg["lr_schedule"] != "constant" and old.get("updates") != cfg["updates"]:
        diffs.append("updates (the lr schedule decays over it)")
    if diffs:
        raise ConfigError(
            f"cannot resume {run_dir}: the config differs in {diffs} (only "
            f"{list(RESUMABLE_CHANGES)} may change on resume)."
        )


def truncate_logger_csvs(run_dir: Path, update: int) -> None:
    """Drop the CSV logger's ``step,value`` rows after ``update``: the resumed run redoes them.

    The run directory's lock is held first (:func:`hold_run_dir`), so a resume
    refused because the run is live leaves its logs alone.
    """
    hold_run_dir(run_dir)
    for path in (run_dir / "logs" / "scalars").glob("**/*.csv"):
        lines = path.read_text().splitlines()
        try:
            keep = [ln for ln in lines if not ln or int(float(ln.split(",", 1)[0])) <= update]
        except ValueError:
            raise RunError(
                f"{path} is not a step,value CSV of the logger; restore it, or delete it."
            ) from None
        if len(keep) != len(lines):
            _atomic_write_text(path, "".join(ln + "\n" for ln in keep))
