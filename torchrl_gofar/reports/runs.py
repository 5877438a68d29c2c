"""Training runs as the report reads them: loading, ordering and labelling run directories.

A *run directory* is any directory (at any depth under the runs root, usually
``<root>/<task>/<algorithm>/seed<k>/``) that holds ``config.yaml`` with at least
``algorithm.name``, ``task.name``, ``seed`` and ``updates``. It also holds
``eval.csv`` (one row per evaluation: ``update, wall_time_s, episodes`` and each
metric with its ``_std`` over evaluation episodes) and, once the run finished,
``final.json`` (the final metrics, the update count and the dataset checksum),
or ``diverged.json`` if a non-finite loss or weight stopped it.

Each run has a *label*, the method it stands for in the tables and plots
(:func:`label_runs`): ``config.yaml``'s optional ``label`` if it has one, else
the algorithm name, made unique from the differing config keys
(``gofar [divergence=kl]``) where runs of one algorithm, task and seed differ
in config.
"""

from __future__ import annotations

import csv
import json
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from torchrl_gofar.evaluation import METRICS
from torchrl_gofar.training.algorithms import ALGORITHMS, display_name
from torchrl_gofar.training.run_dir import read_diverged

__all__ = [
    "ALGORITHM_ORDER",
    "TASK_ORDER",
    "Run",
    "check_duplicates",
    "check_metrics",
    "find_runs",
    "group_runs",
    "label_runs",
    "load_run",
    "order_labels",
]

#: table column order: the registry's (the paper's methods first, in its order)
ALGORITHM_ORDER: tuple[str, ...] = tuple(ALGORITHMS)
TASK_ORDER: tuple[str, ...] = (
    "FetchReach",
    "FetchPush",
    "FetchPickAndPlace",
    "FetchSlide",
    "HandReach",
    "DClawTurn",
)

_RUN_LAYOUT = (
    "a run directory contains config.yaml (with algorithm.name, task.name, seed, updates), "
    "eval.csv (one row per evaluation) and, once finished, final.json"
)
#: config keys that place or drive a run rather than say what it trains: never in a label
_RUN_KEYS = frozenset({"run_dir", "resume", "progress", "seed", "seeds", "label"})
#: shown for a key that one run's config.yaml lacks (written before the key existed)
_UNSET = "unset"


# ---------------------------------------------------------------------------
# ordering


def _order(names: Iterable[str], canonical: Sequence[str]) -> list[str]:
    # canonical names first, in their order; any others alphabetically
    names = set(names)
    known = [n for n in canonical if n in names]
    return known + sorted(names - set(canonical))


def _pos(name: str, canonical: Sequence[str]) -> tuple[int, str]:
    return (canonical.index(name), "") if name in canonical else (len(canonical), name)


def order_labels(algorithm_of: Mapping[str, str]) -> list[str]:
    """Run labels in table order: by their algorithm's place in the registry, the plain
    algorithm name first, then alphabetically.

    ``algorithm_of`` maps each label to its algorithm's name.

    >>> order_labels({"wgcsl": "wgcsl", "gofar [divergence=kl]": "gofar", "mine": "mine"})
    ['gofar [divergence=kl]', 'wgcsl', 'mine']
    """
    return sorted(algorithm_of, key=lambda label: _label_key(label, algorithm_of[label]))


def _label_key(label: str, algorithm: str) -> tuple:
    # the algorithm's place, then its plain name before other labels, then alphabetically
    return (*_pos(algorithm, ALGORITHM_ORDER), label != algorithm, label)


def check_metrics(metrics: Sequence[str]) -> tuple[str, ...]:
    """``metrics`` as a tuple, or a ValueError naming the unknown ones."""
    unknown = [m for m in metrics if m not in METRICS]
    if unknown or not metrics:
        raise ValueError(f"unknown metric(s) {unknown}: choose from {', '.join(METRICS)}")
    return tuple(metrics)


# ---------------------------------------------------------------------------
# one run


@dataclass(frozen=True, eq=False)
class Run:
    """One training run, as read from its directory.

    Attributes:
        path: the run directory.
        name: the directory relative to the runs root (for messages and tables).
        task, algorithm, seed: from ``config.yaml``.
        target_updates: ``updates`` from ``config.yaml`` (the planned count).
        curve: ``"update"`` and each metric column of ``eval.csv`` as arrays,
            sorted by update (empty arrays when there is no evaluation yet).
        final: the parsed ``final.json``, or ``None`` for an unfinished run.
        label: the method the run stands for in the tables and plots (default
            the algorithm name; see :func:`label_runs`).
        config: the parsed ``config.yaml``.
        diverged: the parsed ``diverged.json`` of a run stopped by a non-finite loss
            or weight (see :class:`~torchrl_gofar.training.RunDiverged`), else ``None``.
    """

    path: Path
    name: str
    task: str
    algorithm: str
    seed: int
    target_updates: int
    curve: dict[str, np.ndarray]
    final: dict[str, Any] | None
    label: str = ""
    config: Mapping[str, Any] = field(default_factory=dict)
    diverged: Mapping[str, Any] | None = None

    def __post_init__(self) -> None:
        if not self.label:
            object.__setattr__(self, "label", self.algorithm)

    @property
    def finished(self) -> bool:
        return self.final is not None

    @property
    def updates(self) -> int | None:
        """Updates done: ``final.json``'s count, else the last evaluated update."""
        if self.final is not None:
            return int(self.final.get("updates", self.target_updates))
        return int(self.curve["update"][-1]) if len(self.curve["update"]) else None

    @property
    def dataset_sha256(self) -> str | None:
        dataset = (self.final or {}).get("dataset") or {}
        sha = dataset.get("sha256") if isinstance(dataset, dict) else None
        return str(sha) if sha else None

    @property
    def wall_time_s(self) -> float | None:
        """``final.json``'s training wall time (a stacked process's, shared by its members)."""
        value = (self.final or {}).get("wall_time_s")
        return float(value) if isinstance(value, int | float) else None

    @property
    def stacked_members(self) -> int:
        """How many seeds trained in this run's process (1 unless stacked)."""
        value = (self.final or {}).get("stacked_members", 1)
        return int(value) if isinstance(value, int) and value >= 1 else 1

    @property
    def machine(self) -> str | None:
        """``final.json``'s machine in words (processor, cores, torch threads, device, torch)."""
        m = (self.final or {}).get("machine")
        if not isinstance(m, dict):
            return None
        threads = m.get("torch_threads")
        return (
            f"{m.get('cpu_model') or m.get('processor', '?')}, {m.get('cpu_count', '?')} cores, "
            f"{threads} torch thread{'s' if threads != 1 else ''}, {m.get('device', '?')}, "
            f"torch {m.get('torch', '?')}"
        )

    @property
    def display(self) -> str:
        """The label as a table header: the algorithm's display name in place of its name
        (``GoFAR [divergence=kl]``); an explicit ``label`` from ``config.yaml`` verbatim."""
        if self.label == self.algorithm:
            return display_name(self.algorithm)
        if self.config.get("label") != self.label and self.label.startswith(f"{self.algorithm} ["):
            return display_name(self.algorithm) + self.label[len(self.algorithm) :]
        return self.label

    def final_metrics(self, *, include_unfinished: bool = False) -> dict[str, float] | None:
        """The metrics that enter the tables: ``final.json``'s, or (if allowed) the last eval row
        of an unfinished run; never a diverged run's."""
        if self.final is not None:
            items = self.final["metrics"].items()
            return {k: float(v) for k, v in items if isinstance(v, int | float)}
        if include_unfinished and self.diverged is None and len(self.curve["update"]):
            return {k: float(v[-1]) for k, v in self.curve.items() if k != "update"}
        return None


def _load_config(path: Path) -> dict[str, Any]:
    try:
        config = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise ValueError(f"malformed {path}: {err}") from err
    if not isinstance(config, dict):
        raise ValueError(f"malformed {path}: expected a mapping, got {type(config).__name__}")

    def name_of(key: str) -> str:
        value = config.get(key)
        # the recipe writes ``{name: ..., <params>}``; accept a bare name too
        value = value.get("name") if isinstance(value, dict) else value
        if not isinstance(value, str) or not value:
            raise ValueError(f"malformed {path}: missing {key}.name")
        return value

    out = {"task": name_of("task"), "algorithm": name_of("algorithm")}
    for key in ("seed", "updates"):
        value = config.get(key)
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"malformed {path}: {key!r} must be an integer, got {value!r}")
        out[key] = value
    label = config.get("label")
    if label is not None and (not isinstance(label, str) or not label.strip()):
        raise ValueError(f"malformed {path}: 'label' must be a non-empty string, got {label!r}")
    out["label"] = label
    out["config"] = config
    return out


def _load_eval(path: Path, metrics: Sequence[str]) -> dict[str, np.ndarray]:
    columns = ["update", *metrics]
    empty = {c: np.zeros(0) for c in columns}
    if not path.exists() or path.stat().st_size == 0:
        return empty  # a run that has not evaluated yet
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        missing = [c for c in columns if c not in (reader.fieldnames or [])]
        if missing:
            raise ValueError(f"malformed {path}: missing column(s) {', '.join(missing)}")
        rows: dict[int, list[float]] = {}
        for line, row in enumerate(reader, start=2):
            try:
                values = [float(row[c]) for c in columns]
            except (TypeError, ValueError) as err:
                raise ValueError(f"malformed {path}, line {line}: {err}") from err
            if values[0] != int(values[0]):
                raise ValueError(f"malformed {path}, line {line}: update {values[0]} not integral")
            rows[int(values[0])] = values  # a resumed run may re-evaluate: keep the last
    if not rows:
        return empty
    table = np.array([rows[u] for u in sorted(rows)], dtype=float)
    return {c: table[:, i] for i, c in enumerate(columns)}


def _load_final(path: Path, metrics: Sequence[str], config: Mapping[str, Any]) -> dict | None:
    if not path.exists():
        return None
    try:
        final = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"malformed {path}: {err}") from err
    if not isinstance(final, dict) or not isinstance(final.get("metrics"), dict):
        raise ValueError(f"malformed {path}: no 'metrics' mapping")
    for m in metrics:
        value = final["metrics"].get(m)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueError(f"malformed {path}: metrics.{m} must be a number, got {value!r}")
    for key in ("task", "algorithm", "seed"):
        if key in final and final[key] != config[key]:
            raise ValueError(
                f"inconsistent {path}: {key}={final[key]!r} but config.yaml says {config[key]!r}"
            )
    return final


def load_run(
    run_dir: str | os.PathLike,
    *,
    root: str | os.PathLike | None = None,
    metrics: Sequence[str] = METRICS,
) -> Run:
    """Read one run directory (see the module docstring for its files).

    Its label is ``config.yaml``'s ``label``, else the algorithm name
    (:func:`find_runs` also tells apart runs that differ in config).

    Raises:
        ValueError: naming the file, if ``config.yaml``, ``eval.csv`` or
            ``final.json`` is malformed.
    """
    run_dir = Path(run_dir)
    config = _load_config(run_dir / "config.yaml")
    name = str(run_dir.relative_to(root)) if root is not None else str(run_dir)
    final = _load_final(run_dir / "final.json", metrics, config)
    return Run(
        path=run_dir,
        name=name,
        task=config["task"],
        algorithm=config["algorithm"],
        seed=config["seed"],
        target_updates=config["updates"],
        curve=_load_eval(run_dir / "eval.csv", metrics),
        final=final,
        label=config["label"] or config["algorithm"],
        config=config["config"],
        diverged=read_diverged(run_dir) if final is None else None,
    )


# ---------------------------------------------------------------------------
# labels


def _flat(config: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in config.items():
        if isinstance(value, Mapping):
            out.update(_flat(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def _settings(run: Run) -> dict[str, str]:
    """What a run trains: its config's dotted keys (values as text), without the names and the
    keys that only place or drive the run (:data:`_RUN_KEYS`)."""
    skip = {"algorithm", "algorithm.name", "task", "task.name"}
    flat = _flat(run.config)
    return {k: _text(v) for k, v in flat.items() if k not in skip and k not in _RUN_KEYS}


def _text(value: Any) -> str:
    # YAML's spelling (null, true, [256,256]); strings bare
    if isinstance(value, str):
        return value
    return json.dumps(value, sort_keys=True, separators=(",", ":"), default=str)


def _differing(runs: Sequence[Run], settings: Mapping[int, Mapping[str, str]]) -> set[str]:
    """The keys whose value (or presence) is not the same in all ``runs``."""
    keys = set().union(*(settings[id(r)] for r in runs))
    return {k for k in keys if len({settings[id(r)].get(k, _UNSET) for r in runs}) > 1}


def _variant_label(algorithm: str, settings: Mapping[str, str], keys: Sequence[str]) -> str:
    def short(key: str) -> str:
        return key.removeprefix("algorithm.")

    return f"{algorithm} [{', '.join(f'{short(k)}={settings.get(k, _UNSET)}' for k in keys)}]"


def _distinguishing_keys(runs: Sequence[Run]) -> list[str]:
    """The config keys whose values differ between runs of one algorithm that share a task and
    a seed, the ``algorithm.*`` keys first; empty when no two runs share a task and a seed."""
    clashes = [g for g in _group(runs, lambda r: (r.task, r.seed)).values() if len(g) > 1]
    if not clashes:
        return []
    settings = {id(r): _settings(r) for r in runs}
    differing = set().union(*(_differing(g, settings) for g in clashes))
    return sorted(differing, key=lambda k: (not k.startswith("algorithm."), k))


def label_runs(runs: Iterable[Run]) -> list[Run]:
    """The runs with their labels, the method each stands for in the tables and plots.

    A run's label is its ``config.yaml``'s ``label`` where it has one. The other
    runs are labelled by algorithm: the algorithm name, unless two of its runs
    share a task and a seed but differ in config; then every run of that
    algorithm gets the values of the keys that differ between such runs, the
    ``algorithm`` section's first, without its prefix (``gofar [divergence=kl]``,
    ``gofar [divergence=chi2, lr_schedule=cosine]``; a key a run's config lacks
    reads ``unset``). Keys that only place or drive a run (``run_dir``,
    ``resume``, ``progress``, ``seed``, ``seeds``) never count: runs that differ
    in nothing else stay duplicates, which :func:`check_duplicates` refuses.
    """
    runs = list(runs)
    labels = {id(r): r.config.get("label") or r.algorithm for r in runs}
    unlabelled = [r for r in runs if not r.config.get("label")]
    for algorithm, group in _group(unlabelled, lambda r: r.algorithm).items():
        keys = _distinguishing_keys(group)
        if keys:
            for r in group:
                labels[id(r)] = _variant_label(algorithm, _settings(r), keys)
    return [replace(r, label=labels[id(r)]) for r in runs]


def check_duplicates(runs: Iterable[Run]) -> None:
    """Refuse two runs with one (task, label, seed), and a label naming two algorithms.

    Raises:
        ValueError: naming both run directories.
    """
    seen: dict[tuple[str, str, int], Run] = {}
    algorithm_of: dict[str, Run] = {}
    for run in runs:
        other = algorithm_of.setdefault(run.label, run)
        if other.algorithm != run.algorithm:
            raise ValueError(
                f"the label {run.label!r} names runs of two algorithms ({other.algorithm}: "
                f"{other.path}; {run.algorithm}: {run.path}): give them different labels"
            )
        key = (run.task, run.label, run.seed)
        if key not in seen:
            seen[key] = run
            continue
        first = seen[key]
        what = f"two runs of task={run.task} algorithm={run.algorithm} seed={run.seed}"
        if _settings(first) == _settings(run):
            why = "with the same config (remove one, or set `label` in one's config.yaml)"
        else:
            why = f"labelled {run.label!r} (set different `label`s in their config.yaml)"
        raise ValueError(f"{what} {why}: {first.path} and {run.path}")


# ---------------------------------------------------------------------------
# all runs under a root


def _sort_key(run: Run) -> tuple:
    return (*_pos(run.task, TASK_ORDER), *_label_key(run.label, run.algorithm), run.seed)


def _group(runs: Iterable[Run], key: Any) -> dict[Any, list[Run]]:
    groups: dict[Any, list[Run]] = {}
    for run in runs:
        groups.setdefault(key(run), []).append(run)
    return groups


def group_runs(runs: Iterable[Run]) -> dict[tuple[str, str], list[Run]]:
    """``(task, label) -> runs`` (over seeds), in table order."""
    return _group(sorted(runs, key=_sort_key), lambda r: (r.task, r.label))


def _hidden(rel: Path) -> bool:
    return any(part.startswith(".") for part in rel.parts)


def find_runs(root: str | os.PathLike, *, metrics: Sequence[str] = METRICS) -> list[Run]:
    """All run directories under ``root`` (at any depth), labelled (:func:`label_runs`) and
    sorted by task, algorithm, label, seed.

    Directories whose path (below ``root``) has a hidden component are skipped.

    Raises:
        FileNotFoundError: if ``root`` does not exist.
        ValueError: if there is no run directory, a file is malformed, or two
            runs share (task, label, seed) (:func:`check_duplicates`).
    """
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"runs root {root} does not exist (or is not a directory)")
    # hidden directories are not runs: Hydra keeps a copy of config.yaml in ``.hydra/``
    configs = sorted(
        c for c in root.rglob("config.yaml") if not _hidden(c.parent.relative_to(root))
    )
    if not configs:
        raise ValueError(f"no run directories under {root}: {_RUN_LAYOUT}")
    runs = label_runs(load_run(c.parent, root=root, metrics=metrics) for c in configs)
    check_duplicates(runs)
    return sorted(runs, key=_sort_key)
