"""Tabular MDP arrays: empirical estimates, goal augmentation, occupancies.

Conventions used throughout :mod:`torchrl_gofar.tabular`:

* ``P[s, a, s']`` is a transition probability array of shape ``[X, A, X]``;
* ``d_O[s, a]`` is the data's state-action occupancy (``[X, A]``, sums to 1);
* ``mu0[s]`` is the initial state distribution (``[X]``);
* occupancies are *normalised discounted* ones,
  ``d(s, a) = (1 - gamma) sum_t gamma^t Pr(s_t = s, a_t = a)``, so they sum
  to one and satisfy the Bellman flow constraints::

      sum_a d(s, a) = (1 - gamma) mu0(s) + gamma sum_{s~, a~} P[s~, a~, s] d(s~, a~)

* a goal-augmented state ``x = (s, g)`` is flattened goal-major,
  ``x = g * S + s`` (see :func:`augmented_index`).

Every public function accepts numpy arrays or torch tensors and returns the
same kind it was given (see each docstring for the exact rule).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple, TypeAlias

import numpy as np
import torch
from torch import Tensor

__all__ = [
    "Array",
    "EmpiricalMDP",
    "GoalAugmentedMDP",
    "empirical_mdp",
    "goal_augment",
    "augmented_index",
    "split_augmented_index",
    "occupancy",
    "bellman_flow_residual",
    "policy_from_occupancy",
]

#: numpy array or torch tensor; functions return the kind they are given.
Array: TypeAlias = np.ndarray | Tensor

#: absolute tolerance on "sums to one" checks (loose enough for float32 input).
SUM_ATOL = 1e-6


# -- array plumbing (private, shared by the tabular modules) -----------------
class _OutputKind(NamedTuple):
    """How results are handed back: numpy, or torch on a device/dtype."""

    torch: bool
    device: torch.device | None
    dtype: torch.dtype | np.dtype


def _output_kind(*arrays: object) -> _OutputKind:
    """torch if any input is a tensor (the first one sets device/dtype), else numpy.

    The output dtype is the reference array's dtype when it is floating point,
    float64 otherwise.
    """
    for a in arrays:
        if torch.is_tensor(a):
            dtype = a.dtype if a.is_floating_point() else torch.float64
            return _OutputKind(True, a.device, dtype)
    for a in arrays:
        if isinstance(a, np.ndarray) and np.issubdtype(a.dtype, np.floating):
            return _OutputKind(False, None, a.dtype)
    return _OutputKind(False, None, np.dtype(np.float64))


def _compute_device(kind: _OutputKind) -> torch.device:
    # float64 is needed for the solves; MPS has no float64, so fall back to CPU.
    if kind.torch and kind.device is not None and kind.device.type != "mps":
        return kind.device
    return torch.device("cpu")


def _f64(x: object, device: torch.device, name: str) -> Tensor:
    """Any array-like as a float64 tensor on ``device``."""
    try:
        if torch.is_tensor(x):
            return x.detach().to(device=device, dtype=torch.float64)
        return torch.as_tensor(np.asarray(x, dtype=np.float64), device=device)
    except (TypeError, ValueError) as err:
        raise TypeError(f"{name} must be a numeric array or tensor ({err}).") from err


def _out(x: Tensor, kind: _OutputKind) -> Array:
    """Hand a float64 result back in the caller's array kind."""
    x = x.detach()
    if kind.torch:
        return x.to(device=kind.device, dtype=kind.dtype)
    return x.cpu().numpy().astype(kind.dtype, copy=False)


def _check_distribution(x: Tensor, name: str, dim: int | None = None) -> None:
    if not bool(torch.isfinite(x).all()):
        raise ValueError(f"{name} must be finite.")
    if bool((x < 0).any()):
        raise ValueError(f"{name} must be non-negative; its minimum is {x.min().item():.4g}.")
    total = x.sum() if dim is None else x.sum(dim)
    err = (total - 1).abs().max().item()
    # rounding in a caller's float32 sum grows like sqrt(number of terms)
    n_terms = x.numel() if dim is None else x.shape[dim]
    if err > SUM_ATOL * max(1.0, n_terms**0.5):
        what = "sum to 1" if dim is None else "sum to 1 over its last axis"
        raise ValueError(f"{name} must {what}; the largest deviation is {err:.3g}.")


def _check_transitions(P: Tensor, name: str = "P") -> None:
    if P.ndim != 3 or P.shape[0] != P.shape[2]:
        raise ValueError(f"{name} must have shape [X, A, X]; got {tuple(P.shape)}.")
    if P.shape[0] == 0 or P.shape[1] == 0:
        raise ValueError(f"{name} must have at least one state and one action.")
    if not bool(torch.isfinite(P).all()):
        raise ValueError(f"{name} must be finite.")
    if bool((P < 0).any()):
        raise ValueError(f"{name} has negative transition probabilities.")
    err = (P.sum(-1) - 1).abs().max().item()
    if err > SUM_ATOL:
        raise ValueError(
            f"{name} is not stochastic: each row P[s, a, :] must sum to 1 "
            f"(largest deviation {err:.3g})."
        )


def _check_gamma(gamma: float) -> float:
    gamma = float(gamma)
    if not (0.0 <= gamma < 1.0):
        raise ValueError(f"gamma must satisfy 0 <= gamma < 1; got {gamma}.")
    return gamma


def _prepare_gofar_inputs(
    P: Array, d_O: Array, mu0: Array, R: Array, gamma: float
) -> tuple[Tensor, Tensor, Tensor, Tensor, float, _OutputKind]:
    """Validate the tabular GoFAR inputs and return them as float64 tensors.

    ``d_O`` and ``mu0`` are renormalised exactly after the (tolerant) check,
    so that results do not depend on rounding in the caller's sums.
    """
    kind = _output_kind(P, d_O, mu0, R)
    dev = _compute_device(kind)
    P_, d_, mu0_, R_ = (
        _f64(P, dev, "P"),
        _f64(d_O, dev, "d_O"),
        _f64(mu0, dev, "mu0"),
        _f64(R, dev, "R"),
    )
    _check_transitions(P_)
    X, A, _ = P_.shape
    if tuple(d_.shape) != (X, A):
        raise ValueError(
            f"d_O must have shape [X, A] = {(X, A)} to match P; got {tuple(d_.shape)}."
        )
    if tuple(mu0_.shape) != (X,):
        raise ValueError(f"mu0 must have shape [X] = {(X,)} to match P; got {tuple(mu0_.shape)}.")
    if tuple(R_.shape) != (X,):
        raise ValueError(f"R must have shape [X] = {(X,)} to match P; got {tuple(R_.shape)}.")
    if not bool(torch.isfinite(R_).all()):
        raise ValueError(
            "R must be finite. A log p/d^O reward with a Dirac p is -inf away from "
            "the goal; use a smoothed p or the binary reward."
        )
    _check_distribution(d_, "d_O")
    _check_distribution(mu0_, "mu0")
    gamma = _check_gamma(gamma)
    return P_, d_ / d_.sum(), mu0_ / mu0_.sum(), R_, gamma, kind


# -- empirical MDP -------------------------------------------------------------
class EmpiricalMDP(NamedTuple):
    """Maximum-likelihood MDP estimated from transitions (appendix D).

    Attributes:
        P: ``[S, A, S]``, ``n(s, a, s') / n(s, a)``; ``1/S`` rows where
            ``n(s, a) = 0``.
        d_O: ``[S, A]``, ``n(s, a) / N``.
        mu0: ``[S]`` empirical initial distribution, or ``None`` when no
            initial states were given.
        counts: ``[S, A, S]`` integer transition counts ``n(s, a, s')``.
    """

    P: Array
    d_O: Array
    mu0: Array | None
    counts: Array


def _as_index_array(x: object, name: str, bound: int) -> np.ndarray:
    arr = x.detach().cpu().numpy() if torch.is_tensor(x) else np.asarray(x)
    if arr.ndim != 1:
        arr = arr.reshape(-1)
    if arr.size and not np.issubdtype(arr.dtype, np.integer):
        if not np.all(np.equal(np.mod(arr, 1), 0)):
            raise ValueError(f"{name} must hold integer indices.")
        arr = arr.astype(np.int64)
    arr = arr.astype(np.int64, copy=False)
    if arr.size and (arr.min() < 0 or arr.max() >= bound):
        raise ValueError(
            f"{name} must lie in [0, {bound}); got values in [{arr.min()}, {arr.max()}]."
        )
    return arr


def empirical_mdp(
    states: Array | Sequence[int],
    actions: Array | Sequence[int],
    next_states: Array | Sequence[int],
    num_states: int,
    num_actions: int,
    initial_states: Array | Sequence[int] | None = None,
) -> EmpiricalMDP:
    """Estimate ``P_hat`` and ``d_O`` from transition index arrays.

    ``P_hat[s, a, s'] = n(s, a, s') / n(s, a)`` and, following appendix D, the
    uniform ``1/S`` row for pairs never seen (``d_O`` is 0 there, so the row
    only matters for evaluation). ``d_O(s, a) = n(s, a) / N``.

    Returns numpy arrays (float64, counts int64) unless ``states`` is a torch
    tensor, in which case float64 tensors on its device.

    Example:
        >>> mdp = empirical_mdp([0, 0, 1], [0, 0, 1], [1, 0, 1], 2, 2, initial_states=[0])
        >>> mdp.P[0, 0], mdp.P[1, 0]  # seen pair / unseen pair (uniform)
        (array([0.5, 0.5]), array([0.5, 0.5]))
        >>> mdp.d_O
        array([[0.66666667, 0.        ],
               [0.        , 0.33333333]])
    """
    num_states, num_actions = int(num_states), int(num_actions)
    if num_states < 1 or num_actions < 1:
        raise ValueError("num_states and num_actions must be positive.")
    s = _as_index_array(states, "states", num_states)
    a = _as_index_array(actions, "actions", num_actions)
    s2 = _as_index_array(next_states, "next_states", num_states)
    if not (s.size == a.size == s2.size):
        raise ValueError(
            f"states, actions and next_states must have the same length; got "
            f"{s.size}, {a.size} and {s2.size}."
        )
    if s.size == 0:
        raise ValueError("At least one transition is needed.")
    flat = (s * num_actions + a) * num_states + s2
    counts = np.bincount(flat, minlength=num_states * num_actions * num_states).reshape(
        num_states, num_actions, num_states
    )
    n_sa = counts.sum(-1)
    P = np.full(counts.shape, 1.0 / num_states)
    seen = n_sa > 0
    P[seen] = counts[seen] / n_sa[seen][:, None]
    d_O = n_sa / n_sa.sum()
    mu0 = None
    if initial_states is not None:
        s0 = _as_index_array(initial_states, "initial_states", num_states)
        if s0.size == 0:
            raise ValueError("initial_states must not be empty.")
        mu0 = np.bincount(s0, minlength=num_states) / s0.size
    if torch.is_tensor(states):
        dev = states.device

        def conv(x):
            return None if x is None else torch.as_tensor(x, device=dev)

        return EmpiricalMDP(conv(P), conv(d_O), conv(mu0), conv(counts))
    return EmpiricalMDP(P, d_O, mu0, counts)


# -- goal augmentation ---------------------------------------------------------
class GoalAugmentedMDP(NamedTuple):
    """An ``S``-state MDP lifted to ``X = S * G`` states ``x = g * S + s``.

    Attributes:
        P: ``[X, A, X]`` with ``P[(s, g), a, (s', g')] = P[s, a, s'] 1[g' = g]``.
        mu0: ``[X]``, ``mu0(s) p(g)`` (``None`` if no ``mu0`` was given).
        d_O: ``[X, A]``, ``d_O(s, a) q(g)`` (``None`` if no ``d_O`` was given).
        num_states: ``S``.
        num_goals: ``G``.
    """

    P: Array
    mu0: Array | None
    d_O: Array | None
    num_states: int
    num_goals: int


def augmented_index(state: int | Array, goal_index: int | Array, num_states: int):
    """Flat index ``x = goal_index * num_states + state`` of ``(s, g)``.

    >>> augmented_index(2, 1, num_states=5)
    7
    """
    return goal_index * num_states + state


def split_augmented_index(x: int | Array, num_states: int):
    """Inverse of :func:`augmented_index`: ``(state, goal_index)``.

    >>> split_augmented_index(7, num_states=5)
    (2, 1)
    """
    return x % num_states, x // num_states


def _lift(v: Array, goal_probs: Array) -> Array:
    """``out[g, ...] = goal_probs[g] * v[...]`` flattened over (g, s)."""
    lib = torch if torch.is_tensor(v) else np
    gp = goal_probs.reshape((-1,) + (1,) * v.ndim)
    out = gp * v[None]
    return lib.reshape(out, (-1,) + tuple(v.shape[1:]))


def goal_augment(
    P: Array,
    num_goals: int,
    *,
    mu0: Array | None = None,
    d_O: Array | None = None,
    goal_probs: Array | Sequence[float] | None = None,
    data_goal_probs: Array | Sequence[float] | None = None,
) -> GoalAugmentedMDP:
    """Lift an ``S``-state MDP to the goal-augmented ``X = S * G`` MDP.

    The goal never changes, ``T((s', g') | (s, g), a) = T(s' | s, a) 1[g' = g]``;
    ``mu0(s, g) = mu0(s) p(g)`` and, for goal-agnostic data whose goals are drawn
    independently from ``q``, ``d_O(s, a; g) = d_O(s, a) q(g)``.

    Args:
        P: ``[S, A, S]`` transition probabilities.
        num_goals: ``G``.
        mu0: optional ``[S]`` initial distribution.
        d_O: optional ``[S, A]`` data occupancy.
        goal_probs: ``p(g)``, ``[G]``; uniform if ``None``.
        data_goal_probs: ``q(g)`` used for ``d_O``; ``goal_probs`` if ``None``.

    The outputs keep the kind (numpy / torch) and dtype of ``P``.

    Example:
        >>> import numpy as np
        >>> P = np.array([[[1.0, 0.0]], [[0.0, 1.0]]])  # S=2, A=1
        >>> aug = goal_augment(P, 2, mu0=np.array([1.0, 0.0]))
        >>> aug.P.shape, aug.mu0
        ((4, 1, 4), array([0.5, 0. , 0.5, 0. ]))
    """
    num_goals = int(num_goals)
    if num_goals < 1:
        raise ValueError("num_goals must be positive.")
    is_torch = torch.is_tensor(P)
    P_ = P if is_torch else np.asarray(P, dtype=np.float64)
    if P_.ndim != 3 or P_.shape[0] != P_.shape[2]:
        raise ValueError(f"P must have shape [S, A, S]; got {tuple(P_.shape)}.")
    S, A, _ = P_.shape

    def as_like(x, name, shape):
        if is_torch:
            x = torch.as_tensor(x, dtype=P_.dtype, device=P_.device)
        else:
            x = np.asarray(x, dtype=P_.dtype)
        if tuple(x.shape) != shape:
            raise ValueError(f"{name} must have shape {shape}; got {tuple(x.shape)}.")
        return x

    if goal_probs is None:
        goal_probs = [1.0 / num_goals] * num_goals
    p = as_like(goal_probs, "goal_probs", (num_goals,))
    q = p if data_goal_probs is None else as_like(data_goal_probs, "data_goal_probs", (num_goals,))
    for name, w in (("goal_probs", p), ("data_goal_probs", q)):
        if bool((w < 0).any()) or abs(float(w.sum()) - 1) > SUM_ATOL:
            raise ValueError(f"{name} must be a probability vector.")

    # Block-diagonal over goals: fill the diagonal (g, g) blocks only.
    zeros = torch.zeros if is_torch else np.zeros
    kw = {"dtype": P_.dtype, "device": P_.device} if is_torch else {"dtype": P_.dtype}
    out = zeros((num_goals, S, A, num_goals, S), **kw)
    g = torch.arange(num_goals, device=P_.device) if is_torch else np.arange(num_goals)
    out[g, :, :, g, :] = P_
    P_aug = out.reshape(num_goals * S, A, num_goals * S)
    mu0_aug = None if mu0 is None else _lift(as_like(mu0, "mu0", (S,)), p)
    d_aug = None if d_O is None else _lift(as_like(d_O, "d_O", (S, A)), q)
    return GoalAugmentedMDP(P_aug, mu0_aug, d_aug, S, num_goals)


# -- occupancies and policies --------------------------------------------------
def policy_from_occupancy(d: Array) -> Array:
    """``pi(a | s) = max(0, d(s, a)) / sum_a' max(0, d(s, a'))``.

    Negative entries (the unclipped chi^2 closed form can produce them) are
    clipped to zero first, as ``max(0, .)`` in eq. 46; states with no positive
    mass get the uniform policy (the occupancy says nothing about them).

    >>> import numpy as np
    >>> policy_from_occupancy(np.array([[0.2, -0.1, 0.2], [0.0, 0.0, 0.0]]))
    array([[0.5       , 0.        , 0.5       ],
           [0.33333333, 0.33333333, 0.33333333]])
    """
    kind = _output_kind(d)
    d_ = _f64(d, _compute_device(kind), "d")
    if d_.ndim != 2:
        raise ValueError(f"d must have shape [X, A]; got {tuple(d_.shape)}.")
    pos = d_.clamp(min=0)
    mass = pos.sum(-1, keepdim=True)
    uniform = torch.full_like(pos, 1.0 / pos.shape[-1])
    pi = torch.where(mass > 0, pos / mass.clamp(min=torch.finfo(pos.dtype).tiny), uniform)
    return _out(pi, kind)


def occupancy(P: Array, policy: Array, mu0: Array, gamma: float) -> Array:
    """Normalised discounted state-action occupancy of ``policy``.

    ``d(s, a) = (1 - gamma) sum_t gamma^t Pr(s_t = s, a_t = a)``, computed
    exactly from the state occupancy ``rho = (1 - gamma) (I - gamma P_pi^T)^{-1}
    mu0`` (a linear solve in float64), ``P_pi[s, s'] = sum_a pi(a|s) P[s, a, s']``.

    Example:
        >>> import numpy as np
        >>> P = np.array([[[0.0, 1.0]], [[0.0, 1.0]]])  # 0 -> 1 -> 1 -> ...
        >>> occupancy(P, np.ones((2, 1)), np.array([1.0, 0.0]), gamma=0.5)
        array([[0.5],
               [0.5]])
    """
    kind = _output_kind(P, policy, mu0)
    dev = _compute_device(kind)
    P_, pi, mu0_ = _f64(P, dev, "P"), _f64(policy, dev, "policy"), _f64(mu0, dev, "mu0")
    _check_transitions(P_)
    X, A, _ = P_.shape
    if tuple(pi.shape) != (X, A):
        raise ValueError(f"policy must have shape [X, A] = {(X, A)}; got {tuple(pi.shape)}.")
    if tuple(mu0_.shape) != (X,):
        raise ValueError(f"mu0 must have shape [X] = {(X,)}; got {tuple(mu0_.shape)}.")
    _check_distribution(pi, "policy", dim=-1)
    _check_distribution(mu0_, "mu0")
    gamma = _check_gamma(gamma)
    P_pi = torch.einsum("sa,sat->st", pi, P_)
    lhs = torch.eye(X, dtype=P_.dtype, device=dev) - gamma * P_pi.T
    rho = torch.linalg.solve(lhs, (1 - gamma) * mu0_)
    return _out(rho[:, None] * pi, kind)


def bellman_flow_residual(P: Array, d: Array, mu0: Array, gamma: float) -> Array:
    """``sum_a d(s, a) - (1 - gamma) mu0(s) - gamma sum_{s~,a~} P[s~, a~, s] d(s~, a~)``.

    Zero (up to rounding) exactly when ``d`` satisfies the Bellman flow
    constraints, e.g. for any policy's :func:`occupancy`. ``d`` may be signed.

    >>> import numpy as np
    >>> P = np.array([[[0.0, 1.0]], [[0.0, 1.0]]])
    >>> bellman_flow_residual(P, np.array([[0.5], [0.5]]), np.array([1.0, 0.0]), 0.5)
    array([0., 0.])
    """
    kind = _output_kind(P, d, mu0)
    dev = _compute_device(kind)
    P_, d_, mu0_ = _f64(P, dev, "P"), _f64(d, dev, "d"), _f64(mu0, dev, "mu0")
    if (
        P_.ndim != 3
        or tuple(d_.shape) != tuple(P_.shape[:2])
        or tuple(mu0_.shape) != (P_.shape[0],)
    ):
        raise ValueError(
            f"Inconsistent shapes: P {tuple(P_.shape)}, d {tuple(d_.shape)}, mu0 {tuple(mu0_.shape)}."
        )
    gamma = _check_gamma(gamma)
    inflow = torch.einsum("sa,sat->t", d_, P_)
    return _out(d_.sum(-1) - (1 - gamma) * mu0_ - gamma * inflow, kind)
