"""torchrl-gofar: offline goal-conditioned RL (GoFAR and baselines) for TorchRL."""

from torchrl_gofar.divergences import (
    FDivergence,
    available_divergences,
    get_divergence,
    register_divergence,
)

__version__ = "0.1.0"

__all__ = [
    "FDivergence",
    "available_divergences",
    "get_divergence",
    "register_divergence",
    "__version__",
]
