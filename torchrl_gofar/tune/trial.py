"""One Ray Tune trial of a sweep: restore, train, report (:func:`run_trial`).

A trial is one training run, or one group of stacked seeds, in the trial's
Ray actor. Its run directories are the trainer's own (:func:`trial_run_dirs`);
every evaluation is reported to Tune by :class:`_Reporter` with the trainer's
latest checkpoint, staged for Tune to persist (:func:`_staged_checkpoint`),
and a restarted trial continues from the newest of its run directories'
checkpoint and Tune's copy (:func:`restore_run_dirs`). Ray is imported only
inside the functions that run in a trial.
"""

from __future__ import annotations

import copy
import json
import os
import shutil
import sys
import time
from collections.abc import Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from torchrl_gofar._atomic import atomic_path
from torchrl_gofar._ray import claim_kill
from torchrl_gofar.evaluation import METRICS
from torchrl_gofar.training.stacked import train_stacked
from torchrl_gofar.training.trainer import train
from torchrl_gofar.tune.search_space import set_config_key, success_score

__all__ = ["restore_run_dirs", "run_trial", "trial_run_dirs"]

#: trial keys set by the sweep itself (the rest of the param space is search keys)
_TRIAL_KEYS = ("algorithm", "task", "seeds")
_CHECKPOINT_FILES = ("checkpoints/last.pt", "eval.csv", "logs")
_MANIFEST = "sweep.json"


def _checkpoint_update(path: Path) -> int | None:
    if not path.exists():
        return None
    import torch

    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
        return int(state["update"])
    except Exception:  # unreadable: the trainer will say what is wrong, or Tune's copy wins
        return None


def _copy_item(src: Path, dst: Path) -> None:
    if dst.is_dir():
        shutil.rmtree(dst)
    elif dst.exists():
        dst.unlink()
    dst.parent.mkdir(parents=True, exist_ok=True)
    if src.is_dir():
        shutil.copytree(src, dst)
    else:
        with atomic_path(dst) as tmp:
            shutil.copy2(src, tmp)


def restore_run_dirs(run_dirs: Sequence[Path], checkpoint_dir: Path | None) -> str:
    """Before a (re)started trial trains: keep its run directories if their checkpoints are the
    newest, else copy Tune's checkpoint into them. Returns ``"local"``, ``"tune"`` or ``"none"``.

    Stacked members must continue from one update, so all come from the same side.
    """
    if checkpoint_dir is None:
        return "none"
    manifest = json.loads((checkpoint_dir / _MANIFEST).read_text())
    local = [_checkpoint_update(Path(d) / "checkpoints" / "last.pt") for d in run_dirs]
    if len(set(local)) == 1 and local[0] is not None and local[0] >= manifest["update"]:
        return "local"
    for i, run_dir in enumerate(run_dirs):
        member = checkpoint_dir / f"member{i}"
        (Path(run_dir) / "final.json").unlink(missing_ok=True)  # not past Tune's checkpoint
        for name in _CHECKPOINT_FILES:
            if (member / name).exists():
                _copy_item(member / name, Path(run_dir) / name)
    return "tune"


@contextmanager
def _staged_checkpoint(run_dirs: Sequence[Path]):
    """The members' checkpoint files in one directory for Tune to persist (hard links where
    possible: Tune copies them to storage once, before ``tune.report`` returns)."""
    import tempfile

    # the checkpoint's own update (checkpoint.every need not match eval.every)
    updates = [_checkpoint_update(Path(d) / "checkpoints" / "last.pt") for d in run_dirs]
    update = min((u for u in updates if u is not None), default=0)

    stage = Path(tempfile.mkdtemp(prefix=".tune_checkpoint_", dir=Path(run_dirs[0]).parent))
    try:
        for i, run_dir in enumerate(run_dirs):
            for name in _CHECKPOINT_FILES:
                src, dst = Path(run_dir) / name, stage / f"member{i}" / name
                if src.is_dir():
                    shutil.copytree(src, dst)
                elif src.exists():
                    dst.parent.mkdir(parents=True, exist_ok=True)
                    try:
                        os.link(src, dst)
                    except OSError:
                        shutil.copy2(src, dst)
        (stage / _MANIFEST).write_text(json.dumps({"update": update, "members": len(run_dirs)}))
        yield stage
    finally:
        shutil.rmtree(stage, ignore_errors=True)


def _mean_metrics(rows: Sequence[Mapping[str, Any]]) -> dict[str, float]:
    keys = [c for m in METRICS for c in (m, f"{m}_std")]
    out = {k: sum(float(r[k]) for r in rows) / len(rows) for k in keys}
    out["success_score"] = success_score(out)
    return out


class _Reporter:
    """The trainer's ``on_evaluation`` hook: one Tune result per evaluated update (the mean
    over stacked members, once all have evaluated), with the checkpoint when it is new."""

    def __init__(self, run_dirs: Sequence[Path], kill_marker: str | None, kill_wipes: bool):
        self.run_dirs = [Path(d) for d in run_dirs]
        self.pending: dict[int, dict[Path, dict]] = {}
        self.registered: tuple | None = None
        self.report_seconds = 0.0
        self.reports = 0
        self.kill_marker, self.kill_wipes = kill_marker, kill_wipes

    def __call__(self, trainer: Any, row: Mapping[str, Any]) -> None:
        rows = self.pending.setdefault(int(row["update"]), {})
        rows[Path(trainer.run_dir)] = dict(row)
        if len(rows) < len(self.run_dirs):
            return
        del self.pending[int(row["update"])]
        metrics = _mean_metrics(list(rows.values()))
        metrics.update(update=int(row["update"]), episodes=int(row["episodes"]), final=False)
        self.report(metrics)

    def _checkpoint_stats(self) -> tuple | None:
        stats = []
        for d in self.run_dirs:
            try:
                st = (d / "checkpoints" / "last.pt").stat()
            except FileNotFoundError:
                return None
            stats.append((st.st_mtime_ns, st.st_size, st.st_ino))
        return tuple(stats)

    def report(self, metrics: dict[str, Any]) -> None:
        from ray import tune

        t0 = time.perf_counter()
        stats = self._checkpoint_stats()
        metrics["report_seconds"] = self.report_seconds  # spent in earlier reports
        if stats is None or stats == self.registered:
            tune.report(metrics)
            self.report_seconds += time.perf_counter() - t0
            self.reports += 1
            return
        with _staged_checkpoint(self.run_dirs) as stage:
            tune.report(metrics, checkpoint=tune.Checkpoint.from_directory(str(stage)))
        self.registered = stats
        self.report_seconds += time.perf_counter() - t0
        self.reports += 1
        # test hook: die once, right after Tune has registered a checkpoint
        if not metrics["final"] and claim_kill(self.kill_marker):
            if self.kill_wipes:
                for d in self.run_dirs:
                    shutil.rmtree(d, ignore_errors=True)
            os._exit(1)


def trial_run_dirs(
    root: str | os.PathLike, params: Mapping[str, Any], trial_id: str | None
) -> list[Path]:
    """A trial's run directories: ``root/task/algorithm[/trial_id]/seed<k>`` per seed."""
    parts = [params["task"], params["algorithm"], *([trial_id] if trial_id else [])]
    return [Path(root, *parts, f"seed{s}") for s in params["seeds"]]


def _untracked_semaphores() -> None:
    """Semaphores as plain Linux Python makes them: unlinked at once, no tracker process.

    torchrl makes "spawn" the default start method, so each semaphore of the replay
    buffer (and tqdm) is named and tracked by a resource-tracker child process. Ray ends
    a worker's children before Python's exit handlers release the semaphores, and the
    relaunched tracker then prints a KeyError traceback per semaphore into the sweep's
    output. Nothing in a trial starts processes from the default context (collection uses
    an explicit spawn context), so this changes nothing else.
    """
    import multiprocessing as mp

    if sys.platform.startswith("linux") and mp.get_start_method(allow_none=True) != "fork":
        mp.set_start_method("fork", force=True)


def run_trial(params: dict[str, Any], *, bases: Mapping[str, dict], options: Mapping) -> None:
    """The Tune function of a trial (see the module docstring): restore, train, report."""
    from ray import tune

    started = time.time()
    _untracked_semaphores()
    ctx = tune.get_context()
    cfg = copy.deepcopy(bases[f"{params['task']}/{params['algorithm']}"])
    search = {k: v for k, v in params.items() if k not in _TRIAL_KEYS}
    for key, value in search.items():
        set_config_key(cfg, key, value)
    # a path storage is shared by every node; with a URI the run directories live in the
    # trial's working directory (Tune chdirs there), synced to storage as artifacts
    root = options["root"] or os.getcwd()
    run_dirs = trial_run_dirs(root, params, ctx.get_trial_id() if options["per_trial"] else None)
    seeds = list(params["seeds"])
    cfg.update(seed=seeds[0], run_dir=str(run_dirs[0]), resume=True, progress=False)
    cfg["seeds"] = seeds if len(seeds) > 1 else None

    checkpoint = tune.get_checkpoint()
    if checkpoint is not None:
        with checkpoint.as_directory() as d:
            source = restore_run_dirs(run_dirs, Path(d))
    else:
        source = "none"
    run_dirs[0].mkdir(parents=True, exist_ok=True)
    log_file = open(run_dirs[0] / "stdout.log", "a")  # noqa: SIM115 (closed below)

    def log(*args: Any) -> None:
        print(*args, file=log_file, flush=True)

    log(
        f"$ Ray Tune trial {ctx.get_trial_name()} (pid {os.getpid()}): {json.dumps(params)}"
        + (f", resuming from the {source} checkpoint" if source != "none" else "")
    )
    reporter = _Reporter(run_dirs, options.get("kill_marker"), options.get("kill_wipes", False))
    try:
        if cfg["seeds"]:
            finals = train_stacked(cfg, log=log, on_evaluation=reporter)
        else:
            finals = [train(cfg, log=log, on_evaluation=reporter)]
    finally:
        log_file.close()
    metrics = _mean_metrics([f["metrics"] for f in finals])
    metrics.update(
        update=int(finals[0]["updates"]),
        episodes=int(finals[0]["episodes"]),
        final=True,
        train_seconds=max(float(f["wall_time_s"]) for f in finals),
        trial_started=started,
        reports=reporter.reports,
    )
    reporter.report(metrics)
