"""The training recipe's configuration: defaults, merging and validation.

The recipe's Hydra files (``recipes/configs/``) mirror :data:`DEFAULT_CONFIG`;
:func:`resolve_config` accepts any nested mapping (a Hydra ``DictConfig``
converted to a container, or a plain dict in Python), fills the defaults,
resolves the algorithm's hyper-parameters for the task and checks every
value, so a bad config fails before any data is touched, with a message that
names the key.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from typing import Any

import torch

from torchrl_gofar.envs.registry import available_tasks, get_task
from torchrl_gofar.training.algorithms import available_algorithms, resolve_params
from torchrl_gofar.training.fast import PRECISIONS

__all__ = ["ConfigError", "DEFAULT_CONFIG", "DATASET_COMPOSITIONS", "resolve_config"]


class ConfigError(ValueError):
    """A configuration value is missing, unknown or out of range."""


#: dataset compositions the recipe can collect itself (G.3): random actions,
#: or 10% scripted-expert + 90% random episodes (the paper's mixtures use a
#: trained DDPG+HER agent for the expert part; see docs/data.md)
DATASET_COMPOSITIONS = {"random": {"random": 1.0}, "mixture": {"expert": 0.1, "random": 0.9}}

#: G.3: random data covers the goals of FetchReach and D'ClawTurn; the others
#: get an expert/random mixture
_TASK_COMPOSITION = {"FetchReach": "random", "DClawTurn": "random"}

DEFAULT_CONFIG: dict[str, Any] = {
    "algorithm": {"name": "gofar"},
    "task": {"name": "FetchReach"},
    "seed": 0,
    "seeds": None,
    "updates": 10_000,
    "batch_size": 512,
    "device": "cpu",
    "num_threads": 1,
    "compile": False,
    "fast_path": "auto",
    "precision": "fp32",
    "lr_schedule": "constant",
    "dataset": {
        "path": None,
        "composition": None,
        "transitions": 300_000,
        "seed": 0,
        "cache_dir": None,
        "workers": None,
        "verify": True,
    },
    "eval": {"every": 2500, "episodes": 20, "final_episodes": 100, "num_envs": 2, "seed": 1000},
    "checkpoint": {"every": 2500},
    "log": {"backend": "csv", "every": 100, "project": "torchrl-gofar"},
    "run_dir": None,
    "resume": False,
    "progress": True,
}

_LOG_BACKENDS = ("csv", "tensorboard", "wandb", "none")
#: learning-rate schedules over the run's ``updates`` (every optimiser of the method)
LR_SCHEDULES = ("constant", "cosine", "linear")
#: how updates run: "auto" takes the plain-tensor fast path where the method has one
#: (torchrl_gofar.training.fast), true requires it, false keeps the TensorDict losses
FAST_PATH_CHOICES = ("auto", True, False)
#: keys a resumed run may change (they do not change what is trained; the fast
#: path and the TensorDict path compute the same update to float rounding)
RESUMABLE_CHANGES = (
    "updates",
    "resume",
    "progress",
    "eval.final_episodes",
    "dataset.workers",
    "fast_path",
    "num_threads",
    "compile",
)


def _merge(base: dict, override: Mapping, path: str = "") -> dict:
    out = copy.deepcopy(base)
    for key, value in override.items():
        where = f"{path}{key}"
        if key not in base:
            if path.startswith(("algorithm", "task")):
                out[key] = value
                continue
            raise ConfigError(f"Unknown config key {where!r}; valid keys here: {sorted(base)}.")
        if isinstance(base[key], dict):
            if value is None:
                continue
            if not isinstance(value, Mapping):
                raise ConfigError(f"{where} must be a mapping, got {value!r}.")
            out[key] = _merge(base[key], value, f"{where}.")
        else:
            out[key] = value
    return out


def _int(cfg: Mapping, key: str, minimum: int, where: str | None = None) -> int:
    value = cfg[key]
    name = where or key
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ConfigError(f"{name} must be an integer >= {minimum}, got {value!r}.")
    return value


def resolve_config(config: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Defaults + ``config``, validated; the algorithm section gets all its hyper-parameters.

    Raises:
        ConfigError: unknown keys, an unknown algorithm / task / composition,
            or a value out of range (the message names the key).

    Examples:
        >>> from torchrl_gofar.training import resolve_config
        >>> cfg = resolve_config({"algorithm": {"name": "ddpg"}, "updates": 100})
        >>> cfg["algorithm"]["relabel_ratio"], cfg["dataset"]["composition"]
        (0.2, 'random')
        >>> cfg["run_dir"]
        'runs/FetchReach/ddpg/seed0'
        >>> resolve_config({"updates": 0})
        Traceback (most recent call last):
        ...
        torchrl_gofar.training.config.ConfigError: updates must be an integer >= 1, got 0.
    """
    cfg = _merge(DEFAULT_CONFIG, dict(config or {}))
    algo = dict(cfg["algorithm"])
    task_cfg = dict(cfg["task"])
    name = algo.get("name")
    if name not in available_algorithms():
        raise ConfigError(f"Unknown algorithm {name!r}; choose from {available_algorithms()}.")
    task_name = task_cfg.get("name")
    if task_name not in available_tasks():
        raise ConfigError(f"Unknown task {task_name!r}; choose from {available_tasks()}.")
    task_extra = sorted(set(task_cfg) - {"name", "composition"})
    if task_extra:
        raise ConfigError(f"Unknown task option(s) {task_extra}; valid: ['composition', 'name'].")
    try:
        cfg["algorithm"] = resolve_params(name, task_name, algo)
    except ValueError as err:
        raise ConfigError(str(err)) from None

    _int(cfg, "seed", 0)
    seeds = cfg["seeds"]
    if seeds is not None:
        ok = isinstance(seeds, (list, tuple)) and len(seeds) > 0
        ok = ok and all(isinstance(x, int) and not isinstance(x, bool) and x >= 0 for x in seeds)
        if not ok or len(set(seeds)) != len(seeds):
            raise ConfigError(f"seeds must be a list of distinct integers >= 0, got {seeds!r}.")
        cfg["seeds"] = list(seeds)
    _int(cfg, "updates", 1)
    _int(cfg, "batch_size", 1)
    if cfg["num_threads"] is not None:
        _int(cfg, "num_threads", 1)
    for section, key, minimum in [
        ("eval", "every", 1),
        ("eval", "episodes", 1),
        ("eval", "final_episodes", 1),
        ("eval", "num_envs", 1),
        ("eval", "seed", 0),
        ("checkpoint", "every", 1),
        ("log", "every", 1),
        ("dataset", "transitions", 1),
        ("dataset", "seed", 0),
    ]:
        _int(cfg[section], key, minimum, f"{section}.{key}")
    if cfg["dataset"]["workers"] is not None:
        _int(cfg["dataset"], "workers", 0, "dataset.workers")
    try:
        device = torch.device(cfg["device"])
    except (RuntimeError, TypeError):
        raise ConfigError(
            f"device must be a torch device such as cpu or cuda:0, got {cfg['device']!r}."
        ) from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(
            f"device={cfg['device']} but torch sees no CUDA device here; use device=cpu."
        )
    if cfg["fast_path"] not in FAST_PATH_CHOICES:
        raise ConfigError(f"fast_path must be auto, true or false, got {cfg['fast_path']!r}.")
    if cfg["precision"] not in PRECISIONS:
        raise ConfigError(f"precision must be one of {PRECISIONS}, got {cfg['precision']!r}.")
    if cfg["lr_schedule"] not in LR_SCHEDULES:
        raise ConfigError(f"lr_schedule must be one of {LR_SCHEDULES}, got {cfg['lr_schedule']!r}.")
    if cfg["log"]["backend"] not in _LOG_BACKENDS:
        raise ConfigError(
            f"log.backend must be one of {_LOG_BACKENDS}, got {cfg['log']['backend']!r}."
        )

    composition = cfg["dataset"]["composition"] or task_cfg.get("composition")
    composition = composition or _TASK_COMPOSITION.get(task_name, "mixture")
    if composition not in DATASET_COMPOSITIONS:
        raise ConfigError(
            f"dataset.composition must be one of {sorted(DATASET_COMPOSITIONS)}, "
            f"got {composition!r}."
        )
    cfg["dataset"]["composition"] = composition
    cfg["task"] = {"name": get_task(task_name).name, "composition": composition}
    if cfg["run_dir"] is None:
        cfg["run_dir"] = f"runs/{task_name}/{name}/seed{cfg['seed']}"
    for section, key in (("", "resume"), ("", "progress"), ("", "compile"), ("dataset", "verify")):
        where = cfg[section] if section else cfg
        if not isinstance(where[key], bool):
            name = f"{section}.{key}" if section else key
            raise ConfigError(f"{name} must be true or false, got {where[key]!r}.")
    return cfg


def config_differences(a: Mapping, b: Mapping, path: str = "") -> list[str]:
    """Dotted keys whose values differ between two resolved configs."""
    out = []
    for key in sorted(set(a) | set(b)):
        where = f"{path}{key}"
        va, vb = a.get(key), b.get(key)
        if isinstance(va, Mapping) and isinstance(vb, Mapping):
            out += config_differences(va, vb, f"{where}.")
        elif va != vb:
            out.append(where)
    return out
