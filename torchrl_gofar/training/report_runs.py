"""What a report says about the runs themselves, beside their numbers.

The warnings (unfinished and diverged runs, seeds or algorithms trained on
different datasets) and the closing "Runs" table of ``results.md`` (seeds,
unfinished and diverged runs, update counts, dataset checksums and training wall
time per task and method, and the machines the runs name). :mod:`~torchrl_gofar.training.report_tables` puts them into the
report.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

from torchrl_gofar.training.runs import TASK_ORDER, Run, _order, group_runs

if TYPE_CHECKING:
    from torchrl_gofar.training.report_tables import Summary

__all__: list[str] = []

#: an empty table cell
_MISSING = "—"


def _unfinished_warnings(runs: Sequence[Run], include_unfinished: bool) -> list[str]:
    warnings = []
    unfinished = [r for r in runs if not r.finished and r.diverged is None]
    if unfinished:
        how = "tables use their last evaluation" if include_unfinished else "curves only"
        listed = ", ".join(
            f"{r.name} (update {r.updates or 0}/{r.target_updates})" for r in unfinished
        )
        warnings.append(f"{len(unfinished)} unfinished run(s) without final.json ({how}): {listed}")
    lost = [r for r in runs if r.diverged is not None]
    if lost:
        listed = "; ".join(f"{r.name} ({_diverged_at(r)})" for r in lost)
        warnings.append(
            f"{len(lost)} run(s) diverged (a non-finite loss or weight stopped them; left out "
            f"of the tables, counted in their cells, curves up to the divergence): {listed}"
        )
    return warnings


def _diverged_at(run: Run) -> str:
    d = run.diverged or {}
    return f"update {d.get('update', '?')}/{run.target_updates}: {d.get('reason', '?')}"


def _dataset_warnings(runs: Sequence[Run]) -> list[str]:
    warnings = []
    for (task, label), group in group_runs(runs).items():
        shas = {r.dataset_sha256 for r in group} - {None}
        if len(shas) > 1:
            warnings.append(
                f"{task} / {label}: seeds used different datasets "
                f"({', '.join(sorted(s[:12] for s in shas))})"
            )
    for task in _order({r.task for r in runs}, TASK_ORDER):
        shas = {r.dataset_sha256 for r in runs if r.task == task} - {None}
        if len(shas) > 1:
            warnings.append(f"{task}: the algorithms were not all trained on the same dataset")
    return warnings


def _process_seconds(runs: Sequence[Run]) -> tuple[float, int]:
    """The finished runs' training seconds counted once per process (stacked members share
    their process's wall time) and the number of processes."""
    timed = [r for r in runs if r.finished and r.wall_time_s is not None]
    seconds = sum(r.wall_time_s / r.stacked_members for r in timed)
    return seconds, round(sum(1 / r.stacked_members for r in timed))


def _wall_cell(runs: Sequence[Run]) -> str:
    seconds, processes = _process_seconds(runs)
    if not processes:
        return _MISSING
    seeds = sum(r.finished and r.wall_time_s is not None for r in runs)
    unit = "process" if processes == 1 else "processes"
    return f"{seconds:,.0f} s ({processes} {unit}, {seeds} seed{'s' if seeds != 1 else ''})"


def _machines_note(runs: Sequence[Run]) -> list[str]:
    machines: dict[str, int] = {}
    for r in runs:
        if r.finished and r.machine:
            machines[r.machine] = machines.get(r.machine, 0) + 1
    if not machines:
        return []
    seconds, processes = _process_seconds(runs)
    listed = "; ".join(f"{m} ({n} runs)" for m, n in sorted(machines.items()))
    return [
        "",
        f"Machines (from `final.json`): {listed}. Wall time: `final.json`'s training time, "
        "counted once per process (stacked seeds share one); "
        f"{seconds / 3600:,.1f} h in all over {processes} processes (some ran side by side).",
    ]


def _runs_section(summary: Summary) -> list[str]:
    lines = [
        "## Runs",
        "",
        "| Task | Algorithm | Seeds | Unfinished | Diverged | Updates | Dataset sha256 "
        "| Same dataset | Wall time |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for (task, label), group in group_runs(summary.runs).items():
        finished = [r for r in group if r.finished]
        unfinished = [r for r in group if not r.finished and r.diverged is None]
        lost = [r for r in group if r.diverged is not None]
        shas = sorted({r.dataset_sha256 for r in group} - {None})
        same = "?" if not shas else ("yes" if len(shas) == 1 else "**no**")
        updates = sorted({r.updates for r in finished if r.updates is not None})
        cols = [
            task,
            summary.display(label),
            ", ".join(str(r.seed) for r in group),
            ", ".join(f"{r.seed} ({r.updates or 0}/{r.target_updates})" for r in unfinished)
            or _MISSING,
            ", ".join(f"{r.seed} (update {(r.diverged or {}).get('update', '?')})" for r in lost)
            or _MISSING,
            ", ".join(str(u) for u in updates) or _MISSING,
            ", ".join(f"`{s[:12]}`" for s in shas) or "?",
            same,
            _wall_cell(group),
        ]
        lines.append("| " + " | ".join(cols) + " |")
    return lines + _machines_note(summary.runs)
