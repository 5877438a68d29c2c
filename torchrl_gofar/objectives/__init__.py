"""TorchRL losses for offline goal-conditioned RL.

GoFAR, its variants and its goal discriminator; the baselines ActionableModel,
DDPG+HER, IQL / CQL, GCSL and WGCSL; and :class:`StackedLoss`, K stacked
parameter sets of any loss (ensembles over seeds or critics).
"""

from torchrl_gofar.objectives.actionable_model import ActionableModelLoss
from torchrl_gofar.objectives.ddpg_her import DDPG_HER_RELABEL_RATIO, make_ddpg_her_loss
from torchrl_gofar.objectives.discriminator import (
    GoalDiscriminatorLoss,
    GoalDiscriminatorReward,
    make_goal_discriminator,
)
from torchrl_gofar.objectives.gcsl import GCSLLoss
from torchrl_gofar.objectives.gofar import GoFARLoss
from torchrl_gofar.objectives.offline_torchrl import make_cql_loss, make_iql_loss
from torchrl_gofar.objectives.stacked import StackedLoss
from torchrl_gofar.objectives.variants import (
    GOFAR_VARIANTS,
    gofar_variant,
    make_gofar_variant_loss,
)
from torchrl_gofar.objectives.wgcsl import WGCSLLoss

__all__ = [
    "ActionableModelLoss",
    "DDPG_HER_RELABEL_RATIO",
    "GCSLLoss",
    "GOFAR_VARIANTS",
    "GoFARLoss",
    "GoalDiscriminatorLoss",
    "GoalDiscriminatorReward",
    "StackedLoss",
    "WGCSLLoss",
    "gofar_variant",
    "make_cql_loss",
    "make_ddpg_her_loss",
    "make_gofar_variant_loss",
    "make_goal_discriminator",
    "make_iql_loss",
]
