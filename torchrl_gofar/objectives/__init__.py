"""TorchRL losses for offline goal-conditioned RL."""

from torchrl_gofar.objectives.discriminator import (
    GoalDiscriminatorLoss,
    GoalDiscriminatorReward,
    make_goal_discriminator,
)
from torchrl_gofar.objectives.gofar import GoFARLoss

__all__ = [
    "GoFARLoss",
    "GoalDiscriminatorLoss",
    "GoalDiscriminatorReward",
    "make_goal_discriminator",
]
