"""TorchRL losses for offline goal-conditioned RL."""

from torchrl_gofar.objectives.gofar import GoFARLoss

__all__ = ["GoFARLoss"]
