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

The parts, in :mod:`torchrl_gofar.tune`: :mod:`~torchrl_gofar.tune.search_space`
(``--search`` parsing, config keys, metrics), :mod:`~torchrl_gofar.tune.trial` (a
trial: restore, train, report with checkpoints), :mod:`~torchrl_gofar.tune.results`
(the trials and best-configuration tables); this module is the driver,
:func:`tune_sweep`.
"""

from __future__ import annotations

import copy
import hashlib
import json
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from torchrl_gofar._ray import KILL_WIPES_ENV, init_ray, kill_once_marker, require_ray
from torchrl_gofar.training.config import ConfigError, resolve_config
from torchrl_gofar.training.datasets import dataset_cache_path, prepare_dataset
from torchrl_gofar.tune.results import SweepResult, _rank_key, best_configs, trial_rows, trials_csv
from torchrl_gofar.tune.search_space import METRIC_MODES, set_config_key
from torchrl_gofar.tune.trial import _MANIFEST, run_trial

__all__ = ["tune_sweep"]


# ---------------------------------------------------------------------------- storage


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


# ---------------------------------------------------------------------------- the steps


def _check_choices(metric: str, searcher: str) -> None:
    if metric not in METRIC_MODES:
        raise ConfigError(f"metric must be one of {sorted(METRIC_MODES)}, got {metric!r}.")
    if searcher not in ("random", "optuna"):
        raise ConfigError(f"searcher must be random or optuna, got {searcher!r}.")


def _trial_configs(
    bases: Mapping[tuple[str, str], Mapping[str, Any]], search: Mapping[str, Any]
) -> dict[str, dict]:
    """``"task/algorithm" -> config`` of the trials, checked with every grid value and one
    sample of every other domain (a bad key or value fails here, not in a trial)."""
    configs: dict[str, dict] = {}
    for (task, algorithm), base in bases.items():
        cfg = copy.deepcopy(dict(base))
        _absolute_paths(cfg)
        for key, domain in search.items():
            probe = copy.deepcopy(cfg)
            values = domain["grid_search"] if isinstance(domain, dict) else [domain.sample()]
            for v in values:
                set_config_key(probe, key, v)
                resolve_config({**probe, "run_dir": "unused"})
        resolve_config({**cfg, "run_dir": "unused"})
        configs[f"{task}/{algorithm}"] = cfg
    return configs


def _budget(configs: Mapping[str, dict]) -> tuple[int, int]:
    """The most updates of a trial, and the first evaluation (ASHA's default grace period)."""
    resolved = [resolve_config({**c, "run_dir": "u"}) for c in configs.values()]
    return max(int(r["updates"]) for r in resolved), min(int(r["eval"]["every"]) for r in resolved)


def _param_space(
    algorithms: list[str],
    tasks: list[str],
    groups: list[list[int]],
    search: Mapping[str, Any],
    searcher: str,
) -> dict[str, Any]:
    """Tune's param space: a grid over algorithms, tasks and seed groups (where more than one),
    and the search domains; Optuna takes no grid."""
    from ray import tune

    def axis(values: list) -> Any:
        return tune.grid_search(values) if len(values) > 1 else values[0]

    space = {"algorithm": axis(algorithms), "task": axis(tasks), "seeds": axis(groups), **search}
    if searcher == "optuna":
        grids = [k for k, v in space.items() if isinstance(v, dict) and "grid_search" in v]
        if grids:
            raise ConfigError(
                f"--searcher optuna takes no grid ({', '.join(grids)}): search one algorithm, "
                "task and seed group at a time, with choice: instead of grid:"
            )
    return space


def _scheduler(asha: bool, budget: int, grace_updates: int, reduction_factor: int) -> Any:
    if not asha:
        return None
    from ray.tune.schedulers import ASHAScheduler

    return ASHAScheduler(
        time_attr="update",
        max_t=budget,
        grace_period=grace_updates,
        reduction_factor=reduction_factor,
    )


def _search_alg(searcher: str, random_seed: int, max_concurrent: int | None) -> Any:
    if searcher == "optuna":
        try:
            from ray.tune.search.optuna import OptunaSearch

            return OptunaSearch(seed=random_seed)
        except (ImportError, AssertionError) as err:
            raise ConfigError(
                f"--searcher optuna needs optuna ({err}); pip install optuna"
            ) from None
    from ray.tune.search import BasicVariantGenerator

    # its own limit: Tune's max_concurrent_trials applies to a Searcher only
    return BasicVariantGenerator(random_state=random_seed, max_concurrent=max_concurrent or 0)


def _trainable(
    configs: Mapping[str, dict], *, root: str | None, per_trial: bool, cpus: float, gpus: float
) -> Any:
    """:func:`run_trial` with the trials' configs and options, asking for its resources."""
    from ray import tune

    options = {
        "root": root,
        "per_trial": per_trial,
        "kill_marker": kill_once_marker(),
        "kill_wipes": bool(os.environ.get(KILL_WIPES_ENV)),
    }
    return tune.with_resources(
        tune.with_parameters(run_trial, bases=configs, options=options), {"cpu": cpus, "gpu": gpus}
    )


@dataclass
class _TunerArgs:
    """What a new Tuner is made of besides the trainable and the param space."""

    name: str
    tune_storage: str
    uri: bool
    metric: str
    searcher: str
    num_samples: int
    max_concurrent: int | None
    max_failures: int
    random_seed: int
    verbose: int


def _new_tuner(trainable: Any, space: Mapping[str, Any], scheduler: Any, a: _TunerArgs) -> Any:
    from ray import tune

    return tune.Tuner(
        trainable,
        param_space=space,
        tune_config=tune.TuneConfig(
            metric=a.metric,
            mode=METRIC_MODES[a.metric],
            scheduler=scheduler,
            search_alg=_search_alg(a.searcher, a.random_seed, a.max_concurrent),
            num_samples=a.num_samples,
            max_concurrent_trials=a.max_concurrent if a.searcher == "optuna" else None,
            trial_dirname_creator=_trial_dirname,
            # the next trial runs in the same worker process: no second start-up and
            # import (~4 s here); a trial seeds everything it uses (Trainer)
            reuse_actors=True,
        ),
        run_config=tune.RunConfig(
            name=a.name,
            storage_path=a.tune_storage,
            failure_config=tune.FailureConfig(max_failures=a.max_failures),
            checkpoint_config=tune.CheckpointConfig(num_to_keep=1),
            sync_config=tune.SyncConfig(sync_artifacts=a.uri),
            verbose=a.verbose,
        ),
    )


def _write_results(
    experiment: str, rows: list[dict[str, Any]], errors: list, search_keys: list, metric: str
) -> SweepResult:
    """``best_configs.md`` and ``trials.csv`` into the experiment; the rows best first."""
    best, markdown = best_configs(rows, search_keys, metric)
    rows.sort(key=lambda r: _rank_key(r.get(metric), metric))
    _write_text(_join(experiment, "best_configs.md"), markdown)
    _write_text(_join(experiment, "trials.csv"), trials_csv(rows))
    unfinished = sum(r["status"] == "unfinished" for r in rows)
    return SweepResult(experiment, rows, best, markdown, errors, unfinished)


# ---------------------------------------------------------------------------- the driver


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

    _check_choices(metric, searcher)
    search = dict(search or {})
    seeds = list(seeds)
    groups = [seeds[i : i + max(1, stack)] for i in range(0, len(seeds), max(1, stack))]
    algorithms = sorted({a for _, a in bases})
    tasks = sorted({t for t, _ in bases})
    configs = _trial_configs(bases, search)
    budget, first_eval = _budget(configs)
    space = _param_space(algorithms, tasks, groups, search, searcher)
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
    trainable = _trainable(
        configs,
        root=None if uri else storage,
        per_trial=per_trial,
        cpus=cpus_per_trial,
        gpus=gpus_per_trial,
    )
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
        scheduler = _scheduler(asha, budget, grace_updates or first_eval, reduction_factor)
        args = _TunerArgs(
            name=name,
            tune_storage=tune_storage,
            uri=uri,
            metric=metric,
            searcher=searcher,
            num_samples=num_samples,
            max_concurrent=max_concurrent,
            max_failures=max_failures,
            random_seed=random_seed,
            verbose=verbose,
        )
        tuner = _new_tuner(trainable, space, scheduler, args)
        _write_text(_join(experiment, _MANIFEST), json.dumps(manifest, indent=2) + "\n")
    # CheckpointConfig(num_to_keep=1) snapshots the experiment state at every checkpoint
    # (so that it never names a deleted checkpoint); it takes ~10 ms, but Tune warns about it
    os.environ.setdefault("TUNE_WARN_EXCESSIVE_EXPERIMENT_CHECKPOINT_SYNC_THRESHOLD_S", "0")
    results = tuner.fit()

    search_keys = list(search)
    rows, errors = trial_rows(
        results, search_keys, budget=budget, storage=storage, uri=uri, per_trial=per_trial
    )
    return _write_results(experiment, rows, errors, search_keys, metric)
