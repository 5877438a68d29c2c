"""Tabular GoFAR (appendix D): closed-form chi^2 solution, numeric duals, gridworld.

Modules:

* :mod:`~torchrl_gofar.tabular.closed_form`: eq. 51-53 (chi^2, paper form);
* :mod:`~torchrl_gofar.tabular.dual`: the same dual for any f-divergence,
  minimised with L-BFGS (exact ``x >= 0`` chi^2, KL, ...);
* :mod:`~torchrl_gofar.tabular.mdp`: empirical MDPs, goal augmentation,
  occupancies and Bellman-flow checks;
* :mod:`~torchrl_gofar.tabular.gridworld`: a goal-reaching gridworld and the
  end-to-end example of ``docs/tabular.md``.
"""

from torchrl_gofar.tabular.closed_form import ClosedFormSolution, gofar_closed_form
from torchrl_gofar.tabular.dual import (
    DualSolution,
    GoFARConvergenceWarning,
    gofar_tabular_dual,
    tabular_dual_objective,
)
from torchrl_gofar.tabular.gridworld import (
    GridWorld,
    GridWorldExampleResult,
    PolicyEvaluation,
    Rollout,
    TransitionData,
    solve_gridworld_example,
)
from torchrl_gofar.tabular.mdp import (
    EmpiricalMDP,
    GoalAugmentedMDP,
    augmented_index,
    bellman_flow_residual,
    empirical_mdp,
    goal_augment,
    occupancy,
    policy_from_occupancy,
    split_augmented_index,
)

__all__ = [
    "ClosedFormSolution",
    "DualSolution",
    "EmpiricalMDP",
    "GoFARConvergenceWarning",
    "GoalAugmentedMDP",
    "GridWorld",
    "GridWorldExampleResult",
    "PolicyEvaluation",
    "Rollout",
    "TransitionData",
    "augmented_index",
    "bellman_flow_residual",
    "empirical_mdp",
    "goal_augment",
    "gofar_closed_form",
    "gofar_tabular_dual",
    "occupancy",
    "policy_from_occupancy",
    "solve_gridworld_example",
    "split_augmented_index",
    "tabular_dual_objective",
]
