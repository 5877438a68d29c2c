"""Training recipes as a library: algorithms behind one interface, the offline loop, reports.

``recipes/train.py`` (Hydra) is a thin front end over :func:`train`; see
``docs/recipes.md``.
"""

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
