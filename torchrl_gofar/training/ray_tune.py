"""Sweeps and hyper-parameter searches on Ray Tune: ``recipes/sweep.py --backend ray``.

One Tune trial is one training run (:func:`~torchrl_gofar.training.train`),
or one group of stacked seeds (:func:`~torchrl_gofar.training.train_stacked`),
run in-process by the trial's Ray actor with the resources asked for. The run
directory is the trainer's own and has the usual layout (``config.yaml``,
``eval.csv``, ``final.json``, ``checkpoints/last.pt``), so
``recipes/report.py`` reads a Ray sweep as it reads a local one:

* storage a path (shared by every node: NFS, Lustre, ...): run directories
  are ``<storage>/<task>/<algorithm>/seed<k>`` (a search adds the trial id:
  ``<storage>/<task>/<algorithm>/<trial id>/seed<k>``), Tune's own state is
  ``<storage>/tune/<name>``;
* storage a URI (``s3://``, ``gs://``, any pyarrow filesystem): run
  directories live in each trial's working directory on its node and are
  synced as artifacts to ``<storage>/tune/<name>/<trial>/...``.

Every evaluation is reported to Tune (the trainer's ``on_evaluation`` hook)
with the trainer's latest checkpoint (``last.pt`` with ``eval.csv`` and the
logger's files, never ``config.yaml``, so a copy is never mistaken for a run).
A trial whose worker dies is retried up to ``max_failures`` times and resumes
from the newest of its run directory's checkpoint and Tune's copy (a node lost
with its disk leaves only Tune's), which the trainer continues exactly as an
uninterrupted run. Running the same sweep again restores the experiment
(``Tuner.restore``): finished trials are skipped, the others resume.

Reported metrics: ``update`` (updates done), the paper's three metrics with
their std, and ``success_score``: the success rate with ties broken by the
final distance (``success_rate - final_distance / 1000``; success is counted in
steps of 1/episodes, so the ranking is success first, then distance). Early in
training most configurations share a success rate of 0; on the bare success
rate ASHA could not tell them apart and would stop none.
"""

from __future__ import annotations

import copy
import csv
import hashlib
import io
import json
import math
import os
import shutil
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from torchrl_gofar._atomic import atomic_path
from torchrl_gofar._ray import KILL_WIPES_ENV, claim_kill, init_ray, kill_once_marker, require_ray
from torchrl_gofar.evaluation import METRICS
from torchrl_gofar.training.config import ConfigError, resolve_config

__all__ = [
    "SEARCH_KINDS",
    "SweepResult",
    "parse_search_space",
    "run_trial",
    "set_config_key",
    "success_score",
    "tune_sweep",
]

#: ``--search KEY=KIND:ARGS``: every value (grid, crossed with the other grids), or one
#: value per sample (choice, uniform, loguniform, randint: high exclusive)
SEARCH_KINDS = ("grid", "choice", "uniform", "loguniform", "randint")
#: metric -> Tune mode
METRIC_MODES = {
    "success_score": "max",
    "success_rate": "max",
    "discounted_return": "max",
    "final_distance": "min",
}
#: trial keys set by the sweep itself (the rest of the param space is search keys)
_TRIAL_KEYS = ("algorithm", "task", "seeds")
_CHECKPOINT_FILES = ("checkpoints/last.pt", "eval.csv", "logs")
_MANIFEST = "sweep.json"
#: config keys only the sweep sets
_SWEEP_KEYS = ("algorithm", "algorithm.name", "task", "task.name", "seed", "seeds", "run_dir")


def success_score(metrics: Mapping[str, float]) -> float:
    """Success rate, ties broken by the final distance (see the module docstring)."""
    return float(metrics["success_rate"]) - float(metrics["final_distance"]) / 1000.0


# ---------------------------------------------------------------------------- search space


def _value(text: str) -> Any:
    """``256`` -> int, ``1e-3`` -> float (YAML 1.1 would keep it a string), ``[64,64]`` ->
    list, ``true`` -> bool, anything else -> str."""
    import yaml

    for number in (int, float):
        try:
            return number(text)
        except ValueError:
            pass
    return yaml.safe_load(text)


def _split_values(text: str) -> list[Any]:
    # commas inside brackets belong to a value: grid:[64,64],[256,256]
    out, depth, cur = [], 0, ""
    for ch in text:
        depth += ch in "[{"
        depth -= ch in "]}"
        if ch == "," and depth == 0:
            out.append(cur)
            cur = ""
        else:
            cur += ch
    out.append(cur)
    if any(not v.strip() for v in out):
        raise ValueError(f"empty value in {text!r}")
    return [_value(v) for v in out]


def parse_search_space(items: Sequence[str]) -> dict[str, Any]:
    """``["algorithm.lr_actor=loguniform:1e-4,1e-3", "batch_size=grid:256,512"]`` -> Tune domains.

    Keys are dotted config keys (as in ``recipes/train.py key=value``); the
    sweep's own keys (algorithm, task, seed, seeds, run_dir) are refused.

    >>> space = parse_search_space(["batch_size=grid:256,512", "algorithm.hidden=choice:[64],[64,64]"])
    >>> space["batch_size"]
    {'grid_search': [256, 512]}
    >>> space["algorithm.hidden"].categories
    [[64], [64, 64]]
    """
    from ray import tune

    space: dict[str, Any] = {}
    for item in items:
        key, sep, spec = item.partition("=")
        kind, colon, args = spec.partition(":")
        if not sep or not key or not colon or kind not in SEARCH_KINDS:
            raise ValueError(
                f"--search takes KEY=KIND:VALUES with KIND one of {', '.join(SEARCH_KINDS)} "
                f"(e.g. algorithm.lr_actor=loguniform:1e-4,1e-3), got {item!r}"
            )
        if key in _SWEEP_KEYS:
            raise ValueError(f"{key!r} is set by the sweep; use --algorithms / --tasks / --seeds")
        if key in space:
            raise ValueError(f"--search {key} given twice")
        values = _split_values(args)
        if kind in ("grid", "choice"):
            space[key] = tune.grid_search(values) if kind == "grid" else tune.choice(values)
            continue
        if len(values) != 2 or not all(isinstance(v, int | float) for v in values):
            raise ValueError(f"--search {key}={kind}: takes LOW,HIGH, got {args!r}")
        low, high = values
        if not low < high or (kind == "loguniform" and low <= 0):
            raise ValueError(f"--search {key}={kind}: need 0 < LOW < HIGH, got {args!r}")
        if kind == "randint":
            space[key] = tune.randint(int(low), int(high))
        else:
            space[key] = getattr(tune, kind)(float(low), float(high))
    return space


def set_config_key(config: dict[str, Any], key: str, value: Any) -> None:
    """Set a dotted key (``algorithm.lr_actor``) in a nested config, creating no new sections.

    >>> cfg = {"algorithm": {"name": "gcsl"}, "eval": {"every": 10}}
    >>> set_config_key(cfg, "eval.every", 5); cfg["eval"]
    {'every': 5}
    >>> set_config_key(cfg, "evaluation.every", 5)
    Traceback (most recent call last):
    ...
    torchrl_gofar.training.config.ConfigError: --search evaluation.every: there is no config section 'evaluation'
    """
    *parents, leaf = key.split(".")
    node = config
    for i, part in enumerate(parents):
        child = node.get(part)
        if not isinstance(child, dict):
            where = ".".join(parents[: i + 1])
            raise ConfigError(f"--search {key}: there is no config section {where!r}")
        node = child
    node[leaf] = value


# ---------------------------------------------------------------------------- the trial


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

    from torchrl_gofar.training.stacked import train_stacked
    from torchrl_gofar.training.trainer import train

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


# ---------------------------------------------------------------------------- the driver


@dataclass
class SweepResult:
    """What :func:`tune_sweep` returns.

    Attributes:
        experiment: the Tune experiment directory (path or URI).
        rows: one per trial: its parameters, status and last reported metrics, best first.
        best: the configurations (trials grouped over seeds), best first, with mean metrics.
        markdown: ``best`` as a Markdown table.
        errors: ``(trial name, error)`` of the trials that failed for good.
        unfinished: trials neither finished, stopped early nor failed (an interrupted
            experiment; the same call continues them).
    """

    experiment: str
    rows: list[dict[str, Any]]
    best: list[dict[str, Any]]
    markdown: str
    errors: list[tuple[str, str]] = field(default_factory=list)
    unfinished: int = 0


def _is_uri(storage: str) -> bool:
    return "://" in storage


def _join(base: str, *parts: str) -> str:
    return "/".join([base.rstrip("/"), *parts]) if _is_uri(base) else str(Path(base, *parts))


def _fs(path: str):
    import pyarrow.fs

    if _is_uri(path):
        return pyarrow.fs.FileSystem.from_uri(path)
    return pyarrow.fs.LocalFileSystem(), path


def _read_text(path: str) -> str | None:
    import pyarrow.fs

    fs, p = _fs(path)
    if fs.get_file_info(p).type == pyarrow.fs.FileType.NotFound:
        return None
    with fs.open_input_stream(p) as f:
        return f.read().decode()


def _write_text(path: str, text: str) -> None:
    fs, p = _fs(path)
    fs.create_dir(p.rsplit("/", 1)[0], recursive=True)
    with fs.open_output_stream(p) as f:
        f.write(text.encode())


def _absolute_paths(cfg: dict[str, Any]) -> None:
    # trials run in their own working directory: relative dataset paths would not resolve
    for key in ("path", "cache_dir"):
        value = cfg["dataset"].get(key)
        if value and not _is_uri(str(value)):
            cfg["dataset"][key] = str(Path(value).expanduser().resolve())


def _prepare_datasets(bases: Mapping[str, dict], log: Callable[[str], None]) -> None:
    """Collect each self-collected dataset into the cache once, before the trials (which
    would otherwise all collect it at once, racing on the same cache entry)."""
    from torchrl_gofar.training.datasets import dataset_cache_path, prepare_dataset

    for cfg in bases.values():
        resolved = resolve_config({**cfg, "run_dir": "unused"})
        d = resolved["dataset"]
        if d["path"] is not None:
            continue
        task = resolved["task"]["name"]
        path = dataset_cache_path(
            task, d["composition"], d["transitions"], d["seed"], d["cache_dir"]
        )
        if not path.exists():
            prepare_dataset(resolved, log=log)


def _trial_dirname(trial) -> str:
    c = trial.config
    seeds = "-".join(str(s) for s in c["seeds"])
    return f"{c['task']}_{c['algorithm']}_seed{seeds}_{trial.trial_id}"


def _check_manifest(experiment: str, manifest: dict[str, Any]) -> None:
    found = _read_text(_join(experiment, _MANIFEST))
    if found is None:
        return
    old = json.loads(found)
    diffs = sorted(k for k in set(old) | set(manifest) if old.get(k) != manifest.get(k))
    if diffs:
        raise ConfigError(
            f"the Ray experiment {experiment} was started with other arguments (they differ in "
            f"{', '.join(diffs)}); run it with its own arguments to continue it, or pass another "
            "--name (finished run directories are reused, not retrained)."
        )


def _status(metrics: Mapping[str, Any], error: Any, budget: int) -> str:
    """finished, stopped early (the scheduler's decision: Tune marks that result done),
    error, or unfinished (the experiment was interrupted: run it again to continue)."""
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


def _table(
    rows: list[dict[str, Any]], search_keys: Sequence[str], metric: str
) -> tuple[list[dict], str]:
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


def tune_sweep(
    bases: Mapping[tuple[str, str], Mapping[str, Any]],
    seeds: Sequence[int],
    *,
    storage: str,
    name: str = "sweep",
    search: Mapping[str, Any] | None = None,
    search_specs: Sequence[str] = (),
    num_samples: int = 1,
    searcher: str = "random",
    asha: bool = False,
    grace_updates: int | None = None,
    reduction_factor: int = 2,
    metric: str = "success_score",
    stack: int = 1,
    cpus_per_trial: float = 1.0,
    gpus_per_trial: float = 0.0,
    max_failures: int = 3,
    max_concurrent: int | None = None,
    random_seed: int = 0,
    address: str | None = None,
    verbose: int = 1,
    log: Callable[[str], None] = print,
) -> SweepResult:
    """Run (or continue) a sweep / search on Ray Tune; see the module docstring.

    Args:
        bases: ``(task, algorithm) -> config`` (a config as ``train`` takes it,
            e.g. the Hydra recipe's, composed with the sweep's overrides).
        seeds: training seeds, one trial each (or ``stack`` per trial).
        storage: a path every node sees, or a URI (``s3://...``).
        name: the experiment (``<storage>/tune/<name>``); the same name and
            arguments continue it, other arguments under it are refused.
        search: Tune domains by dotted config key (:func:`parse_search_space`);
            ``search_specs`` are their command-line forms, recorded to refuse
            a continuation with another search.
        num_samples: samples of the search space (each crossed with the grids).
        searcher: ``"random"`` (Tune's grid / random variant generator) or
            ``"optuna"`` (needs ``optuna``; no grids, so one algorithm, task and seed group).
        asha: stop the worst trials early (ASHA on ``metric`` against
            ``update``; first rung at ``grace_updates``, default the first evaluation).
        metric: what the search and the table rank by (:data:`METRIC_MODES`).
        cpus_per_trial / gpus_per_trial: Ray resources of a trial.
        max_failures: retries of a trial whose worker died or that raised.
        max_concurrent: trials at once (default: as many as the resources allow).
        random_seed: seed of the random / Optuna sampling (same command, same samples).
        address: Ray to connect to (``auto``, ``ray://host:10001``); default
            ``$RAY_ADDRESS`` or a new local instance.
    """
    require_ray(tune=True)
    from ray import tune

    if metric not in METRIC_MODES:
        raise ConfigError(f"metric must be one of {sorted(METRIC_MODES)}, got {metric!r}.")
    if searcher not in ("random", "optuna"):
        raise ConfigError(f"searcher must be random or optuna, got {searcher!r}.")
    search = dict(search or {})
    seeds = list(seeds)
    groups = [seeds[i : i + max(1, stack)] for i in range(0, len(seeds), max(1, stack))]
    algorithms = sorted({a for _, a in bases})
    tasks = sorted({t for t, _ in bases})
    configs: dict[str, dict] = {}
    for (task, algorithm), base in bases.items():
        cfg = copy.deepcopy(dict(base))
        _absolute_paths(cfg)
        for key, domain in search.items():  # a bad key or value fails here, not in a trial
            probe = copy.deepcopy(cfg)
            values = domain["grid_search"] if isinstance(domain, dict) else [domain.sample()]
            for v in values:
                set_config_key(probe, key, v)
                resolve_config({**probe, "run_dir": "unused"})
        resolve_config({**cfg, "run_dir": "unused"})
        configs[f"{task}/{algorithm}"] = cfg
    budget = max(int(resolve_config({**c, "run_dir": "u"})["updates"]) for c in configs.values())
    first_eval = min(
        int(resolve_config({**c, "run_dir": "u"})["eval"]["every"]) for c in configs.values()
    )

    def axis(values: list) -> Any:
        return tune.grid_search(values) if len(values) > 1 else values[0]

    space = {
        "algorithm": axis(algorithms),
        "task": axis(tasks),
        "seeds": axis(groups),
        **search,
    }
    if searcher == "optuna":
        grids = [k for k, v in space.items() if isinstance(v, dict) and "grid_search" in v]
        if grids:
            raise ConfigError(
                f"--searcher optuna takes no grid ({', '.join(grids)}): search one algorithm, "
                "task and seed group at a time, with choice: instead of grid:"
            )
    per_trial = bool(search) or num_samples > 1
    uri = _is_uri(storage)
    storage = storage if uri else str(Path(storage).expanduser().resolve())
    tune_storage = _join(storage, "tune")
    experiment = _join(tune_storage, name)
    manifest = {
        "algorithms": algorithms,
        "tasks": tasks,
        "seed_groups": groups,
        "search": list(search_specs),
        "num_samples": num_samples,
        "searcher": searcher,
        "asha": [asha, grace_updates, reduction_factor],
        "metric": metric,
        "configs": hashlib.sha256(json.dumps(configs, sort_keys=True).encode()).hexdigest(),
    }
    _check_manifest(experiment, manifest)

    init_ray(address)
    _prepare_datasets(configs, log)
    options = {
        "root": None if uri else storage,
        "per_trial": per_trial,
        "kill_marker": kill_once_marker(),
        "kill_wipes": bool(os.environ.get(KILL_WIPES_ENV)),
    }
    trainable = tune.with_resources(
        tune.with_parameters(run_trial, bases=configs, options=options),
        {"cpu": cpus_per_trial, "gpu": gpus_per_trial},
    )
    mode = METRIC_MODES[metric]
    if tune.Tuner.can_restore(experiment):
        log(f"continuing the Ray experiment {experiment} (finished trials are skipped)")
        tuner = tune.Tuner.restore(
            experiment,
            trainable=trainable,
            resume_unfinished=True,
            resume_errored=True,
            param_space=space,
        )
    else:
        scheduler = None
        if asha:
            from ray.tune.schedulers import ASHAScheduler

            scheduler = ASHAScheduler(
                time_attr="update",
                max_t=budget,
                grace_period=grace_updates or first_eval,
                reduction_factor=reduction_factor,
            )
        if searcher == "optuna":
            try:
                from ray.tune.search.optuna import OptunaSearch

                search_alg = OptunaSearch(seed=random_seed)
            except (ImportError, AssertionError) as err:
                raise ConfigError(
                    f"--searcher optuna needs optuna ({err}); pip install optuna"
                ) from None
        else:
            from ray.tune.search import BasicVariantGenerator

            # its own limit: Tune's max_concurrent_trials applies to a Searcher only
            search_alg = BasicVariantGenerator(
                random_state=random_seed, max_concurrent=max_concurrent or 0
            )
        tuner = tune.Tuner(
            trainable,
            param_space=space,
            tune_config=tune.TuneConfig(
                metric=metric,
                mode=mode,
                scheduler=scheduler,
                search_alg=search_alg,
                num_samples=num_samples,
                max_concurrent_trials=max_concurrent if searcher == "optuna" else None,
                trial_dirname_creator=_trial_dirname,
                # the next trial runs in the same worker process: no second start-up and
                # import (~4 s here); a trial seeds everything it uses (Trainer)
                reuse_actors=True,
            ),
            run_config=tune.RunConfig(
                name=name,
                storage_path=tune_storage,
                failure_config=tune.FailureConfig(max_failures=max_failures),
                checkpoint_config=tune.CheckpointConfig(num_to_keep=1),
                sync_config=tune.SyncConfig(sync_artifacts=uri),
                verbose=verbose,
            ),
        )
        _write_text(_join(experiment, _MANIFEST), json.dumps(manifest, indent=2) + "\n")
    # CheckpointConfig(num_to_keep=1) snapshots the experiment state at every checkpoint
    # (so that it never names a deleted checkpoint); it takes ~10 ms, but Tune warns about it
    os.environ.setdefault("TUNE_WARN_EXCESSIVE_EXPERIMENT_CHECKPOINT_SYNC_THRESHOLD_S", "0")
    results = tuner.fit()

    search_keys = list(search)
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
        if r.error is not None:
            lines = str(r.error).strip().splitlines() or [type(r.error).__name__]
            errors.append((Path(r.path).name, lines[-1]))
    best, markdown = _table(rows, search_keys, metric)
    rows.sort(key=lambda r: _rank_key(r.get(metric), metric))
    _write_text(_join(experiment, "best_configs.md"), markdown)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(rows[0]) if rows else ["status"])
    writer.writeheader()
    for r in rows:
        writer.writerow({k: json.dumps(v) if isinstance(v, list) else v for k, v in r.items()})
    _write_text(_join(experiment, "trials.csv"), buf.getvalue())
    unfinished = sum(r["status"] == "unfinished" for r in rows)
    return SweepResult(experiment, rows, best, markdown, errors, unfinished)
