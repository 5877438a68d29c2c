"""A TorchRL policy composing a goal planner with any goal-conditioned low-level policy (G.4).

At the first step of an episode :class:`HierarchicalPolicy` asks the planner
for ``n`` subgoals ``g_1 .. g_n`` from the current achieved goal towards the
episode's goal, feeding each new subgoal back (G.4). Step ``t`` of the episode
then runs the low-level policy with ``desired_goal`` replaced by subgoal
``g_{i}``, ``i = t // steps_per_subgoal + 1``; after the ``n``-th subgoal's
stretch, by the episode's own goal. As in the paper, subgoals are not
re-planned during execution; ``replan_every=m`` (an extension, off by default)
plans a fresh sequence from the current achieved goal every ``m`` steps.

The plan is part of the rollout's data, not hidden state in the module: the
policy writes ``("hierarchy", "subgoals")`` ``[*batch, n, goal_dim]``,
``("hierarchy", "step")`` (steps since the plan was made),
``("hierarchy", "index")`` / ``("hierarchy", "held")`` (the current subgoal
and how long it has been held) and ``("hierarchy", "final_goal")``, which TorchRL's rollouts carry to the next
step, plus ``"subgoal"`` (the goal the low level saw at this step). A new plan
is made where these entries are absent (the first step after a reset), where
``is_init`` is True (add TorchRL's ``InitTracker`` to an env that resets
mid-rollout) or where the episode's goal differs from the one planned for.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import Tensor

from torchrl_gofar.planning.planner import GoalPlanner

__all__ = ["HierarchicalPolicy"]

_STATE = "hierarchy"


class HierarchicalPolicy(TensorDictModuleBase):
    """``pi_low(a | s, g_t)`` with ``g_t`` from a :class:`GoalPlanner`'s subgoal sequence.

    Args:
        planner: the high-level planner.
        low_level: a TorchRL policy reading ``goal_key`` (and whatever else it
            reads, e.g. ``observation``) and writing ``action``.
        num_subgoals: subgoals per plan (``n``).
        steps_per_subgoal: env steps each subgoal is held for; defaults to
            the planner's ``k`` (the spacing of its training data).
        replan_every: ``None`` (default, the paper): never re-plan during an
            episode; ``m``: a new plan from the current achieved goal every
            ``m`` steps.
        max_step: cap on the distance between consecutive subgoals (an
            extension, ``None`` by default; see :meth:`GoalPlanner.next_subgoal`).
        advance: when the next subgoal takes over. ``"time"`` (default, G.4):
            every ``steps_per_subgoal`` steps, whatever happened. ``"reached"``
            (an extension): once the achieved goal is within
            ``reach_threshold`` of the current subgoal, or after ``max_hold``
            steps on it (``None``: no limit), for low levels that need a
            variable time per subgoal (e.g. to get behind an object first).
        goal_key, achieved_goal_key: the env's goal entries.
        action_key: the entries of the low level's output copied back.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_gofar.planning import GoalPlanner, HierarchicalPolicy
        >>> def seek(td):  # a low level that heads straight for its goal
        ...     td["action"] = (td["desired_goal"] - td["observation"]).clamp(-1, 1)
        ...     return td
        >>> planner = GoalPlanner.build(goal_dim=2, k=5, scale=0.25, hidden=[8])
        >>> policy = HierarchicalPolicy(planner, seek, num_subgoals=4)
        >>> td = TensorDict({"observation": torch.zeros(3, 2), "achieved_goal": torch.zeros(3, 2),
        ...                  "desired_goal": torch.ones(3, 2)}, [3])
        >>> td = policy(td)
        >>> td["hierarchy", "subgoals"].shape, td["hierarchy", "step"].flatten().tolist()
        (torch.Size([3, 4, 2]), [1, 1, 1])
        >>> bool(torch.equal(td["subgoal"], td["hierarchy", "subgoals"][:, 0]))
        True
    """

    def __init__(
        self,
        planner: GoalPlanner,
        low_level,
        *,
        num_subgoals: int,
        steps_per_subgoal: int | None = None,
        replan_every: int | None = None,
        max_step: float | None = None,
        advance: str = "time",
        reach_threshold: float = 0.05,
        max_hold: int | None = None,
        goal_key: str = "desired_goal",
        achieved_goal_key: str = "achieved_goal",
        action_key: str = "action",
    ) -> None:
        super().__init__()
        if isinstance(num_subgoals, bool) or not isinstance(num_subgoals, int) or num_subgoals < 1:
            raise ValueError(f"num_subgoals must be a positive integer, got {num_subgoals!r}.")
        steps = planner.k if steps_per_subgoal is None else steps_per_subgoal
        if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
            raise ValueError(f"steps_per_subgoal must be a positive integer, got {steps!r}.")
        if replan_every is not None and (not isinstance(replan_every, int) or replan_every < 1):
            raise ValueError(
                f"replan_every must be None or a positive integer, got {replan_every!r}."
            )
        self.planner = planner
        self.low_level = low_level
        self.num_subgoals = num_subgoals
        self.steps_per_subgoal = steps
        self.replan_every = replan_every
        if max_step is not None and not max_step > 0:
            raise ValueError(f"max_step must be None or positive, got {max_step!r}.")
        self.max_step = max_step
        if advance not in ("time", "reached"):
            raise ValueError(f"advance must be 'time' or 'reached', got {advance!r}.")
        if not reach_threshold > 0:
            raise ValueError(f"reach_threshold must be positive, got {reach_threshold!r}.")
        if max_hold is not None and (not isinstance(max_hold, int) or max_hold < 1):
            raise ValueError(f"max_hold must be None or a positive integer, got {max_hold!r}.")
        self.advance, self.reach_threshold, self.max_hold = (
            advance,
            float(reach_threshold),
            max_hold,
        )
        self.goal_key = goal_key
        self.achieved_goal_key = achieved_goal_key
        self.action_key = action_key
        # a plain callable (no in_keys) gets every entry but the plan
        self._low_in_keys = getattr(low_level, "in_keys", None)
        low_in = list(self._low_in_keys or [])
        self.in_keys = list(dict.fromkeys([*low_in, goal_key, achieved_goal_key]))
        self.out_keys = [
            action_key,
            "subgoal",
            (_STATE, "subgoals"),
            (_STATE, "step"),
            (_STATE, "index"),
            (_STATE, "held"),
            (_STATE, "final_goal"),
        ]

    def _needs_plan(self, td: TensorDictBase, final: Tensor) -> Tensor | None:
        """Where a new plan is due (``[*batch]`` bool), or None for everywhere."""
        step = td.get((_STATE, "step"), None)
        if step is None:
            return None
        need = (td.get((_STATE, "final_goal")) != final).any(-1)
        init = td.get("is_init", None)
        if init is not None:
            need = need | init.reshape(need.shape)
        if self.replan_every is not None:
            need = need | (step.reshape(need.shape) >= self.replan_every)
        return need

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        final = tensordict.get(self.goal_key)
        achieved = tensordict.get(self.achieved_goal_key)
        need = self._needs_plan(tensordict, final)
        batch = final.shape[:-1]
        if need is None:
            subgoals = self.planner.plan(achieved, final, self.num_subgoals, self.max_step)
            zero = torch.zeros((*batch, 1), dtype=torch.long, device=final.device)
            step, index, held = zero, zero, zero
        else:
            subgoals = tensordict.get((_STATE, "subgoals"))
            step = tensordict.get((_STATE, "step"))
            index = tensordict.get((_STATE, "index"))
            held = tensordict.get((_STATE, "held"))
            if bool(need.any()):  # one host read per step, as env stepping needs anyway
                fresh = self.planner.plan(achieved, final, self.num_subgoals, self.max_step)
                subgoals = torch.where(need[..., None, None], fresh, subgoals)
                keep = ~need[..., None]
                step, index, held = (
                    torch.where(keep, x, torch.zeros_like(x)) for x in (step, index, held)
                )
        # the goal sequence: subgoals 1..n, then the episode's own goal (index n)
        goals = torch.cat([subgoals, final.unsqueeze(-2)], dim=-2)

        def goal_at(i):
            return goals.gather(-2, i[..., None].expand(*batch, 1, final.shape[-1])).squeeze(-2)

        if self.advance == "time":
            move_on = held >= self.steps_per_subgoal
        else:  # "reached": the current subgoal is achieved (or held past its limit)
            gap = torch.linalg.norm(achieved - goal_at(index), dim=-1, keepdim=True)
            move_on = gap < self.reach_threshold
            if self.max_hold is not None:
                move_on = move_on | (held >= self.max_hold)
        move_on = move_on & (index < self.num_subgoals)
        index = index + move_on.long()
        held = torch.where(move_on, torch.zeros_like(held), held)
        current = goal_at(index)
        if self._low_in_keys is None:
            low_td = tensordict.exclude(_STATE, "subgoal").copy()
        else:
            low_td = tensordict.select(*self.in_keys, strict=False).copy()
        low_td.set(self.goal_key, current)
        low_td = self.low_level(low_td)
        tensordict.set(self.action_key, low_td.get(self.action_key))
        tensordict.set("subgoal", current)
        tensordict.set((_STATE, "subgoals"), subgoals)
        tensordict.set((_STATE, "step"), step + 1)
        tensordict.set((_STATE, "index"), index)
        tensordict.set((_STATE, "held"), held + 1)
        tensordict.set((_STATE, "final_goal"), final.clone())
        return tensordict
