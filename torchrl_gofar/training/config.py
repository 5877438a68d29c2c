"""The training recipe's configuration: defaults, merging and validation.

:data:`DEFAULT_CONFIG` is read from the recipe's Hydra files
(``torchrl_gofar/configs/``, :mod:`torchrl_gofar.training.defaults`);
:func:`resolve_config` accepts any nested mapping (a Hydra ``DictConfig``
converted to a container, or a plain dict in Python), fills the defaults,
resolves the algorithm's hyper-parameters for the task and checks every
value, so a bad config fails before any data is touched, with a message that
names the key.
"""

from __future__ import annotations

import copy
import warnings
from collections.abc import Mapping
from typing import Any

import torch

from torchrl_gofar.divergences import get_divergence
from torchrl_gofar.envs.registry import available_tasks, get_task
from torchrl_gofar.training.algorithms import available_algorithms, resolve_params
from torchrl_gofar.training.defaults import recipe_defaults, task_settings
from torchrl_gofar.training.schema import CONFIG_RULES, ConfigError, check

__all__ = ["ConfigError", "DEFAULT_CONFIG", "DATASET_COMPOSITIONS", "resolve_config"]


#: dataset compositions the recipe can collect itself (G.3): random actions,
#: or 10% scripted-expert + 90% random episodes (the paper's mixtures use a
#: trained DDPG+HER agent for the expert part; see docs/data.md)
DATASET_COMPOSITIONS = {"random": {"random": 1.0}, "mixture": {"expert": 0.1, "random": 0.9}}


#: the message for a config that still sets the removed ``fast_path`` key
_FAST_PATH_GONE = (
    "fast_path={} is ignored: the plain-tensor fast path is gone; every method trains with "
    "one step, torchrl_gofar.training.UpdateStep over the TorchRL losses (the same numbers: "
    "tests/test_golden_traces.py), so there is nothing to choose (drop the key)."
)

#: the recipe's defaults: ``torchrl_gofar/configs/config.yaml``, the file Hydra composes
DEFAULT_CONFIG: dict[str, Any] = recipe_defaults()

#: keys a resumed run may change (they do not change what is trained; ``fast_path``
#: is gone but stays listed, so that a run directory written before may resume)
RESUMABLE_CHANGES = (
    "updates",
    "resume",
    "progress",
    "eval.final_episodes",
    "dataset.workers",
    "fast_path",
    "num_threads",
    "compile",
    "label",  # the run's name in reports only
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
    config = dict(config or {})
    if "fast_path" in config:
        warnings.warn(_FAST_PATH_GONE.format(config.pop("fast_path")), stacklevel=2)
    cfg = _merge(DEFAULT_CONFIG, config)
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
    _check_divergence(name, cfg["algorithm"].get("divergence"))

    check(cfg, CONFIG_RULES, error=ConfigError)  # types and ranges: training/schema.py
    if cfg["seeds"] is not None:
        cfg["seeds"] = list(cfg["seeds"])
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

    composition = cfg["dataset"]["composition"] or task_cfg.get("composition")
    # G.3 (task/<name>.yaml): random data for FetchReach and D'ClawTurn, else a mixture
    composition = composition or task_settings(task_name).get("composition") or "mixture"
    if composition not in DATASET_COMPOSITIONS:
        raise ConfigError(
            f"dataset.composition must be one of {sorted(DATASET_COMPOSITIONS)}, "
            f"got {composition!r}."
        )
    cfg["dataset"]["composition"] = composition
    cfg["task"] = {"name": get_task(task_name).name, "composition": composition}
    if cfg["run_dir"] is None:
        cfg["run_dir"] = f"runs/{task_name}/{name}/seed{cfg['seed']}"
    return cfg


def _check_divergence(algorithm: str, value: str | None) -> None:
    """A registered name, or an import path to an FDivergence (imported, never called
    unless it is one): ``ConfigError`` naming ``<algorithm>.divergence`` otherwise."""
    if value is None:
        return
    try:
        get_divergence(value)
    except (ValueError, TypeError) as err:
        raise ConfigError(f"{algorithm}.divergence: {err}") from None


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
