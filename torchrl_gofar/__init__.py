"""torchrl-gofar: offline goal-conditioned RL (GoFAR and baselines) for TorchRL."""

from torchrl_gofar.divergences import (
    FDivergence,
    available_divergences,
    get_divergence,
    register_divergence,
)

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


def __getattr__(name: str):
    # evaluation imports the simulators (gymnasium, MuJoCo): load it on first use only,
    # so that `import torchrl_gofar.objectives` stays light (layers import downward)
    if name in ("evaluate", "EvaluationResult"):
        from torchrl_gofar import evaluation

        return getattr(evaluation, name)
    raise AttributeError(f"module 'torchrl_gofar' has no attribute {name!r}")
