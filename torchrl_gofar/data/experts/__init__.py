"""Scripted expert policies, one module per expert, over a base that imports none of them.

:mod:`~torchrl_gofar.data.experts.base` holds the :class:`_Expert` base, the
random policy and the registry (:data:`SCRIPTED_EXPERTS`, filled by
:func:`register_expert`, read by :func:`scripted_expert`); each expert module
registers its experts when imported: :mod:`.fetch` (FetchReach, FetchPush,
FetchPickAndPlace), :mod:`.fetch_slide` (a calibrated strike),
:mod:`.hand_reach` (inverse kinematics on a private MuJoCo model) and
:mod:`.env_experts` (D'ClawTurn and the dm-control reacher, whose controllers
live beside their envs). Importing this package imports them all.
"""

from torchrl_gofar.data.experts import fetch, fetch_slide, hand_reach

# isort: split
# registered after the package's own experts (the order of EXPERT_TASKS)
from torchrl_gofar.data.experts import env_experts
from torchrl_gofar.data.experts.base import SCRIPTED_EXPERTS

#: every task with a built-in scripted expert, in the order registered above
EXPERT_TASKS = tuple(SCRIPTED_EXPERTS)

__all__ = ["EXPERT_TASKS", "env_experts", "fetch", "fetch_slide", "hand_reach"]
