"""Online DDPG + HER: train goal-conditioned experts where no scripted one exists.

The paper's mixtures (appendix G.3) need expert episodes for FetchSlide and
HandReach, for which no scripted controller is known. This package trains them
online with DDPG (Lillicrap et al., 2016) and hindsight experience replay
(HER, Andrychowicz et al., 2017), built from TorchRL pieces:

* :mod:`~torchrl_gofar.online.episode_buffer`: :class:`EpisodeReplayBuffer`,
  whole episodes in the :class:`~torchrl_gofar.data.EpisodicDataset` layout
  with :class:`~torchrl_gofar.data.HindsightRelabel` at sample time;
* :mod:`~torchrl_gofar.online.learner`: normaliser, actor and critic,
  :class:`HERDDPGLoss` (TorchRL's ``DDPGLoss`` with the target clamp of
  :func:`return_bounds` and HER's action penalty), ``SoftUpdate`` and Adam;
* :mod:`~torchrl_gofar.online.policy`: :class:`HERExploration` and the
  ``normaliser -> actor`` policy;
* :mod:`~torchrl_gofar.online.collector`: the exploration rollouts,
  :class:`GymGoalCollector` (the gymnasium envs stepped directly, one batched
  policy call per step) or :class:`TorchRLCollector` (``env.rollout``);
* :mod:`~torchrl_gofar.online.checkpoint`: checkpoints, :func:`load_her_policy`
  and :class:`HERPolicyFactory`, and the resumable training state;
* :mod:`~torchrl_gofar.online.config`: :class:`DDPGHERSettings`, the loop's
  settings;
* :mod:`~torchrl_gofar.online.loop`: :func:`train_ddpg_her`, the loop.

The loss itself, :class:`~torchrl_gofar.objectives.ddpg_her.HERDDPGLoss`,
lives with the other losses. See ``docs/online_her.md``.
"""

from torchrl_gofar.online.checkpoint import (
    CHECKPOINT_FORMAT,
    CHECKPOINT_VERSION,
    HERPolicyFactory,
    best_checkpoint_path,
    load_her_checkpoint,
    load_her_policy,
    load_her_state,
    save_her_checkpoint,
    state_checkpoint_path,
)
from torchrl_gofar.online.collector import GymGoalCollector, TorchRLCollector
from torchrl_gofar.online.config import DDPGHERSettings
from torchrl_gofar.online.episode_buffer import EpisodeReplayBuffer
from torchrl_gofar.online.learner import HERLearner, return_bounds
from torchrl_gofar.online.loop import train_ddpg_her, train_from_settings
from torchrl_gofar.online.policy import HERExploration, make_her_policy

__all__ = [
    "CHECKPOINT_FORMAT",
    "CHECKPOINT_VERSION",
    "DDPGHERSettings",
    "EpisodeReplayBuffer",
    "GymGoalCollector",
    "HERExploration",
    "HERLearner",
    "HERPolicyFactory",
    "TorchRLCollector",
    "best_checkpoint_path",
    "load_her_checkpoint",
    "load_her_policy",
    "load_her_state",
    "make_her_policy",
    "return_bounds",
    "save_her_checkpoint",
    "state_checkpoint_path",
    "train_ddpg_her",
    "train_from_settings",
]
