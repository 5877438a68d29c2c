"""Online DDPG + HER (former module): re-exports :mod:`torchrl_gofar.online`.

The trainer now lives in the :mod:`torchrl_gofar.online` package, split into
:mod:`~torchrl_gofar.online.episode_buffer` (:class:`EpisodeReplayBuffer`),
:mod:`~torchrl_gofar.online.learner` (networks, :class:`HERDDPGLoss`,
:func:`return_bounds`), :mod:`~torchrl_gofar.online.policy`
(:class:`HERExploration`), :mod:`~torchrl_gofar.online.checkpoint`
(:func:`save_her_checkpoint`, :func:`load_her_policy`,
:class:`HERPolicyFactory`), :mod:`~torchrl_gofar.online.config` (the loop's
settings) and :mod:`~torchrl_gofar.online.loop` (:func:`train_ddpg_her`).
Every name importable from this module before the split still is, so
existing imports, pickled :class:`HERPolicyFactory` objects and checkpoints
(whose format name stays ``"torchrl_gofar.online_her"``) keep working.
See ``docs/online_her.md``.
"""

from __future__ import annotations

# the names the former module defined, constants and private helpers included
# (``X as X``: re-exported)
from torchrl_gofar.networks import (
    GoalConditionedActor,
    GoalConditionedCritic,
    GoalNormalizer,
    make_goal_actor_critic,
)
from torchrl_gofar.objectives.ddpg_her import ClampedTD0Estimator, HERDDPGLoss
from torchrl_gofar.online.checkpoint import (
    CHECKPOINT_FORMAT,
    HERPolicyFactory,
    load_her_checkpoint,
    load_her_policy,
    save_her_checkpoint,
)
from torchrl_gofar.online.checkpoint import CHECKPOINT_VERSION as CHECKPOINT_VERSION
from torchrl_gofar.online.checkpoint import _build_from_config as _build_from_config
from torchrl_gofar.online.checkpoint import _version as _version
from torchrl_gofar.online.episode_buffer import _FLAG_KEYS as _FLAG_KEYS
from torchrl_gofar.online.episode_buffer import _FLOAT_KEYS as _FLOAT_KEYS
from torchrl_gofar.online.episode_buffer import EpisodeReplayBuffer
from torchrl_gofar.online.learner import return_bounds
from torchrl_gofar.online.loop import _episodes_success as _episodes_success
from torchrl_gofar.online.loop import train_ddpg_her
from torchrl_gofar.online.policy import ACTION_KEY as ACTION_KEY
from torchrl_gofar.online.policy import GOAL_NORM_KEY as GOAL_NORM_KEY
from torchrl_gofar.online.policy import OBS_NORM_KEY as OBS_NORM_KEY
from torchrl_gofar.online.policy import VALUE_KEY as VALUE_KEY
from torchrl_gofar.online.policy import HERExploration, make_her_policy

__all__ = [
    "CHECKPOINT_FORMAT",
    "ClampedTD0Estimator",
    "EpisodeReplayBuffer",
    "GoalConditionedActor",
    "GoalConditionedCritic",
    "GoalNormalizer",
    "HERDDPGLoss",
    "HERExploration",
    "HERPolicyFactory",
    "load_her_checkpoint",
    "load_her_policy",
    "make_goal_actor_critic",
    "return_bounds",
    "save_her_checkpoint",
    "train_ddpg_her",
]

_policy = make_her_policy  # the former private name
