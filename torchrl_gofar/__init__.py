"""torchrl-gofar: offline goal-conditioned RL (GoFAR and baselines) for TorchRL."""

from __future__ import annotations

from typing import TYPE_CHECKING

from torchrl_gofar._lazy import lazy_exports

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


__getattr__, __dir__ = lazy_exports(__name__, _LAZY, __all__)
