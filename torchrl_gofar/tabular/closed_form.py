r"""Closed-form GoFAR for tabular MDPs with the chi^2 divergence (appendix D).

With ``f(x) = (x - 1)^2 / 2`` and the conjugate taken over all real ``x`` (the
"paper" form of :class:`~torchrl_gofar.divergences.Chi2`), the dual (eq. 49-50)
is an unconstrained quadratic in ``V``::

    J(V) = (1 - gamma) mu0^T V + 1/2 (B R + gamma T V - B V + 1)^T D (B R + gamma T V - B V + 1)

with ``T[(s, a), s'] = P[s, a, s']``, ``B[(s, a), s] = 1`` and
``D = diag(d_O)``. Setting its gradient to zero, with ``M = gamma T - B``::

    (M^T D M) V* = (gamma - 1) mu0 - M^T D (1 + B R)                      (eq. 51)
    d*(s, a)     = d_O(s, a) (R(s) + gamma (T V*)(s, a) - V*(s) + 1)         (eq. 52)
    pi*(a | s)   = max(0, d*(s, a)) / sum_a' max(0, d*(s, a'))               (eq. 53, corrected)

Eq. 53 in the paper drops the ``+1`` of eq. 52; the policy here is ``d*``
normalised over actions. Because the conjugate is taken over all real ``x``,
``d*`` can be negative; it is returned unclipped (it then satisfies the Bellman
flow constraints exactly, as the stationarity condition
``(1 - gamma) mu0 + M^T d* = 0`` says, and sums to one), and the policy clips the negative mass
to zero before normalising, as ``max(0, .)`` in eq. 46. States whose clipped
mass is zero get the uniform policy. For the exact ``x >= 0`` chi^2 problem
(no closed form) use :func:`torchrl_gofar.tabular.gofar_tabular_dual`.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from torchrl_gofar.tabular.mdp import (
    Array,
    _out,
    _prepare_gofar_inputs,
    policy_from_occupancy,
)

__all__ = ["ClosedFormSolution", "gofar_closed_form"]


class ClosedFormSolution(NamedTuple):
    """Result of :func:`gofar_closed_form` (arrays of the caller's kind).

    Attributes:
        value: ``V*`` ``[X]`` (eq. 51).
        occupancy: ``d*`` ``[X, A]`` (eq. 52, with the ``+1``; unclipped, so
            possibly negative).
        policy: ``pi*`` ``[X, A]``, ``max(0, d*)`` normalised over actions
            (uniform where that mass is zero).
        residual: ``y(s, a) = R(s) + gamma sum_s' P[s, a, s'] V*(s') - V*(s)``.
        objective: the dual objective ``J(V*)`` (a Python float).
    """

    value: Array
    occupancy: Array
    policy: Array
    residual: Array
    objective: float


def gofar_closed_form(
    P: Array,
    d_O: Array,
    mu0: Array,
    R: Array,
    gamma: float,
    *,
    rcond: float | None = None,
) -> ClosedFormSolution:
    """Solve the tabular chi^2 GoFAR dual in closed form (eq. 51-53).

    Args:
        P: ``[X, A, X]`` transition probabilities of the (goal-augmented) MDP.
        d_O: ``[X, A]`` data occupancy, non-negative, summing to 1.
        mu0: ``[X]`` initial state distribution.
        R: ``[X]`` reward ``R(s; g)`` (must be finite).
        gamma: discount, ``0 <= gamma < 1``.
        rcond: ``M^T D M`` counts as singular when its smallest eigenvalue is
            at most ``rcond`` times its largest; default ``X * eps(float64)``.

    Returns:
        A :class:`ClosedFormSolution`. Arrays are numpy when no input is a
        torch tensor, else tensors on the first tensor input's device and
        dtype. All computation is in float64.

    Raises:
        ValueError: for inconsistent shapes, a non-stochastic ``P``, negative
            or unnormalised ``d_O``/``mu0``, a non-finite ``R``, ``gamma``
            outside ``[0, 1)``, or a singular ``M^T D M`` (the data do not cover
            enough of the MDP to pin ``V`` down).

    Example:
        >>> import numpy as np
        >>> P = np.array([[[1.0, 0.0], [0.0, 1.0]],   # state 0: stay / go to 1
        ...               [[0.0, 1.0], [0.0, 1.0]]])  # state 1: absorbing
        >>> d_O = np.full((2, 2), 0.25)
        >>> sol = gofar_closed_form(P, d_O, np.array([1.0, 0.0]), np.array([0.0, 1.0]), 0.5)
        >>> sol.value.round(4)
        array([0.5455, 2.3636])
        >>> sol.policy.round(4)  # state 0 leans towards the rewarding state 1
        array([[0.3077, 0.6923],
               [0.5   , 0.5   ]])
    """
    P_, d, mu0_, R_, gamma, kind = _prepare_gofar_inputs(P, d_O, mu0, R, gamma)
    X, A, _ = P_.shape

    # H = M^T D M = sum_{s,a} d(s,a) m_sa m_sa^T with m_sa = gamma P[s,a,:] - e_s,
    # assembled from P and d_O without forming T, B or D (sizes XA x X, XA x XA).
    PD = P_ * d[..., None]  # d(s,a) P[s,a,s']
    H = gamma**2 * torch.einsum("sax,say->xy", PD, P_)
    C = PD.sum(1)  # C[s, s'] = sum_a d(s,a) P[s,a,s']
    H = H - gamma * (C + C.T)
    H = H + torch.diag(d.sum(1))
    H = 0.5 * (H + H.T)  # exact symmetry for eigvalsh

    # rhs = (gamma - 1) mu0 - M^T u with u = D (1 + B R)
    u = d * (1.0 + R_)[:, None]
    rhs = (gamma - 1.0) * mu0_ - gamma * torch.einsum("sa,sax->x", u, P_) + u.sum(1)

    # H is PSD; it is singular exactly when some V != 0 has zero residual change
    # on every covered (s, a), i.e. the data leave V underdetermined.
    eig = torch.linalg.eigvalsh(H)
    tol = (X * torch.finfo(torch.float64).eps if rcond is None else float(rcond)) * eig[-1]
    if eig[0] <= tol:
        uncovered = torch.nonzero(d.sum(1) == 0).flatten().tolist()
        hint = (
            f" States with no data: {uncovered[:20]}{'...' if len(uncovered) > 20 else ''}."
            if uncovered
            else ""
        )
        raise ValueError(
            "The GoFAR closed-form system M^T D M is singular (smallest eigenvalue "
            f"{eig[0].item():.3g}, largest {eig[-1].item():.3g}): the data occupancy d_O "
            "does not cover enough state-actions to determine V (insufficient coverage)." + hint
        )
    V = torch.linalg.solve(H, rhs)

    y = R_[:, None] + gamma * torch.einsum("sax,x->sa", P_, V) - V[:, None]
    d_star = d * (y + 1.0)
    objective = (1.0 - gamma) * (mu0_ @ V) + 0.5 * (d * (y + 1.0) ** 2).sum()
    return ClosedFormSolution(
        value=_out(V, kind),
        occupancy=_out(d_star, kind),
        policy=_out(policy_from_occupancy(d_star), kind),
        residual=_out(y, kind),
        objective=float(objective),
    )
