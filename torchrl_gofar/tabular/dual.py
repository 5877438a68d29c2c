r"""Numerical tabular GoFAR dual for any f-divergence.

Minimises the tabular GoFAR dual (eq. 9/49 without the ``V >= 0`` constraint,
as in the closed form)::

    J(V) = (1 - gamma) mu0^T V + D*_f(y_V; d_O),
    y_V(s, a) = R(s) + gamma sum_s' P[s, a, s'] V(s') - V(s),

where ``D*_f(y; d_O) = FDivergence.dual_term(y, weight=d_O)``, i.e.
``E_{d_O}[f*(y)]``, or ``log E_{d_O}[exp y]`` for the normalised KL. ``J`` is
convex; it is minimised in float64 with L-BFGS (strong-Wolfe line search),
finished by a few Newton steps when the line search can no longer resolve
changes of ``J``, until the largest gradient entry is below ``gtol``. The optimal occupancy is
``d* = d_O * density_ratio(y_{V*})``.

The gradient of ``J`` is ``(1 - gamma) mu0 + M^T d*`` with ``M = gamma T - B``,
so at the minimum ``d*`` satisfies the Bellman flow constraints: ``d*`` is the
occupancy of the extracted policy wherever it is supported. With the exact
chi^2 (``x >= 0``) conjugate this gives the non-negative chi^2 solution that
has no closed form; with ``get_divergence("chi2", form="paper")`` it
reproduces :func:`~torchrl_gofar.tabular.gofar_closed_form` (whose occupancy
is then returned clipped, ``d_O max(0, y + 1)``, as eq. 46).

For the normalised KL, ``J(V + c) = J(V)`` for any constant ``c``: ``V`` is only
determined up to a constant (starting from zero, L-BFGS stays on the
zero-mean-gradient subspace), while ``d*`` and the policy are unique.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import NamedTuple

import torch
from torch import Tensor

from torchrl_gofar.divergences import FDivergence, get_divergence
from torchrl_gofar.tabular.mdp import (
    Array,
    _f64,
    _out,
    _prepare_gofar_inputs,
    policy_from_occupancy,
)

__all__ = [
    "DualSolution",
    "GoFARConvergenceWarning",
    "gofar_tabular_dual",
    "tabular_dual_objective",
]


class GoFARConvergenceWarning(RuntimeWarning):
    """L-BFGS stopped before the gradient tolerance was reached."""


class DualSolution(NamedTuple):
    """Result of :func:`gofar_tabular_dual` (arrays of the caller's kind).

    Attributes:
        value: ``V*`` ``[X]``.
        occupancy: ``d* = d_O * density_ratio(y)`` ``[X, A]`` (non-negative).
        policy: ``d*`` normalised over actions (uniform where ``d*`` is zero).
        residual: ``y(s, a) = R(s) + gamma (P V*)(s, a) - V*(s)``.
        objective: ``J(V*)`` (a Python float).
        converged: whether ``max |grad J| <= gtol`` was reached.
        grad_norm: final ``max |grad J|``.
        num_iterations: L-BFGS iterations plus Newton polishing steps.
    """

    value: Array
    occupancy: Array
    policy: Array
    residual: Array
    objective: float
    converged: bool
    grad_norm: float
    num_iterations: int


def _residual(P: Tensor, R: Tensor, V: Tensor, gamma: float) -> Tensor:
    return R[:, None] + gamma * torch.einsum("sax,x->sa", P, V) - V[:, None]


def _objective(P, d, mu0, R, gamma, div: FDivergence, V: Tensor) -> Tensor:
    return (1.0 - gamma) * (mu0 @ V) + div.dual_term(_residual(P, R, V, gamma), weight=d)


def _value_and_grad(fn, V: Tensor) -> tuple[float, Tensor]:
    v = V.detach().requires_grad_(True)
    loss = fn(v)
    (g,) = torch.autograd.grad(loss, v)
    return float(loss.detach()), g


def _newton_polish(fn, V: Tensor, gmax: float, gtol: float, max_steps: int):
    """Newton steps (pseudo-inverse Hessian) accepted when max |grad| drops.

    The pseudo-inverse handles flat directions: the constant shift of the
    normalised KL, or states where every chi^2 residual is clipped.
    """
    steps = 0
    eps = torch.finfo(V.dtype).eps
    while gmax > gtol and steps < max_steps:
        _, g = _value_and_grad(fn, V)
        H = torch.autograd.functional.hessian(fn, V, vectorize=True)
        evals, evecs = torch.linalg.eigh(0.5 * (H + H.T))
        cutoff = evals.abs().max() * V.numel() * eps
        inv = torch.where(evals > cutoff, 1.0 / evals.clamp(min=cutoff), torch.zeros_like(evals))
        direction = -(evecs @ (inv * (evecs.T @ g)))
        steps += 1
        for k in range(30):
            candidate = V + 0.5**k * direction
            _, g_new = _value_and_grad(fn, candidate)
            g_new_max = float(g_new.abs().max())
            if bool(torch.isfinite(candidate).all()) and g_new_max < gmax:
                V, gmax = candidate, g_new_max
                break
        else:
            break  # no step reduces the gradient: give up, report below
    return V, gmax, steps


def _initial_value(value_init: Array | None, X: int, device: torch.device) -> Tensor:
    """The float64 ``[X]`` starting point (zeros by default), a leaf requiring grad."""
    if value_init is None:
        V = torch.zeros(X, dtype=torch.float64, device=device)
    else:
        V = _f64(value_init, device, "value_init").clone()
        if tuple(V.shape) != (X,):
            raise ValueError(f"value_init must have shape [X] = {(X,)}; got {tuple(V.shape)}.")
    V.requires_grad_(True)
    return V


def _lbfgs_phase(
    fn: Callable[[Tensor], Tensor], V: Tensor, gtol: float, max_iter: int, history_size: int
) -> tuple[float, int]:
    """Minimise ``fn`` with L-BFGS, updating the leaf ``V`` in place.

    Runs in chunks of at most 500 iterations until ``max |grad| <= gtol`` or
    ``max_iter`` iterations; a chunk that does not decrease ``fn`` restarts
    the optimiser (a stale curvature history), at most twice. Returns the
    final ``max |grad|`` and the number of iterations.

    Raises:
        ValueError: ``V`` or ``fn(V)`` diverged (the dual is unbounded below).
    """

    def make_optimizer() -> torch.optim.LBFGS:
        # tolerance_change=0: only the gradient test (or the budget) stops it.
        return torch.optim.LBFGS(
            [V],
            lr=1.0,
            max_iter=chunk,
            max_eval=2 * chunk,
            tolerance_grad=gtol,
            tolerance_change=0.0,
            history_size=history_size,
            line_search_fn="strong_wolfe",
        )

    def closure() -> Tensor:
        opt.zero_grad()
        loss = fn(V)
        loss.backward()
        return loss

    chunk = min(500, max_iter)
    opt = make_optimizer()
    loss, g = _value_and_grad(fn, V)
    gmax = float(g.abs().max())
    iterations, restarts = 0, 0
    while gmax > gtol and iterations < max_iter:
        before, start = loss, opt.state[V].get("n_iter", 0)
        opt.step(closure)
        iterations += opt.state[V].get("n_iter", 0) - start
        loss, g = _value_and_grad(fn, V)
        gmax = float(g.abs().max())
        if not (bool(torch.isfinite(V).all()) and abs(loss) < float("inf")):
            raise ValueError(
                "The GoFAR dual is unbounded below (V diverged): no occupancy "
                "supported by d_O satisfies the flow constraints (insufficient coverage)."
            )
        if loss >= before and gmax > gtol:
            # No decrease: either a stale curvature history (restart) or, near
            # the optimum, changes in J below float64 resolution (polish below).
            if restarts >= 2:
                break
            restarts += 1
            opt = make_optimizer()
    return gmax, iterations


def tabular_dual_objective(
    V: Array,
    P: Array,
    d_O: Array,
    mu0: Array,
    R: Array,
    gamma: float,
    divergence: str | FDivergence = "chi2",
    divergence_kwargs: dict | None = None,
) -> float:
    """The tabular GoFAR dual ``J(V)`` for a divergence, as a float.

    Example:
        >>> import numpy as np
        >>> P = np.ones((1, 1, 1)); d = np.ones((1, 1))
        >>> tabular_dual_objective(np.zeros(1), P, d, np.ones(1), np.zeros(1), 0.5, "chi2_paper")
        0.5
    """
    P_, d, mu0_, R_, gamma, kind = _prepare_gofar_inputs(P, d_O, mu0, R, gamma)
    V_ = _f64(V, P_.device, "V")
    if tuple(V_.shape) != (P_.shape[0],):
        raise ValueError(f"V must have shape [X] = {(P_.shape[0],)}; got {tuple(V_.shape)}.")
    div = get_divergence(divergence, **(divergence_kwargs or {}))
    return float(_objective(P_, d, mu0_, R_, gamma, div, V_))


def gofar_tabular_dual(
    P: Array,
    d_O: Array,
    mu0: Array,
    R: Array,
    gamma: float,
    divergence: str | FDivergence = "chi2",
    *,
    divergence_kwargs: dict | None = None,
    value_init: Array | None = None,
    gtol: float = 1e-10,
    max_iter: int = 20_000,
    history_size: int = 100,
    newton_max_states: int = 2000,
    raise_on_failure: bool = False,
) -> DualSolution:
    """Minimise the tabular GoFAR dual numerically for any f-divergence.

    Args:
        P, d_O, mu0, R, gamma: as in :func:`~torchrl_gofar.tabular.gofar_closed_form`.
        divergence: a registered name (``"chi2"`` is the exact ``x >= 0``
            chi^2, ``"chi2_paper"`` the paper's unclipped loss, ``"kl"`` the
            normalised KL, ...) or an :class:`~torchrl_gofar.divergences.FDivergence`.
        divergence_kwargs: keyword arguments for ``get_divergence``.
        value_init: optional ``[X]`` starting point (default zeros).
        gtol: stop when ``max |grad J| <= gtol``.
        max_iter: total iteration budget (L-BFGS plus Newton steps).
        history_size: L-BFGS memory.
        newton_max_states: if L-BFGS stalls above ``gtol`` (float64 cannot
            resolve the last changes of ``J``), finish with Newton steps on
            the autograd Hessian when ``X`` is at most this.
        raise_on_failure: raise ``RuntimeError`` instead of warning
            (:class:`GoFARConvergenceWarning`) when ``gtol`` is not reached.

    Returns:
        A :class:`DualSolution`; arrays follow the closed form's rule (numpy
        unless an input is a torch tensor).

    Raises:
        ValueError: invalid inputs (see ``gofar_closed_form``), or a dual that
            decreases without bound (the data do not support any feasible
            occupancy).

    Example:
        >>> import numpy as np
        >>> P = np.array([[[1.0, 0.0], [0.0, 1.0]], [[0.0, 1.0], [0.0, 1.0]]])
        >>> d_O = np.full((2, 2), 0.25)
        >>> sol = gofar_tabular_dual(P, d_O, np.array([1.0, 0.0]), np.array([0.0, 1.0]), 0.5, "kl")
        >>> sol.converged, round(float(sol.occupancy.sum()), 6)
        (True, 1.0)
        >>> sol.policy.round(4)  # state 0 leans towards the rewarding state 1
        array([[0.3002, 0.6998],
               [0.5   , 0.5   ]])
    """
    P_, d, mu0_, R_, gamma, kind = _prepare_gofar_inputs(P, d_O, mu0, R, gamma)
    div = get_divergence(divergence, **(divergence_kwargs or {}))
    if not (gtol > 0 and int(max_iter) >= 1 and int(history_size) >= 1):
        raise ValueError("gtol must be positive; max_iter and history_size at least 1.")
    X = P_.shape[0]
    V = _initial_value(value_init, X, P_.device)

    def fn(v: Tensor) -> Tensor:
        return _objective(P_, d, mu0_, R_, gamma, div, v)

    # Phase 1: L-BFGS does the global work.
    gmax, iterations = _lbfgs_phase(fn, V, gtol, max_iter, history_size)

    # Phase 2: near the optimum the line search cannot resolve J any more
    # (|dJ| ~ |grad|^2 / curvature < eps |J|), but the gradient still carries
    # information: finish with Newton steps accepted on the gradient norm.
    V = V.detach()
    if gmax > gtol and X <= newton_max_states and iterations < max_iter:
        V, gmax, steps = _newton_polish(fn, V, gmax, gtol, max_iter - iterations)
        iterations += steps

    converged = gmax <= gtol
    if not converged:
        msg = (
            f"gofar_tabular_dual did not reach gtol={gtol:g} (max |grad| = {gmax:.3g} "
            f"after {iterations} iterations, divergence {div!r})."
        )
        if raise_on_failure:
            raise RuntimeError(msg)
        warnings.warn(msg, GoFARConvergenceWarning, stacklevel=2)

    with torch.no_grad():
        V_ = V
        y = _residual(P_, R_, V_, gamma)
        d_star = d * div.density_ratio(y, weight=d)
        obj = float(_objective(P_, d, mu0_, R_, gamma, div, V_))
    return DualSolution(
        value=_out(V_, kind),
        occupancy=_out(d_star, kind),
        policy=_out(policy_from_occupancy(d_star), kind),
        residual=_out(y, kind),
        objective=obj,
        converged=converged,
        grad_norm=gmax,
        num_iterations=int(iterations),
    )
