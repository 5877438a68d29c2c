"""Checks a user can run on their own f-divergence before training with it.

:func:`check_divergence` runs, on any :class:`~torchrl_gofar.divergences.FDivergence`,
the checks every built-in passes in the test suite: the conjugate against a
numeric ``sup_x x y - f(x)`` (golden-section search, so no SciPy), ``f*'``
against the autograd derivative of ``f*`` and against the numeric maximiser,
the Fenchel-Young inequality and its equality at ``x = f*'(y)``, convexity of
``f`` and ``f*``, ``f*'`` non-decreasing and ``>= 0``, ``f(1) = 0``, and finite
values, ratios and gradients for any finite residual in float32 and float64.

It also measures what decides whether a divergence can train a policy: the
fraction of residuals ``y`` on a standard grid whose policy weight
``f*'(y)`` is zero (at most ``zero_tol = 1e-6``: a flat part that leaves rounding
residue such as ``6e-8`` counts). A conjugate that is flat below some ``y`` (the exact
chi^2 is flat for ``y < -1``) gives those transitions no weight in the policy
regression, and a divergence flat over most of the residuals the value network
produces starves the policy: a user's alpha-divergence reached a 0.986
zero-weight fraction in training.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch

from torchrl_gofar.divergences import FDivergence, get_divergence

__all__ = ["DivergenceCheck", "DivergenceCheckError", "check_divergence"]

_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0


class DivergenceCheckError(AssertionError):
    """A divergence failed one or more checks (the message lists each)."""


@dataclass
class DivergenceCheck:
    """What :func:`check_divergence` found.

    Attributes:
        name: the divergence's repr.
        failures: one line per failed check (empty: all passed).
        zero_weight_fraction: fraction of the residual grid ``[-4, 3]`` (or up
            to the conjugate's domain) where ``f*'(y)`` is zero (at most
            ``zero_tol``, default ``1e-6``).
        flat_below: the largest grid residual with zero weight (``None`` if none).
    """

    name: str
    failures: list[str] = field(default_factory=list)
    zero_weight_fraction: float = 0.0
    flat_below: float | None = None

    @property
    def ok(self) -> bool:
        return not self.failures


def _grid(div: FDivergence, n: int) -> torch.Tensor:
    """Residuals inside the conjugate's domain, below the linear continuation."""
    hi = 3.0
    if math.isfinite(div.conjugate_domain_max):
        hi = min(hi, div._f_star_prime_inverse(50.0))  # ratios the numeric search covers
    return torch.linspace(-4.0, hi, n, dtype=torch.float64)


def numeric_conjugate(
    div: FDivergence, y: torch.Tensor, x_max: float = 200.0, iters: int = 200
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(sup_{0 <= x <= x_max} x y - f(x), argmax)`` for each ``y``, by golden-section search.

    ``x y - f(x)`` is concave in ``x`` (``f`` is convex), so the search finds
    the maximum; the ``x = 0`` boundary is compared too, where ``f(0)`` is finite.
    """
    y = y.to(torch.float64)
    lo, hi = torch.zeros_like(y), torch.full_like(y, x_max)

    def value(x: torch.Tensor) -> torch.Tensor:
        return x * y - div.f(x)

    for _ in range(iters):
        a, b = hi - _GOLDEN * (hi - lo), lo + _GOLDEN * (hi - lo)
        left = value(a) > value(b)
        hi, lo = torch.where(left, b, hi), torch.where(left, lo, a)
    x = (lo + hi) / 2
    best = value(x)
    zero = value(torch.zeros_like(y))
    at_zero = torch.isfinite(zero) & (zero >= best)
    return torch.where(at_zero, zero, best), torch.where(at_zero, torch.zeros_like(x), x)


def _check_generator(div: FDivergence, out: list[str]) -> None:
    one = torch.tensor(1.0, dtype=torch.float64)
    if abs(float(div.f(one))) > 1e-10:
        out.append(f"f(1) = {float(div.f(one)):.3g}, must be 0")
    fx = div.f(torch.linspace(0.05, 6, 200, dtype=torch.float64))
    if not bool((fx[2:] - 2 * fx[1:-1] + fx[:-2] >= -1e-12).all()):
        out.append("f is not convex on [0.05, 6]")


def _check_conjugate(div: FDivergence, n: int, out: list[str]) -> None:
    y = _grid(div, n)
    value, argmax = numeric_conjugate(div, y)
    bad = ~torch.isclose(div.f_star(y), value, rtol=1e-6, atol=1e-6)
    if bad.any():
        out.append(f"f*(y) differs from the numeric sup at y = {y[bad][:3].tolist()}")
    bad = ~torch.isclose(div.f_star_prime(y), argmax, rtol=1e-4, atol=1e-4)
    if bad.any():
        out.append(f"f*'(y) differs from the numeric maximiser at y = {y[bad][:3].tolist()}")
    yg = torch.cat([y, torch.tensor([5.0, 50.0], dtype=torch.float64)]).requires_grad_(True)
    (grad,) = torch.autograd.grad(div.f_star(yg).sum(), yg)
    bad = ~torch.isclose(grad, div.f_star_prime(yg.detach()), rtol=1e-6, atol=1e-8)
    if bad.any():
        out.append(f"f*' is not the derivative of f* at y = {yg.detach()[bad][:3].tolist()}")


def _check_fenchel_young(div: FDivergence, n: int, out: list[str]) -> None:
    g = torch.Generator().manual_seed(0)
    x = torch.rand(n, generator=g, dtype=torch.float64) * 5
    y = _grid(div, n)[torch.randperm(n, generator=g)]
    if not bool((div.f(x) + div.f_star(y) - x * y >= -1e-9).all()):
        out.append("Fenchel-Young f(x) + f*(y) >= x y fails")
    x_star = div.f_star_prime(y)
    if not torch.allclose(div.f(x_star) + div.f_star(y), x_star * y, rtol=1e-7, atol=1e-7):
        out.append("Fenchel-Young equality at x = f*'(y) fails")


def _check_shape(div: FDivergence, out: list[str]) -> None:
    hi = div.y_edge + 3 if math.isfinite(div.y_edge) else 4.0
    y = torch.linspace(-6, hi, 4001, dtype=torch.float64)
    fs = div.f_star(y)
    if not bool((fs[2:] - 2 * fs[1:-1] + fs[:-2] >= -1e-12 * fs.abs().max()).all()):
        out.append("f* is not convex")
    r = div.f_star_prime(y)
    if not bool((r[1:] - r[:-1] >= -1e-12).all()):
        out.append("f*' (the policy weight) is not non-decreasing")


def _first_bad(name: str, values: torch.Tensor, at: torch.Tensor, var: str, dtype) -> str | None:
    """``"f*(y) is inf at y = 1e+30 (float32)"`` for the first non-finite (or negative) value."""
    bad = ~torch.isfinite(values)
    what = "non-finite"
    if not bool(bad.any()) and name in ("f*'(y)", "density_ratio(y)"):
        bad, what = values < 0, "negative"
    if not bool(bad.any()):
        return None
    i = int(bad.nonzero()[0])
    value = float(values[i])
    kind = f"negative ({value:.4g})" if what == "negative" else str(value)
    return f"{name} is {kind} at {var} = {float(at[i]):.4g} ({str(dtype).removeprefix('torch.')})"


def _check_finite(div: FDivergence, out: list[str]) -> None:
    """Every term finite (and the ratios >= 0) for finite input; a failure names the term
    and the input: ``the gradient of f*(y) is nan at y = 1e+30 (float32)``."""
    for dtype in (torch.float32, torch.float64):
        big = torch.finfo(dtype).max
        values = [-big, -1e30, -1e6, -10.0, -1.0, 0.0, 0.3, 0.69, 0.999, 1.0, 2.0, 1e6, 1e30, big]
        y = torch.tensor(values, dtype=dtype, requires_grad=True)
        x = torch.tensor([0.0, 1e-30, 0.5, 1.0, 2.0, 1e6], dtype=dtype)  # density ratios
        fs, ratio = div.f_star(y), div.f_star_prime(y)
        (grad,) = torch.autograd.grad(fs.sum(), y)
        y = y.detach()
        terms = [
            ("f(x)", div.f(x), x, "x"),
            ("f*(y)", fs.detach(), y, "y"),
            ("f*'(y)", ratio.detach(), y, "y"),
            ("the gradient of f*(y)", grad, y, "y"),
            ("density_ratio(y)", div.density_ratio(y).detach(), y, "y"),
        ]
        found = [_first_bad(n, v, a, var, dtype) for n, v, a, var in terms]
        dual = div.dual_term(y)
        if not bool(torch.isfinite(dual).all()):
            found.append(f"dual_term(y) is {float(dual)} over the residuals {values} ({dtype})")
        out.extend(f for f in found if f is not None)


#: policy weights at most this are counted as zero: a conjugate whose flat part leaves
#: rounding residue (6e-8) is as flat as one that gives exact zeros
ZERO_WEIGHT_TOL = 1e-6


def check_divergence(
    div: FDivergence | str,
    *,
    n: int = 201,
    raise_on_failure: bool = True,
    zero_tol: float = ZERO_WEIGHT_TOL,
) -> DivergenceCheck:
    """Run the built-ins' checks on ``div`` (an instance or a registered name).

    Args:
        div: the divergence.
        n: grid size for the conjugate and Fenchel-Young checks.
        raise_on_failure: raise :class:`DivergenceCheckError` listing every
            failed check (default); ``False`` returns the report instead.
        zero_tol: a policy weight ``f*'(y) <= zero_tol`` counts as zero in
            ``zero_weight_fraction`` / ``flat_below`` (default ``1e-6``: rounding
            residue on a flat part still is a flat part).

    Returns:
        :class:`DivergenceCheck`, with the zero-weight fraction (a value near 1
        means the policy regression would see almost no weight; see the module
        docstring).

    Examples:
        >>> from torchrl_gofar.divergences import check_divergence
        >>> report = check_divergence("chi2")  # the exact conjugate: flat for y < -1
        >>> report.ok, round(report.zero_weight_fraction, 2), round(report.flat_below, 1)
        (True, 0.43, -1.0)
        >>> check_divergence("kl").zero_weight_fraction  # exp(y): never exactly 0
        0.0
    """
    div = get_divergence(div) if isinstance(div, str) else div
    failures: list[str] = []
    checks = {
        "generator": lambda: _check_generator(div, failures),
        "conjugate": lambda: _check_conjugate(div, n, failures),
        "Fenchel-Young": lambda: _check_fenchel_young(div, max(n, 200), failures),
        "shape": lambda: _check_shape(div, failures),
        "finite": lambda: _check_finite(div, failures),
    }
    for what, check in checks.items():
        try:
            check()
        except (ValueError, RuntimeError) as err:  # e.g. f*' < 0 fed back into f
            failures.append(f"{what} check raised {type(err).__name__}: {err}")
    y = _grid(div, n)
    zero = div.f_star_prime(y).abs() <= zero_tol
    report = DivergenceCheck(
        name=repr(div),
        failures=failures,
        zero_weight_fraction=float(zero.double().mean()),
        flat_below=float(y[zero].max()) if bool(zero.any()) else None,
    )
    if failures and raise_on_failure:
        raise DivergenceCheckError(f"{report.name}: " + "; ".join(failures))
    return report
