"""The results of a Ray Tune sweep: a row per trial, the configurations ranked, as tables.

:func:`trial_rows` reads Tune's results (each trial's parameters, status and
last reported metrics, and where its run directory is); :func:`best_configs`
groups the trials over seeds and ranks the configurations by the sweep's
metric (``best_configs.md``); :func:`trials_csv` is ``trials.csv``.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from torchrl_gofar.evaluation import METRICS
from torchrl_gofar.tune.search_space import METRIC_MODES
from torchrl_gofar.tune.trial import _TRIAL_KEYS, trial_run_dirs

__all__ = ["SweepResult", "best_configs", "trial_rows", "trials_csv"]


@dataclass
class SweepResult:
    """What :func:`~torchrl_gofar.tune.sweep.tune_sweep` returns.

    Attributes:
        experiment: the Tune experiment directory (path or URI).
        rows: one per trial: its parameters, status and last reported metrics, best first.
        best: the configurations (trials grouped over seeds), best first, with mean metrics.
        markdown: ``best`` as a Markdown table.
        errors: ``(trial name, error)`` of the trials that failed for good (a trial whose
            run diverged is not one: its status is ``diverged``, see :func:`trial_rows`).
        unfinished: trials neither finished, stopped early nor failed (an interrupted
            experiment; the same call continues them).
    """

    experiment: str
    rows: list[dict[str, Any]]
    best: list[dict[str, Any]]
    markdown: str
    errors: list[tuple[str, str]] = field(default_factory=list)
    unfinished: int = 0


def _diverged(error: Any) -> bool:
    # Tune wraps the trial's exception (a RayTaskError / TuneError holding its traceback)
    return error is not None and "RunDiverged" in f"{type(error).__name__}: {error}"


def _status(metrics: Mapping[str, Any], error: Any, budget: int) -> str:
    """finished, stopped early (the scheduler's decision: Tune marks that result done),
    diverged (a non-finite loss stopped a run: a result, see ``RunDiverged``), error, or
    unfinished (the experiment was interrupted: run it again to continue)."""
    if _diverged(error):
        return "diverged"
    if error is not None:
        return "error"
    if metrics.get("final"):
        return "finished"
    if metrics.get("done"):
        return f"stopped at update {metrics.get('update')} of {budget}"
    return "unfinished"


def _rank_key(value: float | None, metric: str) -> tuple[bool, float]:
    """Best first; trials without the metric (or NaN) last."""
    missing = value is None or math.isnan(value)
    sign = -1.0 if METRIC_MODES[metric] == "max" else 1.0
    return missing, 0.0 if missing else sign * float(value)


def best_configs(
    rows: list[dict[str, Any]], search_keys: Sequence[str], metric: str
) -> tuple[list[dict], str]:
    """The configurations (``rows`` grouped over seeds, mean metrics), best first by
    ``metric``, and as a Markdown table (``best_configs.md``)."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        key = (r["task"], r["algorithm"], *(json.dumps(r[k]) for k in search_keys))
        groups.setdefault(key, []).append(r)
    best = []
    for members in groups.values():
        scored = [m for m in members if m.get(metric) is not None]
        entry = {k: members[0][k] for k in ("task", "algorithm", *search_keys)}
        entry["seeds"] = sorted(s for m in members for s in m["seeds"])
        entry["trials"] = len(members)
        entry["finished"] = sum(m["status"] == "finished" for m in members)
        updates = [m["update"] for m in members if m.get("update") is not None]
        if not updates:
            entry["updates"] = "-"
        elif len(set(updates)) == 1:
            entry["updates"] = str(updates[0])
        else:
            entry["updates"] = f"{min(updates)}-{max(updates)}"
        for m in ("success_score", *METRICS):
            values = [float(x[m]) for x in scored]
            entry[m] = sum(values) / len(values) if values else math.nan
        best.append(entry)
    best.sort(key=lambda e: _rank_key(e.get(metric), metric))
    cols = ["task", "algorithm", *search_keys, "seeds", "finished", "updates", *METRICS]
    lines = [
        "| rank | " + " | ".join(cols) + " |",
        "|" + "---|" * (len(cols) + 1),
    ]
    for i, e in enumerate(best, 1):
        cells = []
        for c in cols:
            v = e[c]
            if c == "finished":
                v = f"{v}/{e['trials']}"
            elif c == "seeds":
                v = ",".join(map(str, v))
            elif isinstance(v, float):
                v = "—" if math.isnan(v) else f"{v:.4g}"
            cells.append(str(v))
        lines.append(f"| {i} | " + " | ".join(cells) + " |")
    return best, "\n".join(lines) + "\n"


def trial_rows(
    results: Iterable[Any],
    search_keys: Sequence[str],
    *,
    budget: int,
    storage: str,
    uri: bool,
    per_trial: bool,
) -> tuple[list[dict[str, Any]], list[tuple[str, str]]]:
    """A row per trial of Tune's ``ResultGrid`` (parameters, status, last metrics, run and trial
    directories), and ``(trial name, last error line)`` of the trials that failed for good
    (not those that diverged: their rows say ``diverged``, and their run directories hold
    ``diverged.json``)."""
    rows, errors = [], []
    for r in results:
        params = r.config or {}
        metrics = dict(r.metrics or {})
        row = {k: params.get(k) for k in (*_TRIAL_KEYS, *search_keys)}
        row["status"] = _status(metrics, r.error, budget)
        row["update"] = metrics.get("update")
        for m in ("success_score", *METRICS):
            row[m] = metrics.get(m)
        if "seeds" in params:  # where report.py finds the run (a URI: under the trial's dir)
            root = r.path if uri else storage
            trial_id = metrics.get("trial_id") if per_trial else None
            row["run_dir"] = str(trial_run_dirs(root, params, trial_id)[0])
        row["trial_dir"] = r.path
        rows.append(row)
        if r.error is not None and not _diverged(r.error):
            lines = str(r.error).strip().splitlines() or [type(r.error).__name__]
            errors.append((Path(r.path).name, lines[-1]))
    return rows, errors


def trials_csv(rows: Sequence[Mapping[str, Any]]) -> str:
    """``trials.csv``: the rows, lists as JSON."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(rows[0]) if rows else ["status"])
    writer.writeheader()
    for r in rows:
        writer.writerow({k: json.dumps(v) if isinstance(v, list) else v for k, v in r.items()})
    return buf.getvalue()
