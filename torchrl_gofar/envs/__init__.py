"""Goal-conditioned MuJoCo tasks behind one TorchRL interface.

``make_env(name, num_envs=..., seed=..., device=...)`` builds any registered
task; ``get_task(name)`` gives its sizes and its vectorised ``reward_fn`` /
``success_fn``. Importing this package registers every backend's tasks; the
simulators themselves are imported only when an env is built.
"""

# imported for their side effect: each task module registers its tasks (and
# fetch_variants its name resolver) in the registry, which imports none of them
from torchrl_gofar.envs import (  # noqa: F401
    dclaw,
    dm_control_tasks,
    fetch_variants,
    gym_robotics,
    ogbench_tasks,
    point_mass,
)
from torchrl_gofar.envs.common import SuccessInfoReader, check_goal_env, threshold_goal_fns
from torchrl_gofar.envs.registry import (
    GoalTask,
    available_tasks,
    get_task,
    make_env,
    register_task,
    unregister_task,
)

__all__ = [
    "GoalTask",
    "SuccessInfoReader",
    "available_tasks",
    "check_goal_env",
    "get_task",
    "make_env",
    "register_task",
    "threshold_goal_fns",
    "unregister_task",
]
