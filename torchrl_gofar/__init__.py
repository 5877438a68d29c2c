"""torchrl-gofar: offline goal-conditioned RL (GoFAR and baselines) for TorchRL."""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from torchrl_gofar.divergences import (
        FDivergence,
        available_divergences,
        get_divergence,
        register_divergence,
    )
    from torchrl_gofar.evaluation import EvaluationResult, evaluate

__version__ = "0.1.0"

__all__ = [
    "EvaluationResult",
    "FDivergence",
    "available_divergences",
    "evaluate",
    "get_divergence",
    "register_divergence",
    "__version__",
]

#: where each name lives, imported on first use: ``import torchrl_gofar.training.schema``
#: (the recipe's config check) then loads neither torch nor the simulators
_LAZY = {
    "FDivergence": "divergences",
    "available_divergences": "divergences",
    "get_divergence": "divergences",
    "register_divergence": "divergences",
    "evaluate": "evaluation",
    "EvaluationResult": "evaluation",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(f"torchrl_gofar.{_LAZY[name]}"), name)
    raise AttributeError(f"module 'torchrl_gofar' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
