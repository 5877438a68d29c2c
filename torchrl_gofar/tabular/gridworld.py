"""A small goal-reaching gridworld for the tabular GoFAR example.

States are the free cells of a ``height x width`` grid (row-major order, walls
removed); actions are ``stay, up, down, left, right``. A move into a wall or
off the grid leaves the agent in place. With ``slip > 0`` the chosen action is
replaced, with that probability, by a uniformly random one.

Rewards for the goal-augmented MDP (goal-major flat index ``x = g * S + s``):

* :meth:`GridWorld.binary_reward`: ``R(s; g) = 1[s == g]`` (GoFAR without a
  discriminator);
* :meth:`GridWorld.log_ratio_reward`: the discriminator's optimum
  ``R(s; g) = log p(s; g) / d^O(s; g)``. With the paper's Dirac
  ``p(s; g) = 1[s == g]`` this is ``log 0 = -inf`` at every other state, which
  a tabular solve cannot take, so ``p`` is smoothed:
  ``p(s; g) = (1 - eps) 1[s == g] + eps / S``.

:func:`solve_gridworld_example` runs the whole pipeline: uniform-random
behaviour data, empirical MDP, goal augmentation, closed-form GoFAR, and an
exact evaluation of the greedy GoFAR policy against the behaviour policy.
"""

from __future__ import annotations

import dataclasses
from collections import deque
from collections.abc import Iterable, Sequence
from typing import NamedTuple

import numpy as np

from torchrl_gofar.tabular.closed_form import ClosedFormSolution, gofar_closed_form
from torchrl_gofar.tabular.mdp import (
    GoalAugmentedMDP,
    empirical_mdp,
    goal_augment,
)

__all__ = [
    "GridWorld",
    "TransitionData",
    "Rollout",
    "PolicyEvaluation",
    "GridWorldExampleResult",
    "solve_gridworld_example",
]

#: (d_row, d_col) of each action.
_MOVES = ((0, 0), (-1, 0), (1, 0), (0, -1), (0, 1))


class TransitionData(NamedTuple):
    """Flat transition arrays (int64) from :meth:`GridWorld.sample_dataset`."""

    states: np.ndarray
    actions: np.ndarray
    next_states: np.ndarray
    initial_states: np.ndarray


class Rollout(NamedTuple):
    """One episode from :meth:`GridWorld.rollout`.

    ``steps`` is the first time the goal is occupied (0 if starting on it), or
    ``None`` if it was not reached within ``max_steps``.
    """

    states: np.ndarray
    actions: np.ndarray
    reached: bool
    steps: int | None


class PolicyEvaluation(NamedTuple):
    """Exact success statistics of a goal-conditioned policy (see ``evaluate_policy``).

    Attributes:
        success_rate: mean over evaluated (start, goal) pairs of the probability
            of reaching the goal within ``shortest + slack`` steps.
        success: ``[G, S]`` those probabilities (NaN for pairs not evaluated:
            start == goal or goal unreachable).
        mean_excess_steps: expected steps-to-goal minus the shortest-path
            length, over successful episodes (exact; pairs weighted by their
            success probability). 0 means every success was on a shortest path.
        mean_shortest: mean shortest-path length over the evaluated pairs.
        num_pairs: number of evaluated pairs.
    """

    success_rate: float
    success: np.ndarray
    mean_excess_steps: float
    mean_shortest: float
    num_pairs: int


def _rng(seed: int | np.random.Generator | None) -> np.random.Generator:
    return seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)


class GridWorld:
    """Deterministic (or slippery) goal-reaching gridworld.

    Args:
        height, width: grid size.
        walls: blocked cells as ``(row, col)`` pairs, or a boolean
            ``[height, width]`` mask (``True`` = wall).
        slip: probability that the action is replaced by a uniform one.

    Example:
        >>> env = GridWorld(3, 3, walls=[(1, 1)])
        >>> env.num_states, env.num_actions
        (8, 5)
        >>> env.transition_matrix().shape
        (8, 5, 8)
        >>> int(env.shortest_path_lengths()[env.state_of((0, 0)), env.state_of((2, 2))])
        4
    """

    ACTIONS: tuple[str, ...] = ("stay", "up", "down", "left", "right")

    def __init__(
        self,
        height: int,
        width: int,
        walls: Iterable[tuple[int, int]] | np.ndarray | None = None,
        slip: float = 0.0,
    ) -> None:
        if height < 1 or width < 1:
            raise ValueError("height and width must be positive.")
        if not 0.0 <= slip <= 1.0:
            raise ValueError(f"slip must lie in [0, 1]; got {slip}.")
        self.height, self.width, self.slip = int(height), int(width), float(slip)
        mask = np.zeros((self.height, self.width), dtype=bool)
        if walls is not None:
            if isinstance(walls, np.ndarray) and walls.dtype == bool:
                if walls.shape != mask.shape:
                    raise ValueError(f"wall mask must have shape {mask.shape}.")
                mask = walls.copy()
            else:
                for r, c in walls:
                    if not (0 <= r < self.height and 0 <= c < self.width):
                        raise ValueError(f"wall {(r, c)} is outside the grid.")
                    mask[r, c] = True
        self.walls = mask
        self.cells: list[tuple[int, int]] = [
            (r, c) for r in range(self.height) for c in range(self.width) if not mask[r, c]
        ]
        if not self.cells:
            raise ValueError("The grid has no free cell.")
        self._index = {cell: i for i, cell in enumerate(self.cells)}
        # next_state[s, a] under the intended action
        self.next_state = np.array(
            [[self._move(cell, m) for m in _MOVES] for cell in self.cells], dtype=np.int64
        )

    def _move(self, cell: tuple[int, int], move: tuple[int, int]) -> int:
        r, c = cell[0] + move[0], cell[1] + move[1]
        if 0 <= r < self.height and 0 <= c < self.width and not self.walls[r, c]:
            return self._index[(r, c)]
        return self._index[cell]

    # -- basic quantities -----------------------------------------------------
    @property
    def num_states(self) -> int:
        return len(self.cells)

    @property
    def num_actions(self) -> int:
        return len(self.ACTIONS)

    def state_of(self, cell: tuple[int, int]) -> int:
        """State index of a free ``(row, col)`` cell."""
        try:
            return self._index[tuple(cell)]
        except KeyError:
            raise ValueError(f"{cell} is not a free cell of the grid.") from None

    def cell_of(self, state: int) -> tuple[int, int]:
        return self.cells[state]

    def transition_matrix(self) -> np.ndarray:
        """``P[s, a, s']`` (float64, ``[S, A, S]``)."""
        S, A = self.num_states, self.num_actions
        intended = np.zeros((S, A, S))
        intended[np.arange(S)[:, None], np.arange(A)[None, :], self.next_state] = 1.0
        if self.slip == 0.0:
            return intended
        return (1 - self.slip) * intended + self.slip * intended.mean(1, keepdims=True)

    def shortest_path_lengths(self) -> np.ndarray:
        """``[S, S]`` BFS distances ``dist[s, g]`` (``-1`` where unreachable)."""
        S = self.num_states
        dist = np.full((S, S), -1, dtype=np.int64)
        for src in range(S):
            dist[src, src] = 0
            queue = deque([src])
            while queue:
                s = queue.popleft()
                for s2 in self.next_state[s]:
                    if dist[src, s2] < 0:
                        dist[src, s2] = dist[src, s] + 1
                        queue.append(s2)
        return dist

    def _goals(self, goals: Sequence[int] | None) -> np.ndarray:
        g = np.arange(self.num_states) if goals is None else np.asarray(goals, dtype=np.int64)
        if g.ndim != 1 or g.size == 0 or g.min() < 0 or g.max() >= self.num_states:
            raise ValueError("goals must be a non-empty list of state indices.")
        return g

    # -- data -------------------------------------------------------------------
    def sample_dataset(
        self,
        num_episodes: int,
        episode_length: int,
        seed: int | np.random.Generator | None = None,
    ) -> TransitionData:
        """Uniform-random behaviour episodes from uniformly random start cells.

        >>> data = GridWorld(2, 2).sample_dataset(3, 4, seed=0)
        >>> data.states.shape, data.initial_states.shape
        ((12,), (3,))
        """
        rng = _rng(seed)
        E, L, A = int(num_episodes), int(episode_length), self.num_actions
        if E < 1 or L < 1:
            raise ValueError("num_episodes and episode_length must be positive.")
        s = rng.integers(self.num_states, size=E)
        s0 = s.copy()
        states, actions, nexts = (np.empty((L, E), dtype=np.int64) for _ in range(3))
        for t in range(L):
            a = rng.integers(A, size=E)
            executed = np.where(rng.random(E) < self.slip, rng.integers(A, size=E), a)
            s2 = self.next_state[s, executed]
            states[t], actions[t], nexts[t] = s, a, s2
            s = s2
        # episode-major order, so each episode's transitions are contiguous
        return TransitionData(states.T.ravel(), actions.T.ravel(), nexts.T.ravel(), s0)

    # -- goal-augmented MDP and rewards -------------------------------------------
    def goal_augmented(
        self,
        goals: Sequence[int] | None = None,
        *,
        P: np.ndarray | None = None,
        mu0: np.ndarray | None = None,
        d_O: np.ndarray | None = None,
    ) -> GoalAugmentedMDP:
        """The goal-augmented MDP over ``goals`` (all free cells by default).

        ``P`` defaults to the true transition matrix (pass an empirical one to
        solve from data); goals are uniform, ``p(g) = q(g) = 1 / G``.
        """
        g = self._goals(goals)
        P = self.transition_matrix() if P is None else P
        return goal_augment(P, g.size, mu0=mu0, d_O=d_O)

    def binary_reward(self, goals: Sequence[int] | None = None) -> np.ndarray:
        """``R(s; g) = 1[s == g]`` flattened goal-major (``[G * S]``).

        >>> GridWorld(1, 2).binary_reward()
        array([1., 0., 0., 1.])
        """
        g = self._goals(goals)
        return (np.arange(self.num_states)[None, :] == g[:, None]).astype(np.float64).ravel()

    def log_ratio_reward(
        self,
        state_occupancy: np.ndarray,
        goals: Sequence[int] | None = None,
        smoothing: float = 0.1,
    ) -> np.ndarray:
        """``R(s; g) = log p(s; g) - log d^O(s; g)`` with a smoothed ``p``.

        ``p(s; g) = (1 - smoothing) 1[s == g] + smoothing / S``; a Dirac
        ``p`` (``smoothing = 0``) would give ``-inf`` off the goal.
        ``state_occupancy`` is the data's state marginal ``d^O(s)`` (goals are
        independent of states in the behaviour data, so ``d^O(s; g) = d^O(s)``);
        it must be positive everywhere.

        >>> env = GridWorld(1, 2)
        >>> env.log_ratio_reward(np.array([0.5, 0.5]), smoothing=0.5).round(3)
        array([ 0.405, -0.693, -0.693,  0.405])
        """
        if not 0.0 < smoothing <= 1.0:
            raise ValueError(
                "smoothing must lie in (0, 1]: a Dirac p (smoothing 0) gives log 0 = -inf "
                "away from the goal."
            )
        d_s = np.asarray(state_occupancy, dtype=np.float64)
        if d_s.shape != (self.num_states,) or not np.all(d_s > 0):
            raise ValueError("state_occupancy must be a positive [S] vector.")
        d_s = d_s / d_s.sum()
        g = self._goals(goals)
        S = self.num_states
        p = (1 - smoothing) * (np.arange(S)[None, :] == g[:, None]) + smoothing / S
        return (np.log(p) - np.log(d_s)[None, :]).ravel()

    # -- evaluation ---------------------------------------------------------------
    def rollout(
        self,
        policy: np.ndarray,
        start: int,
        goal: int,
        max_steps: int,
        *,
        greedy: bool = True,
        seed: int | np.random.Generator | None = None,
    ) -> Rollout:
        """Run ``policy`` (``[S, A]``, conditioned on ``goal``) from ``start``.

        ``greedy`` takes ``argmax_a policy[s]`` (first maximum on ties); otherwise
        actions are sampled. Transitions are sampled from the true dynamics.

        >>> env = GridWorld(1, 3)
        >>> right = np.tile(np.eye(5)[4], (3, 1))
        >>> env.rollout(right, start=0, goal=2, max_steps=5).steps
        2
        """
        rng = _rng(seed)
        pi = np.asarray(policy, dtype=np.float64)
        if pi.shape != (self.num_states, self.num_actions):
            raise ValueError(f"policy must have shape {(self.num_states, self.num_actions)}.")
        s, states, actions = int(start), [int(start)], []
        if s == goal:
            return Rollout(np.array(states), np.array(actions, dtype=np.int64), True, 0)
        for t in range(1, max_steps + 1):
            a = int(pi[s].argmax()) if greedy else int(rng.choice(self.num_actions, p=pi[s]))
            executed = int(rng.integers(self.num_actions)) if rng.random() < self.slip else a
            s = int(self.next_state[s, executed])
            states.append(s)
            actions.append(a)
            if s == goal:
                return Rollout(np.array(states), np.array(actions), True, t)
        return Rollout(np.array(states), np.array(actions), False, None)

    def evaluate_policy(
        self,
        policy: np.ndarray,
        goals: Sequence[int] | None = None,
        *,
        slack: int = 2,
        greedy: bool = True,
    ) -> PolicyEvaluation:
        """Exact probability of reaching each goal within ``shortest + slack`` steps.

        ``policy`` is the goal-augmented ``[G * S, A]`` policy over ``goals``
        (goal-major). Success probabilities are computed exactly by dynamic
        programming over the true dynamics (no sampling), for every start
        cell that is not the goal and from which the goal is reachable.
        ``greedy`` replaces the policy by its argmax action (first on ties).
        """
        g = self._goals(goals)
        S, A, G = self.num_states, self.num_actions, g.size
        pi = np.asarray(policy, dtype=np.float64).reshape(G, S, A)
        if greedy:
            pi = np.eye(A)[pi.argmax(-1)]
        P = self.transition_matrix()
        P_pi = np.einsum("gsa,sat->gst", pi, P)  # per-goal state chains
        dist = self.shortest_path_lengths()[:, g].T  # [G, S]
        horizon = np.where(dist > 0, dist + slack, -1)
        H = int(horizon.max()) if horizon.max() > 0 else 0
        at_goal = np.arange(S)[None, :] == g[:, None]
        # hit[k] = Pr(first hitting time <= k), goal absorbing for this purpose
        hit = np.zeros((H + 1, G, S))
        hit[0] = at_goal
        for k in range(1, H + 1):
            hit[k] = np.where(at_goal, 1.0, np.einsum("gst,gt->gs", P_pi, hit[k - 1]))
        evaluated = horizon > 0
        success = np.full((G, S), np.nan)
        gi, si = np.nonzero(evaluated)
        success[gi, si] = hit[horizon[gi, si], gi, si]
        # E[T 1(T <= h)] = sum_{k=1..h} k (hit[k] - hit[k-1])
        pmf = np.diff(hit, axis=0)
        ks = np.arange(1, H + 1)[:, None, None]
        cum = np.concatenate([np.zeros((1, G, S)), np.cumsum(ks * pmf, axis=0)])
        p_success = success[gi, si]
        excess_mass = cum[horizon[gi, si], gi, si] - p_success * dist[gi, si]
        total = p_success.sum()
        return PolicyEvaluation(
            success_rate=float(p_success.mean()) if gi.size else float("nan"),
            success=success,
            mean_excess_steps=float(excess_mass.sum() / total) if total > 0 else float("nan"),
            mean_shortest=float(dist[gi, si].mean()) if gi.size else float("nan"),
            num_pairs=int(gi.size),
        )


# -- end-to-end example ------------------------------------------------------------
@dataclasses.dataclass
class GridWorldExampleResult:
    """What :func:`solve_gridworld_example` measured."""

    env: GridWorld
    gamma: float
    reward: str
    num_transitions: int
    solution: ClosedFormSolution
    gofar: PolicyEvaluation
    behaviour: PolicyEvaluation
    slack: int

    def summary(self) -> str:
        g, b = self.gofar, self.behaviour
        return "\n".join(
            [
                f"grid {self.env.height}x{self.env.width}, {self.env.num_states} free cells, "
                f"{g.num_pairs} (start, goal) pairs, gamma={self.gamma}, reward={self.reward}",
                f"data: {self.num_transitions} uniform-random transitions",
                f"success within shortest path + {self.slack} steps:",
                f"  GoFAR (greedy)   {100 * g.success_rate:5.1f}%  "
                f"(steps beyond shortest path when successful: {g.mean_excess_steps:.3f})",
                f"  behaviour policy {100 * b.success_rate:5.1f}%  "
                f"(mean shortest path {b.mean_shortest:.2f})",
            ]
        )


#: the default maze: a 4x4 grid with a two-cell wall (14 free cells).
DEFAULT_WALLS = ((1, 1), (1, 2))


def solve_gridworld_example(
    height: int = 4,
    width: int = 4,
    walls: Iterable[tuple[int, int]] | None = DEFAULT_WALLS,
    *,
    gamma: float = 0.9,
    num_episodes: int = 50_000,
    episode_length: int = 50,
    reward: str = "binary",
    smoothing: float = 0.1,
    goals: Sequence[int] | None = None,
    slack: int = 2,
    seed: int = 0,
) -> GridWorldExampleResult:
    """Closed-form GoFAR on a gridworld from uniform-random data.

    1. sample ``num_episodes`` uniform-random episodes;
    2. estimate ``P_hat``, ``d_O`` and ``mu0`` (:func:`empirical_mdp`);
    3. goal-augment over ``goals`` (state indices; every free cell by
       default), with uniform ``p(g)``;
    4. solve eq. 51-53 with ``reward="binary"`` (``1[s == g]``) or
       ``reward="log_ratio"`` (``log p / d^O`` with smoothed ``p``);
    5. evaluate the greedy GoFAR policy and the uniform behaviour policy exactly.

    With the binary reward the greedy policy is ``argmax_a d_O(s, a) (1 + y)``:
    count noise in the behaviour's action frequencies competes with advantages
    that shrink like ``gamma^distance``, hence the default 2.5M transitions
    (``docs/tabular.md`` shows how success grows with data).

    Example:
        >>> res = solve_gridworld_example(seed=0)
        >>> res.gofar.success_rate > 0.95 > 0.5 > res.behaviour.success_rate
        True
    """
    env = GridWorld(height, width, walls=walls)
    data = env.sample_dataset(num_episodes, episode_length, seed=seed)
    S, A = env.num_states, env.num_actions
    emp = empirical_mdp(data.states, data.actions, data.next_states, S, A, data.initial_states)
    aug = env.goal_augmented(goals, P=emp.P, mu0=emp.mu0, d_O=emp.d_O)
    if reward == "binary":
        R = env.binary_reward(goals)
    elif reward == "log_ratio":
        R = env.log_ratio_reward(emp.d_O.sum(1), goals, smoothing=smoothing)
    else:
        raise ValueError(f"reward must be 'binary' or 'log_ratio'; got {reward!r}.")
    sol = gofar_closed_form(aug.P, aug.d_O, aug.mu0, R, gamma)
    uniform = np.full((aug.num_goals * S, A), 1.0 / A)
    return GridWorldExampleResult(
        env=env,
        gamma=gamma,
        reward=reward,
        num_transitions=int(data.states.size),
        solution=sol,
        gofar=env.evaluate_policy(sol.policy, goals, slack=slack, greedy=True),
        behaviour=env.evaluate_policy(uniform, goals, slack=slack, greedy=False),
        slack=slack,
    )
