"""Types and ranges of every configuration key, as one declarative table.

The defaults live in the YAML files (:mod:`torchrl_gofar.training.defaults`);
what a value may be lives here: :data:`ALGORITHM_RULES` for the methods'
hyper-parameters, :data:`CONFIG_RULES` for the recipe's other keys. A rule is
a small callable that returns an error text or ``None``; :func:`check` runs a
table over a config and raises with the key's dotted name, so each key's
constraint is written once, next to its neighbours, instead of a chain of
hand-written ``if`` s.

This module imports neither torch nor the simulators: ``recipes/train.py`` runs
:func:`check_recipe_config` on the composed Hydra config first, so a bad value
is refused in a second or two instead of after every heavy import (the full
check, :func:`~torchrl_gofar.training.resolve_config`, still runs afterwards:
task defaults, the device, whether a divergence name is registered).
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from torchrl_gofar.training.defaults import CONFIG_DIR, algorithm_defaults

__all__ = [
    "ALGORITHM_RULES",
    "CONFIG_RULES",
    "ConfigError",
    "GOFAR_VARIANT_NAMES",
    "PRECISIONS",
    "check",
    "check_recipe_config",
    "rule_for",
]


class ConfigError(ValueError):
    """A configuration value is missing, unknown or out of range."""


# defined here, below torch, for check_recipe_config; public (and pickled) under the name
# users import it by, torchrl_gofar.training.config.ConfigError
ConfigError.__module__ = "torchrl_gofar.training.config"


#: ``precision``'s values (the update step's autocast modes; torch-free here so that the
#: config check needs no torch; ``tests/test_run_safety.py`` keeps the copies equal)
PRECISIONS = ("fp32", "bf16")
#: the GoFAR variants (``torchrl_gofar.objectives.variants.GOFAR_VARIANTS`` defines them;
#: ``tests/test_run_safety.py`` keeps the names equal)
GOFAR_VARIANT_NAMES = ("gofar", "gofar_her", "gofar_binary", "gofar_kl")


def _number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


@dataclass(frozen=True)
class Number:
    """A finite real number within bounds (``lo``/``hi``; ``open_*``: bound excluded)."""

    lo: float = -math.inf
    hi: float = math.inf
    open_lo: bool = False
    open_hi: bool = False
    nullable: bool = False
    text: str | None = None  # the message, where the generic one reads badly

    def __call__(self, value: Any) -> str | None:
        if value is None and self.nullable:
            return None
        ok = _number(value) and math.isfinite(value)
        ok = ok and (value > self.lo if self.open_lo else value >= self.lo)
        ok = ok and (value < self.hi if self.open_hi else value <= self.hi)
        if ok:
            return None
        if self.text:
            return self.text
        if math.isfinite(self.lo) and math.isfinite(self.hi):
            left, right = "(" if self.open_lo else "[", ")" if self.open_hi else "]"
            return f"must lie in {left}{self.lo:g}, {self.hi:g}{right}"
        relation = ">" if self.open_lo else ">="
        return f"must be a finite number {relation} {self.lo:g}"


@dataclass(frozen=True)
class Integer:
    minimum: int = 0
    nullable: bool = False

    def __call__(self, value: Any) -> str | None:
        if value is None and self.nullable:
            return None
        if isinstance(value, bool) or not isinstance(value, int) or value < self.minimum:
            return f"must be an integer >= {self.minimum}"
        return None


@dataclass(frozen=True)
class Choice:
    allowed: tuple

    def __call__(self, value: Any) -> str | None:
        # bool and int compare equal (True == 1): match the type too
        ok = any(value == a and type(value) is type(a) for a in self.allowed)
        return None if ok else f"must be one of {list(self.allowed)}"


def _flag(value: Any) -> str | None:
    return None if isinstance(value, bool) else "must be true or false"


def _label(value: Any) -> str | None:
    if value is None or (isinstance(value, str) and value.strip()):
        return None
    return "must be a non-empty string or null"


def _widths(value: Any) -> str | None:
    ok = isinstance(value, (list, tuple)) and len(value) > 0
    ok = ok and all(isinstance(h, int) and not isinstance(h, bool) and h >= 1 for h in value)
    return None if ok else "must be a non-empty list of positive widths"


def _max_weight(value: Any) -> str | None:
    if value in (None, "variant") or (_number(value) and math.isfinite(value) and value > 0):
        return None
    return "must be a positive number or null"


#: a registered name (``chi2``, ``squared-hellinger``) or ``package.module:Name``
_DIVERGENCE = re.compile(
    r"^([A-Za-z0-9][\w -]*|[A-Za-z_]\w*(\.[A-Za-z_]\w*)*:[A-Za-z_]\w*(\.[A-Za-z_]\w*)*)$"
)


#: the f-divergences ``torchrl_gofar.divergences`` registers (names and aliases), so that a
#: misspelled name is refused before torch loads; ``tests/test_divergences.py`` keeps this
#: list equal to the registry's. A user's own divergence comes by import path.
BUILTIN_DIVERGENCES = (
    "chi2",
    "chi2_paper",
    "chi_square",
    "chi_squared",
    "hellinger",
    "jensen_shannon",
    "js",
    "kl",
    "kl_public",
    "kl_unstable",
    "kullback_leibler",
    "neyman",
    "neyman_chi2",
    "pearson",
    "pearson_chi2",
    "reverse_kl",
    "reverse_kullback_leibler",
    "rkl",
    "squared_hellinger",
)


def _divergence(value: Any) -> str | None:
    # the spelling only; whether the name is registered (a Python caller may have
    # registered its own) or the path names an FDivergence is resolve_config's check
    if value is None or (isinstance(value, str) and _DIVERGENCE.match(value.strip())):
        return None
    return "must be a registered f-divergence name or an import path 'package.module:ClassName'"


def _builtin_divergence(value: Any) -> str | None:
    # on the command line a name can only be a built-in one (nothing has registered yours)
    if value is None or ":" in str(value) or str(value).strip().lower() in BUILTIN_DIVERGENCES:
        return None
    return (
        f"is not a built-in f-divergence (choose from {list(BUILTIN_DIVERGENCES)}; your own "
        "by import path 'package.module:ClassName')"
    )


_DEVICE = re.compile(r"^(cpu|cuda|mps|xpu|meta|hpu|npu|xla|privateuseone)(:\d+)?$")


def _device(value: Any) -> str | None:
    # the spelling only; whether this machine has it is resolve_config's check (torch)
    if isinstance(value, str) and _DEVICE.match(value.strip()):
        return None
    return "must be a torch device such as 'cpu', 'cuda' or 'cuda:1'"


def _seeds(value: Any) -> str | None:
    if value is None:
        return None
    ok = isinstance(value, (list, tuple)) and len(value) > 0
    ok = ok and all(isinstance(x, int) and not isinstance(x, bool) and x >= 0 for x in value)
    if not ok or len(set(value)) != len(value):
        return "must be a list of distinct integers >= 0"
    return None


_LR = Number(0.0, open_lo=True, text="must be a positive finite number")
_NON_NEGATIVE = Number(0.0)
_POSITIVE = Number(0.0, open_lo=True)
_UNIT_OPEN = Number(0.0, 1.0, open_lo=True, open_hi=True)

#: every hyper-parameter a method may have; ``lr_*`` keys share one rule
ALGORITHM_RULES: dict[str, Callable[[Any], str | None]] = {
    "gamma": _UNIT_OPEN,
    "lr_*": _LR,
    "tau": Number(0.0, 1.0, open_lo=True),
    "target_update_every": Integer(1),
    "relabel_ratio": Number(0.0, 1.0, nullable=True),
    "hidden": _widths,
    "discriminator_hidden": _widths,
    "gradient_penalty": _NON_NEGATIVE,
    "action_l2": _NON_NEGATIVE,
    "conservative_coeff": _NON_NEGATIVE,
    "min_q_weight": _NON_NEGATIVE,
    "temperature": _POSITIVE,
    "dual_scale": _POSITIVE,
    "expectile": _UNIT_OPEN,
    "num_random_actions": Integer(1),
    "max_weight": _max_weight,
    "divergence": _divergence,
    "delay_value": _flag,
    # null: the public code's (on); "paper": G.1's (off on Push / PickAndPlace / Slide)
    "goal_chaining": Choice((True, False, None, "paper")),
    "chain_target": Choice(("public", "next_q", "td")),
    "probabilistic": _flag,
    "discriminator_normalized": _flag,
    "init": Choice(("xavier", "default")),
    "actor_action_reduction": Choice(("sum", "mean")),
    "discriminator_activation": Choice(("relu", "tanh")),
    "goal_statistics": Choice(("all", "desired")),
    # "running": statistics from every sampled, relabelled batch (the public code's)
    "normalizer": Choice(("dataset", "running")),
    "discriminator_schedule": Choice(("interleaved", "cycle")),
    "advantage": Choice(("policy", "data")),
    "variant": Choice(GOFAR_VARIANT_NAMES),
}

#: the recipe's keys other than the algorithm section (dotted names)
CONFIG_RULES: dict[str, Callable[[Any], str | None]] = {
    "seed": Integer(0),
    "seeds": _seeds,
    "updates": Integer(1),
    "batch_size": Integer(1),
    "num_threads": Integer(1, nullable=True),
    "eval.every": Integer(1),
    "eval.episodes": Integer(1),
    "eval.final_episodes": Integer(1),
    "eval.num_envs": Integer(1),
    "eval.seed": Integer(0),
    "checkpoint.every": Integer(1),
    "log.every": Integer(1),
    "log.backend": Choice(("csv", "tensorboard", "wandb", "none")),
    "dataset.transitions": Integer(1),
    "dataset.seed": Integer(0),
    "dataset.workers": Integer(0, nullable=True),
    "dataset.verify": _flag,
    "device": _device,
    "precision": Choice(PRECISIONS),
    # a loss, parameter or optimiser moment beyond it stops the run (null: non-finite only)
    "divergence_bound": Number(0.0, open_lo=True, nullable=True),
    # every learning rate of the method, over the run's ``updates``
    "lr_schedule": Choice(("constant", "cosine", "linear")),
    "resume": _flag,
    "progress": _flag,
    "compile": _flag,
    "label": _label,
}


def rule_for(rules: Mapping[str, Callable], key: str) -> Callable[[Any], str | None] | None:
    """The rule of ``key`` (``lr_actor`` falls under ``lr_*``); ``None`` if unconstrained."""
    if key in rules:
        return rules[key]
    return rules.get(key.split("_")[0] + "_*") if "_" in key else None


def _get(config: Mapping, dotted: str) -> tuple[bool, Any]:
    node: Any = config
    for part in dotted.split("."):
        if not isinstance(node, Mapping) or part not in node:
            return False, None
        node = node[part]
    return True, node


def check(
    config: Mapping[str, Any],
    rules: Mapping[str, Callable],
    prefix: str = "",
    error: type[Exception] = ValueError,
) -> None:
    """Raise ``error("<prefix><key> <what is wrong>, got <value>.")`` for the first bad key.

    Only keys present in ``config`` are checked; ``lr_*`` style patterns apply
    to every key they match.
    """
    keys = [k for k in rules if not k.endswith("_*")]
    keys += [k for k in config if k not in rules and rule_for(rules, k) is not None]
    for key in keys:
        present, value = _get(config, key)
        if not present:
            continue
        problem = rule_for(rules, key)(value)
        if problem:
            raise error(f"{prefix}{key} {problem}, got {value!r}.")


def restorable_dataset(path: Path) -> bool:
    """Whether a save killed between its two renames left ``path``'s copies beside it
    (``.<name>.old-*`` / ``.<name>.partial-*``): the load restores them, and says so."""
    return any(path.parent.glob(f".{path.name}.old-*")) or any(
        path.parent.glob(f".{path.name}.partial-*")
    )


def _path_problem(key: str, value: Any, *, directory: bool) -> str | None:
    """Why ``value`` cannot be the path ``key`` names (``None``: it can)."""
    if not isinstance(value, str) or not value.strip():
        return f"{key} must be a path, got {value!r}."
    path = Path(value).expanduser()
    if not directory:  # must exist: the dataset
        if not path.exists() and not restorable_dataset(path):
            return (
                f"dataset.path {str(path)!r} does not exist (collect one with "
                "recipes/collect.py, or leave dataset.path unset to let the recipe collect "
                "and cache one)."
            )
        return None
    for node in (path, *path.parents):  # the run directory, or what will hold it
        if node.exists():
            if not node.is_dir():
                where = "is" if node == path else f"is under {str(node)!r}, which is"
                return f"{key}={value!r} {where} a file, not a directory; choose another {key}."
            return None
    return None


def check_recipe_config(config: Mapping[str, Any], error: type[Exception] = ConfigError) -> None:
    """Check a composed recipe config (``recipes/train.py``'s) without importing torch.

    The algorithm section against its method's keys (``configs/algorithm/<name>.yaml``)
    and :data:`ALGORITHM_RULES` (``None`` means the default, as in
    :func:`~torchrl_gofar.training.resolve_params`), the other keys against
    :data:`CONFIG_RULES`, ``dataset.path`` exists, and ``run_dir`` is (or will be) a
    directory. Raises ``error`` (:class:`ConfigError`) naming the key.

    Examples:
        >>> from torchrl_gofar.training.defaults import recipe_defaults
        >>> cfg = recipe_defaults()
        >>> cfg["run_dir"], cfg["batch_size"] = "runs/x", 0
        >>> check_recipe_config(cfg)
        Traceback (most recent call last):
        ...
        torchrl_gofar.training.config.ConfigError: batch_size must be an integer >= 1, got 0.
    """
    algo = config.get("algorithm")
    algo = dict(algo) if isinstance(algo, Mapping) else {"name": algo}
    name = algo.pop("name", None)
    if not isinstance(name, str) or not (CONFIG_DIR / "algorithm" / f"{name}.yaml").is_file():
        known = sorted(p.stem for p in (CONFIG_DIR / "algorithm").glob("*.yaml"))
        raise error(f"Unknown algorithm {name!r}; choose from {known}.")
    accepted = algorithm_defaults(name)
    unknown = sorted(set(algo) - set(accepted))
    if unknown:
        raise error(f"Unknown {name} option(s) {unknown}; {name} accepts {sorted(accepted)}.")
    check({k: v for k, v in algo.items() if v is not None}, ALGORITHM_RULES, f"{name}.", error)
    problem = _builtin_divergence(algo.get("divergence"))
    if problem:
        raise error(f"{name}.divergence {problem}, got {algo['divergence']!r}.")
    check(config, CONFIG_RULES, error=error)
    dataset = config.get("dataset") or {}
    problems = []
    if isinstance(dataset, Mapping) and dataset.get("path") is not None:
        problems.append(_path_problem("dataset.path", dataset["path"], directory=False))
    if config.get("run_dir") is not None:
        problems.append(_path_problem("run_dir", config["run_dir"], directory=True))
    for problem in problems:
        if problem:
            raise error(problem)
    if isinstance(dataset, Mapping) and dataset.get("path") is not None:
        _check_batch_against_metadata(config, Path(dataset["path"]).expanduser(), error)


def _check_batch_against_metadata(config: Mapping, path: Path, error: type[Exception]) -> None:
    """``batch_size`` no larger than the dataset, from its ``metadata.json`` (plain JSON)."""
    import json

    try:
        meta = json.loads((path / "metadata.json").read_text())
        rows, task = meta.get("num_transitions"), meta.get("task")
    except (OSError, ValueError, RecursionError, AttributeError):
        return  # the dataset's own load says what is wrong with it
    wanted = (
        (config.get("task") or {}).get("name") if isinstance(config.get("task"), Mapping) else None
    )
    if task != wanted:
        return  # a dataset of another task: the load's task check names that first
    batch = config.get("batch_size")
    if isinstance(rows, int) and isinstance(batch, int) and batch > rows:
        raise error(f"batch_size={batch} exceeds the dataset's {rows} transitions.")
