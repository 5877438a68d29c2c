"""GoFAR as a goal planner (appendix G.4): a subgoal planner and a hierarchical policy.

* :func:`train_planner` trains GoFAR (Binary) on a dataset's achieved-goal
  sequences (:func:`~torchrl_gofar.data.goal_space.goal_space_view`) and
  returns a :class:`GoalPlanner`;
* :class:`HierarchicalPolicy` runs any goal-conditioned low-level policy on
  the planner's subgoals.

See ``docs/planning.md``.
"""

from torchrl_gofar.planning.hierarchical import HierarchicalPolicy
from torchrl_gofar.planning.planner import (
    PLANNER_DEFAULTS,
    GoalPlanner,
    plan_quality,
    train_planner,
)

__all__ = ["PLANNER_DEFAULTS", "GoalPlanner", "HierarchicalPolicy", "plan_quality", "train_planner"]
