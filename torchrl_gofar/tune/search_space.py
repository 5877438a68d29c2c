"""The search space of a Ray Tune sweep: ``--search KEY=KIND:VALUES`` parsing, dotted config keys,
and the metrics a sweep ranks by.

:func:`parse_search_space` turns the command line's ``--search`` items into
Tune domains (``ray.tune`` is imported when it is called, not before);
:func:`set_config_key` sets one sampled value in a trial's config;
:func:`success_score` is the default ranking metric (see
:mod:`torchrl_gofar.tune.sweep`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from torchrl_gofar.training.config import ConfigError

__all__ = [
    "METRIC_MODES",
    "SEARCH_KINDS",
    "parse_search_space",
    "set_config_key",
    "success_score",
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

#: config keys only the sweep sets
_SWEEP_KEYS = ("algorithm", "algorithm.name", "task", "task.name", "seed", "seeds", "run_dir")


def success_score(metrics: Mapping[str, float]) -> float:
    """Success rate, ties broken by the final distance (``success_rate - final_distance / 1000``:
    see :mod:`torchrl_gofar.tune.sweep`).

    >>> success_score({"success_rate": 0.5, "final_distance": 0.02})
    0.49998
    """
    return float(metrics["success_rate"]) - float(metrics["final_distance"]) / 1000.0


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
