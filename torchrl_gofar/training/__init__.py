"""Training recipes as a library: algorithms behind one interface, the offline loop, reports.

``recipes/train.py`` (Hydra) is a thin front end over :func:`train`; see
``docs/recipes.md``. The names below are imported on first use, so that
``torchrl_gofar.training.schema`` and ``torchrl_gofar.training.defaults`` (what
the recipe checks a config with before anything heavy loads) import without torch.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from torchrl_gofar._lazy import lazy_exports

if TYPE_CHECKING:
    from torchrl_gofar.training.algorithms import (
        ALGORITHMS,
        AlgorithmSpec,
        OfflineAlgorithm,
        available_algorithms,
        build_algorithm,
        display_name,
        relabel_options,
        resolve_params,
    )
    from torchrl_gofar.training.config import (
        DATASET_COMPOSITIONS,
        DEFAULT_CONFIG,
        ConfigError,
        resolve_config,
    )
    from torchrl_gofar.training.datasets import collect_composition, prepare_dataset
    from torchrl_gofar.training.stacked import train_stacked
    from torchrl_gofar.training.trainer import (
        EVAL_COLUMNS,
        RunDiverged,
        RunError,
        Trainer,
        load_trained,
        train,
    )
    from torchrl_gofar.training.update_step import UpdateStep

#: each public name and the submodule that defines it
_WHERE = {
    **dict.fromkeys(
        (
            "ALGORITHMS",
            "AlgorithmSpec",
            "OfflineAlgorithm",
            "available_algorithms",
            "build_algorithm",
            "display_name",
            "relabel_options",
            "resolve_params",
        ),
        "algorithms",
    ),
    **dict.fromkeys(
        ("DATASET_COMPOSITIONS", "DEFAULT_CONFIG", "ConfigError", "resolve_config"), "config"
    ),
    **dict.fromkeys(("collect_composition", "prepare_dataset"), "datasets"),
    "train_stacked": "stacked",
    "UpdateStep": "update_step",
    **dict.fromkeys(
        ("EVAL_COLUMNS", "RunDiverged", "RunError", "Trainer", "load_trained", "train"),
        "trainer",
    ),
}

__all__ = [
    "ALGORITHMS",
    "AlgorithmSpec",
    "ConfigError",
    "DATASET_COMPOSITIONS",
    "DEFAULT_CONFIG",
    "EVAL_COLUMNS",
    "OfflineAlgorithm",
    "RunDiverged",
    "RunError",
    "Trainer",
    "UpdateStep",
    "available_algorithms",
    "build_algorithm",
    "collect_composition",
    "display_name",
    "load_trained",
    "prepare_dataset",
    "relabel_options",
    "resolve_config",
    "resolve_params",
    "train",
    "train_stacked",
]


__getattr__, __dir__ = lazy_exports(__name__, _WHERE, __all__)
