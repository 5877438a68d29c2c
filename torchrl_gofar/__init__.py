"""torchrl-gofar: offline goal-conditioned RL (GoFAR and baselines) for TorchRL."""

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
