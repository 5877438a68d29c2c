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

# baselines: ActionableModel, DDPG+HER, IQL / CQL (appended)
from torchrl_gofar.objectives.actionable_model import ActionableModelLoss  # noqa: E402
from torchrl_gofar.objectives.ddpg_her import (  # noqa: E402
    DDPG_HER_RELABEL_RATIO,
    make_ddpg_her_loss,
)
from torchrl_gofar.objectives.offline_torchrl import make_cql_loss, make_iql_loss  # noqa: E402

__all__ += [
    "ActionableModelLoss",
    "DDPG_HER_RELABEL_RATIO",
    "make_cql_loss",
    "make_ddpg_her_loss",
    "make_iql_loss",
]

# GCSL / WGCSL baselines and GoFAR variants
from torchrl_gofar.objectives.gcsl import GCSLLoss  # noqa: E402
from torchrl_gofar.objectives.variants import (  # noqa: E402
    GOFAR_VARIANTS,
    gofar_variant,
    make_gofar_variant_loss,
)
from torchrl_gofar.objectives.wgcsl import WGCSLLoss  # noqa: E402

__all__ += ["GCSLLoss", "WGCSLLoss", "GOFAR_VARIANTS", "gofar_variant", "make_gofar_variant_loss"]

# K stacked parameter sets of any loss (ensembles over seeds or critics)
from torchrl_gofar.objectives.stacked import StackedLoss  # noqa: E402

__all__ += ["StackedLoss"]
