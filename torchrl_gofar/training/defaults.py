"""The one source of every default: the YAML files in ``torchrl_gofar/configs/``.

``config.yaml`` holds the training recipe's top-level defaults,
``algorithm/<name>.yaml`` each method's hyper-parameters (with the source of
each value in a comment: table 3, the public code, ...), ``task/<name>.yaml``
each task's recipe settings. The recipe's Hydra front end composes these same
files (``recipes/train.py`` points Hydra at this directory); the library reads
them here (:data:`~torchrl_gofar.training.config.DEFAULT_CONFIG`,
``AlgorithmSpec.defaults``). No value is written twice; :func:`defaults_table`
renders the per-method table in ``docs/recipes.md`` from them.
"""

from __future__ import annotations

import copy
import functools
from pathlib import Path
from typing import Any

import yaml

__all__ = [
    "CONFIG_DIR",
    "algorithm_defaults",
    "algorithm_names",
    "defaults_table",
    "recipe_defaults",
    "task_settings",
]

#: the configuration files shipped with the package
CONFIG_DIR = Path(__file__).resolve().parents[1] / "configs"


@functools.cache
def _read(relative: str) -> Any:
    path = CONFIG_DIR / relative
    try:
        return yaml.safe_load(path.read_text())
    except FileNotFoundError:
        return None


def algorithm_defaults(name: str) -> dict[str, Any]:
    """Every hyper-parameter of method ``name`` with its default (``name`` itself excluded).

    >>> algorithm_defaults("gofar_paper")["lr_actor"], algorithm_defaults("gofar")["lr_actor"]
    (0.0005, 0.001)
    """
    data = _read(f"algorithm/{name}.yaml")
    if data is None:
        raise KeyError(f"no algorithm/{name}.yaml in {CONFIG_DIR}")
    data = copy.deepcopy(data)
    data.pop("name", None)
    return data


def algorithm_names() -> list[str]:
    """The methods that have a defaults file (``algorithm/<name>.yaml``), sorted.

    The method registry (:data:`~torchrl_gofar.training.algorithms.ALGORITHMS`)
    builds exactly these (``tests/test_defaults.py`` checks it).

    >>> algorithm_names()[:3]
    ['am', 'cql', 'ddpg']
    """
    return sorted(p.stem for p in (CONFIG_DIR / "algorithm").glob("*.yaml"))


def recipe_defaults() -> dict[str, Any]:
    """The recipe's top-level defaults, ``algorithm`` / ``task`` as ``{"name": ...}``.

    >>> cfg = recipe_defaults()
    >>> cfg["algorithm"], cfg["task"], cfg["batch_size"]
    ({'name': 'gofar'}, {'name': 'FetchReach'}, 512)
    """
    data = copy.deepcopy(_read("config.yaml"))
    data.pop("hydra", None)  # Hydra's own settings (its output directory)
    # an interpolation Hydra resolves (runs/<task>/<algorithm>/seed<seed>); null asks
    # resolve_config for the same directory (tests/test_training.py checks they agree)
    if "${" in str(data.get("run_dir")):
        data["run_dir"] = None
    choices: dict[str, str] = {}
    for entry in data.pop("defaults", []):
        if isinstance(entry, dict):
            choices.update(entry)
    return {
        "algorithm": {"name": choices["algorithm"]},
        "task": {"name": choices["task"]},
        **data,
    }


def task_settings(name: str) -> dict[str, Any]:
    """A task's recipe settings from ``task/<name>.yaml`` (``{}`` for a task without one).

    >>> task_settings("FetchReach")["composition"], task_settings("FetchPush[goal_radius=0-0.1]")
    ('random', {})
    """
    data = _read(f"task/{name}.yaml") if "/" not in name else None
    data = copy.deepcopy(data or {})
    data.pop("name", None)
    return data


def _cell(value: Any) -> str:
    if value is None:
        return "`null`"
    if isinstance(value, float):
        return f"`{value:g}`"
    if isinstance(value, bool):
        return f"`{str(value).lower()}`"
    return f"`{value}`".replace("|", "\\|")


def defaults_table(names: list[str] | None = None) -> str:
    """A markdown table: one row per hyper-parameter, one column per method.

    ``null`` means the per-task or per-variant default the method's
    docstring names (e.g. the paper's best relabel rate per task).
    """
    names = names or algorithm_names()
    columns = {n: algorithm_defaults(n) for n in names}
    keys: list[str] = []
    for values in columns.values():
        keys += [k for k in values if k not in keys]
    lines = ["| key | " + " | ".join(f"`{n}`" for n in names) + " |"]
    lines.append("|---|" + "---|" * len(names))
    for key in keys:
        cells = [_cell(columns[n][key]) if key in columns[n] else "" for n in names]
        lines.append(f"| `{key}` | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
