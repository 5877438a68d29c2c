"""The scripted experts defined beside their envs, registered as the tasks' experts.

D'ClawTurn's (:class:`~torchrl_gofar.envs.dclaw.DClawScriptedPolicy`) and the
dm-control reacher's (:func:`~torchrl_gofar.envs.dm_control_tasks.reacher_scripted_action`)
controllers live in their env modules, a layer below ``data``: they are part
of each env's definition and check it (``measure_success``). An env module may
not import ``data`` (upward), so it does not register its expert itself; this
module imports the envs (downward) and registers them in
:data:`~torchrl_gofar.data.experts.base.SCRIPTED_EXPERTS`. The env modules
import no simulator at import time.
"""

from __future__ import annotations

from torchrl_gofar.data.experts.base import ActionFunctionPolicy, register_expert
from torchrl_gofar.envs.dclaw import DClawScriptedPolicy
from torchrl_gofar.envs.dm_control_tasks import reacher_scripted_action

__all__: list[str] = []


def _dclaw_turn_expert(noise: float, seed: int | None) -> DClawScriptedPolicy:
    return DClawScriptedPolicy(noise_std=noise, seed=seed if noise else None)


def _reacher_expert(noise: float, seed: int | None) -> ActionFunctionPolicy:
    if noise:
        raise ValueError("the DMCReacher scripted expert takes no action noise")
    return ActionFunctionPolicy(reacher_scripted_action)


register_expert("DClawTurn", _dclaw_turn_expert)
register_expert("DMCReacher", _reacher_expert)
