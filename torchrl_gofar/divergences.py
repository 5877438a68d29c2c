"""f-divergences for the GoFAR dual (appendix A.1 and C.2 of the paper).

GoFAR regularises the policy's state-action occupancy ``d`` towards the data's
``d^O`` with an f-divergence ``D_f(d || d^O) = E_{d^O}[f(d / d^O)]``. The dual
problem only needs the Fenchel conjugate of ``f`` restricted to density ratios
``x >= 0``::

    f*(y)  = sup_{x >= 0} x * y - f(x)
    f*'(y) = argmax of the above = d*(s, a; g) / d^O(s, a; g)  (never negative)

Every divergence here is an :class:`FDivergence`. Subclasses implement ``_f``,
``_f_star`` and ``_f_star_prime`` on their natural domains; the public methods
add what every divergence needs:

* ``f`` refuses negative density ratios with a clear error;
* ``f_star`` / ``f_star_prime`` never return NaN or inf for finite input. Where
  the conjugate is only finite on ``y < y_sup`` (squared Hellinger,
  Jensen-Shannon, reverse KL, Neyman chi^2), it is continued linearly past the
  point ``y_edge`` where the density ratio reaches ``max_ratio``: the
  continuation is convex, C^1, and its gradient (``max_ratio``) pushes the
  dual residual back into the domain. Values that overflow the dtype saturate
  at its largest finite value, and so do gradients: where a subclass's
  ``_f_star`` overflows (``y ** 3`` at ``1e30``), it is evaluated at a harmless
  point instead and the gradient is the saturated ``f*'``, never the NaN of a
  clamp after an overflow, so a subclass need not clamp its own input;
* ``dual_term`` is the expectation the GoFAR value loss minimises and
  ``density_ratio`` the policy weight; KL overrides both with the normalised
  (log-mean-exp / softmax) form of eq. 47-48.

Add a divergence by subclassing and registering it (see
``docs/divergences.md``)::

    @register_divergence("my_div")
    class MyDiv(FDivergence):
        def _f(self, x): ...
        def _f_star(self, y): ...
        def _f_star_prime(self, y): ...

and check it before training with it: :func:`check_divergence` runs, on any
:class:`FDivergence`, the checks every built-in passes in the test suite: the
conjugate against a numeric ``sup_x x y - f(x)`` (golden-section search, so no
SciPy), ``f*'`` against the autograd derivative of ``f*`` and against the
numeric maximiser, the Fenchel-Young inequality and its equality at
``x = f*'(y)``, convexity of ``f`` and ``f*``, ``f*'`` non-decreasing and
``>= 0``, ``f(1) = 0``, and finite values, ratios and gradients for any finite
residual in float32 and float64.

It also measures what decides whether a divergence can train a policy: the
fraction of residuals ``y`` on a standard grid whose policy weight ``f*'(y)``
is zero (at most ``zero_tol = 1e-6``: a flat part that leaves rounding residue
such as ``6e-8`` counts). A conjugate that is flat below some ``y`` (the exact
chi^2 is flat for ``y < -1``) gives those transitions no weight in the policy
regression, and a divergence flat over most of the residuals the value network
produces starves the policy: a user's alpha-divergence reached a 0.986
zero-weight fraction in training.
"""

from __future__ import annotations

import abc
import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import torch
from torch import Tensor

from torchrl_gofar._plugins import resolve_plugin

__all__ = [
    "FDivergence",
    "Chi2",
    "KL",
    "PublicKL",
    "SquaredHellinger",
    "JensenShannon",
    "ReverseKL",
    "NeymanChi2",
    "register_divergence",
    "get_divergence",
    "available_divergences",
    "check_divergence",
    "resolve_import_path",
    "DivergenceCheck",
    "DivergenceCheckError",
]


def _saturate(x: Tensor) -> Tensor:
    """Map +-inf to the dtype's largest finite values; NaN is left visible."""
    if not x.is_floating_point():
        return x
    big = torch.finfo(x.dtype).max
    return x.clamp(min=-big, max=big)


class _SaturateGrad(torch.autograd.Function):
    """The identity whose backward maps +-inf gradients to the dtype's largest finite values.

    The ``setup_context`` form with a generated vmap rule: ``StackedLoss`` maps the
    losses (and so every divergence) over stacked parameters with ``torch.vmap``.
    """

    generate_vmap_rule = True

    @staticmethod
    def forward(x: Tensor) -> Tensor:
        return x.view_as(x)

    @staticmethod
    def setup_context(ctx, inputs, output) -> None:
        pass

    @staticmethod
    def backward(ctx, grad: Tensor) -> Tensor:
        return _saturate(grad)


def _saturated_call(fn: Callable[[Tensor], Tensor], y: Tensor, safe: float, slope=None) -> Tensor:
    """``fn(y)`` with its values and its gradient saturated, without a host sync.

    Where ``fn`` overflows for a finite ``y`` (a user's ``y ** 3`` at ``1e30``), the
    value is the dtype's largest finite number of the overflow's sign and ``fn`` is
    evaluated at the harmless point ``safe`` instead, so its backward never
    multiplies a zero by an infinity (the NaN gradient of a clamp after an
    overflow); the gradient there is ``slope(y)`` (``f*'``, saturated) or zero.
    Elsewhere the value is ``fn(y)`` exactly, with its gradient saturated at the
    input: ``+-inf`` becomes the largest finite number, NaN stays visible.
    """
    if not y.is_floating_point():
        return fn(y)
    big = torch.finfo(y.dtype).max
    with torch.no_grad():
        probe = fn(y)
        over = torch.isfinite(y) & ~torch.isfinite(probe)
        sign = torch.where(probe.isnan(), torch.sign(y), torch.sign(probe))
    y_in = _SaturateGrad.apply(torch.where(over, torch.full_like(y, safe), y))
    out = _saturate(fn(y_in))
    if slope is None:
        at_overflow = torch.zeros_like(y)
    else:
        with torch.no_grad():
            s = _saturate(slope(torch.where(over, y, torch.full_like(y, safe))))
            s = torch.nan_to_num(s, nan=0.0)
        at_overflow = (y - y.detach()) * s  # zero, with the gradient s
    return torch.where(over, sign * big + at_overflow, out)


def _normalised_log_weights(y: Tensor, weight: Tensor | None) -> Tensor:
    """log of the sampling weights of each element, summing to one."""
    if weight is None:
        return torch.full_like(y, -math.log(y.numel()))
    weight = weight.expand_as(y)
    return torch.log(weight) - torch.log(weight.sum())


class FDivergence(abc.ABC):
    """An f-divergence together with the conjugate quantities GoFAR needs.

    Args:
        max_ratio: only used by divergences whose conjugate is finite on a
            half-line ``y < y_sup``: beyond the ``y_edge`` where
            ``f_star_prime(y_edge) == max_ratio`` the conjugate continues
            linearly with slope ``max_ratio``. Defaults to ``1e4``.

    Examples:
        >>> import torch
        >>> from torchrl_gofar.divergences import get_divergence
        >>> chi2 = get_divergence("chi2")
        >>> y = torch.tensor([-3.0, 0.0, 1.0])
        >>> chi2.f_star(y)
        tensor([-0.5000,  0.0000,  1.5000])
        >>> chi2.f_star_prime(y)  # density ratio d*/d^O
        tensor([0., 1., 2.])
    """

    #: registry name of the divergence (set by :func:`register_divergence`).
    name: str = ""
    #: supremum of the domain of the conjugate (``inf`` if finite everywhere).
    conjugate_domain_max: float = math.inf

    def __init__(self, *, max_ratio: float = 1e4) -> None:
        if not (max_ratio > 0 and math.isfinite(max_ratio)):
            raise ValueError(f"max_ratio must be a positive finite number, got {max_ratio}.")
        self.max_ratio = float(max_ratio)
        self.y_edge = math.inf
        if math.isfinite(self.conjugate_domain_max):
            self.y_edge = self._f_star_prime_inverse(self.max_ratio)
            # value at the edge in float64, so the continuation does not
            # depend on how close to the domain boundary a dtype can get.
            edge = torch.tensor(self.y_edge, dtype=torch.float64)
            self._f_star_edge = float(self._f_star(edge))

    # -- what a subclass implements -------------------------------------
    @abc.abstractmethod
    def _f(self, x: Tensor) -> Tensor:
        """The generator f on x >= 0."""

    @abc.abstractmethod
    def _f_star(self, y: Tensor) -> Tensor:
        """The conjugate on y < conjugate_domain_max."""

    @abc.abstractmethod
    def _f_star_prime(self, y: Tensor) -> Tensor:
        """The conjugate's derivative (the maximising x) on its domain."""

    def _f_star_prime_inverse(self, ratio: float) -> float:
        """The y at which f_star_prime(y) == ratio (bounded domains only)."""
        raise NotImplementedError(
            f"{type(self).__name__} has a bounded conjugate domain and must "
            "implement _f_star_prime_inverse."
        )

    # -- public API ------------------------------------------------------
    def f(self, x: Tensor) -> Tensor:
        """The generator ``f(x)`` for density ratios ``x >= 0``."""
        x = torch.as_tensor(x, dtype=torch.get_default_dtype()) if not torch.is_tensor(x) else x
        if bool((x < 0).any()):
            raise ValueError(
                f"{type(self).__name__}.f is defined for density ratios x >= 0; "
                f"got a minimum of {x.min().item():.4g}."
            )
        return _saturate(self._f(x))

    def f_star(self, y: Tensor) -> Tensor:
        """The Fenchel conjugate ``f*(y) = sup_{x >= 0} x y - f(x)``, elementwise.

        This is the per-sample dual term of the GoFAR value loss.
        """
        if math.isinf(self.y_edge):
            return _saturated_call(self._f_star, y, 0.0, slope=self._f_star_prime)
        inside, y_in = self._split_at_edge(y)
        linear = self._f_star_edge + self.max_ratio * (y - self.y_edge)
        safe = self.y_edge - 1.0
        value = _saturated_call(self._f_star, y_in, safe, slope=self._f_star_prime)
        return _saturate(torch.where(inside, value, linear))

    def f_star_prime(self, y: Tensor) -> Tensor:
        """``f*'(y)``: the optimal density ratio ``d*/d^O``, never negative."""
        if math.isinf(self.y_edge):
            return _saturated_call(self._f_star_prime, y, 0.0)
        inside, y_in = self._split_at_edge(y)
        value = _saturated_call(self._f_star_prime, y_in, self.y_edge - 1.0)
        return _saturate(torch.where(inside, value, self.max_ratio))

    def _split_at_edge(self, y: Tensor) -> tuple[Tensor, Tensor]:
        # Elements past the edge are evaluated at a harmless interior point so
        # that neither branch of torch.where produces inf/NaN (in the forward
        # pass or in its gradient).
        inside = y < self.y_edge
        return inside, torch.where(inside, y, torch.full_like(y, self.y_edge - 1.0))

    def dual_term(self, y: Tensor, weight: Tensor | None = None) -> Tensor:
        """``E_{d^O}[f*(y)]`` estimated from samples ``y`` (a scalar).

        Args:
            y: dual residuals ``R + gamma V(s') - V(s)`` of any shape.
            weight: optional non-negative sampling weights broadcastable to
                ``y`` (normalised internally); a plain mean when ``None``.
        """
        if weight is None:
            return _saturate(self.f_star(y).mean())
        weight = weight.expand_as(y)
        return _saturate((self.f_star(y) * weight).sum() / weight.sum())

    def density_ratio(self, y: Tensor, weight: Tensor | None = None) -> Tensor:
        """The policy-regression weight ``d*/d^O`` for each residual (elementwise).

        ``weight`` is accepted for normalised divergences (KL); the default
        per-sample ratio ignores it.
        """
        return self.f_star_prime(y)

    def __repr__(self) -> str:
        extra = f"max_ratio={self.max_ratio:g}" if math.isfinite(self.y_edge) else ""
        return f"{type(self).__name__}({extra})"


# -- registry -------------------------------------------------------------
_REGISTRY: dict[str, Callable[..., FDivergence]] = {}


def _canonical(name: str) -> str:
    return name.strip().lower().replace("-", "_").replace(" ", "_")


def register_divergence(
    name: str,
    factory: Callable[..., FDivergence] | None = None,
    *,
    aliases: tuple[str, ...] = (),
    overwrite: bool = False,
):
    """Register a divergence class (or factory) under ``name`` and ``aliases``.

    Usable as a decorator (``@register_divergence("my_div")``) or a call
    (``register_divergence("my_div", MyDiv)``). Names are case-insensitive and
    ``-``/``_``/space-insensitive. Registering an existing name raises unless
    ``overwrite=True``.
    """

    def _register(obj: Callable[..., FDivergence]) -> Callable[..., FDivergence]:
        for n in (name, *aliases):
            key = _canonical(n)
            if not key:
                raise ValueError("A divergence name must be a non-empty string.")
            if key in _REGISTRY and not overwrite and _REGISTRY[key] is not obj:
                raise ValueError(
                    f"An f-divergence named {key!r} is already registered "
                    f"({_REGISTRY[key]!r}); pass overwrite=True to replace it."
                )
            _REGISTRY[key] = obj
        if isinstance(obj, type) and "name" not in vars(obj):
            obj.name = _canonical(name)
        return obj

    return _register if factory is None else _register(factory)


def resolve_import_path(path: str) -> type[FDivergence] | FDivergence | functools.partial:
    """The object ``package.module:Name`` names, checked to be a divergence; nothing is called.

    It must be an :class:`FDivergence` subclass, an instance of one, or a
    ``functools.partial`` of a subclass; anything else (``tempfile:mkdtemp``,
    ``os:abort``, another class) is a ``ValueError`` before it could run. The
    module is found from the working directory too (:mod:`torchrl_gofar._plugins`).
    """
    return resolve_plugin(path, FDivergence, "f-divergence")


def _import_divergence(path: str) -> None:
    """Register ``package.module:Name`` (a divergence class or instance in the user's own code).

    This is how a divergence defined outside the library reaches the recipe:
    ``python recipes/train.py algorithm.divergence=mypkg.mydiv:Alpha3``.
    """
    obj = resolve_import_path(path)
    if isinstance(obj, FDivergence):
        instance = obj

        def factory(**kwargs) -> FDivergence:
            if kwargs:
                raise ValueError(f"{path} is an FDivergence instance: it takes no arguments.")
            return instance

        obj = factory
    elif isinstance(obj, type) and "name" not in vars(obj):
        obj.name = path
    _REGISTRY[path.strip()] = obj  # verbatim: Python names are case-sensitive


def available_divergences() -> list[str]:
    """All registered names (aliases included), sorted."""
    return sorted(_REGISTRY)


def get_divergence(name: str | FDivergence, **kwargs) -> FDivergence:
    """Build a registered divergence by name; an instance is returned as is.

    Raises:
        ValueError: for an unknown name, listing the registered ones.
    """
    if isinstance(name, FDivergence):
        if kwargs:
            raise ValueError("kwargs cannot be combined with an FDivergence instance.")
        return name
    if not isinstance(name, str):
        raise TypeError(f"Expected a divergence name or FDivergence, got {type(name).__name__}.")
    key = name.strip() if ":" in name else _canonical(name)
    if key not in _REGISTRY and ":" in name:
        _import_divergence(name)
    if key not in _REGISTRY:
        raise ValueError(
            f"Unknown f-divergence {name!r}. Registered: {', '.join(available_divergences())}; "
            "or give an import path 'package.module:ClassName'."
        )
    div = _REGISTRY[key](**kwargs)
    if not isinstance(div, FDivergence):
        raise TypeError(f"The factory registered as {key!r} returned {type(div).__name__}.")
    return div


# -- built-in divergences ---------------------------------------------------
@register_divergence("chi2", aliases=("chi_square", "chi_squared", "pearson", "pearson_chi2"))
class Chi2(FDivergence):
    r"""Pearson chi^2: ``f(x) = (x - 1)^2 / 2``; GoFAR's practical choice.

    Args:
        form: ``"exact"`` (default) is the conjugate on ``x >= 0``:
            ``f*(y) = max(0, y + 1)^2 / 2 - 1/2``. ``"paper"`` is the loss the
            paper (eq. 45) and the public code minimise, ``(y + 1)^2 / 2``: the
            conjugate over all real x (plus 1/2), which keeps pushing residuals
            below ``-1`` upwards. In both forms ``f_star_prime`` is the density
            ratio ``max(0, y + 1)`` of eq. 46, so in the paper form it is not
            the derivative of ``f_star`` for ``y < -1``.
    """

    def __init__(self, form: str = "exact", **kwargs) -> None:
        if form not in ("exact", "paper"):
            raise ValueError(f"Chi2 form must be 'exact' or 'paper', got {form!r}.")
        self.form = form
        super().__init__(**kwargs)

    def _f(self, x: Tensor) -> Tensor:
        return 0.5 * (x - 1) ** 2

    def _f_star(self, y: Tensor) -> Tensor:
        # bound the base so that neither the square nor its gradient overflows
        root_max = math.sqrt(torch.finfo(y.dtype).max)
        if self.form == "paper":
            return 0.5 * (y + 1).clamp(-root_max, root_max) ** 2
        return 0.5 * (y + 1).clamp(0, root_max) ** 2 - 0.5

    def _f_star_prime(self, y: Tensor) -> Tensor:
        return (y + 1).clamp(min=0)

    def __repr__(self) -> str:
        return f"Chi2(form={self.form!r})"


register_divergence("chi2_paper", functools.partial(Chi2, form="paper"))


@register_divergence("kl", aliases=("kullback_leibler",))
class KL(FDivergence):
    r"""Kullback-Leibler: ``f(x) = x log x``.

    Per sample, ``f*(y) = f*'(y) = exp(y - 1)``. Because ``d*`` must also be a
    probability distribution, the paper uses the normalised form (eq. 47-48):
    ``D*(y) = log E_{d^O}[exp y]`` and ``d*/d^O = exp(y) / E_{d^O}[exp y]``.

    Args:
        normalized: if ``True`` (default), :meth:`dual_term` is the log-mean-exp
            of eq. 47 (computed with a max-shift, so it is finite for any
            finite residuals) and :meth:`density_ratio` the self-normalised
            ``exp(y - log E[exp y])`` of eq. 48, which averages to one over the
            batch. If ``False``, both use the per-sample ``exp(y - 1)``.
    """

    def __init__(self, normalized: bool = True, **kwargs) -> None:
        self.normalized = bool(normalized)
        super().__init__(**kwargs)

    def _f(self, x: Tensor) -> Tensor:
        return torch.xlogy(x, x)

    def _f_star(self, y: Tensor) -> Tensor:
        # saturate before exp so that neither the value nor its gradient overflows
        return torch.exp((y - 1).clamp(max=math.log(torch.finfo(y.dtype).max)))

    def _f_star_prime(self, y: Tensor) -> Tensor:
        return self._f_star(y)

    def log_mean_exp(self, y: Tensor, weight: Tensor | None = None) -> Tensor:
        """``log E_w[exp y]`` over all elements of ``y``, computed stably."""
        return torch.logsumexp((y + _normalised_log_weights(y, weight)).flatten(), dim=0)

    def dual_term(self, y: Tensor, weight: Tensor | None = None) -> Tensor:
        if not self.normalized:
            return super().dual_term(y, weight)
        return self.log_mean_exp(y, weight)

    def density_ratio(self, y: Tensor, weight: Tensor | None = None) -> Tensor:
        if not self.normalized:
            return super().density_ratio(y, weight)
        # shift by the max first: y - log_mean_exp(y) would lose the small
        # differences between large residuals to rounding
        z = y - y.detach().max()
        return _saturate(torch.exp(z - self.log_mean_exp(z, weight)))

    def __repr__(self) -> str:
        return f"KL(normalized={self.normalized})"


@register_divergence("kl_public", aliases=("kl_unstable",))
class PublicKL(KL):
    r"""KL as the public GoFAR code computes it: the paper's numerically unstable form.

    ``dual_term`` is ``log(mean(exp(y)))`` with no max-shift (eq. 47 written
    directly), which is ``inf`` as soon as one residual exceeds ~88.7 in
    float32, and ``density_ratio`` is the unnormalised ``exp(y)`` (the public
    code clips it at 10: ``gofar_kl``'s ``max_weight``). Equal to
    :class:`KL`'s dual for moderate residuals; kept for the ablation the paper
    reports as collapsing ("GoFAR (KL) collapses due to the use of an unstable
    f-divergence", table 7): ``python recipes/train.py algorithm=gofar_kl
    algorithm.divergence=kl_public``. Use :class:`KL` otherwise.
    """

    def __init__(self, **kwargs) -> None:
        super().__init__(normalized=True, **kwargs)

    def dual_term(self, y: Tensor, weight: Tensor | None = None) -> Tensor:
        if weight is None:
            return torch.log(torch.exp(y).mean())
        weight = weight.expand_as(y)
        return torch.log((torch.exp(y) * weight).sum() / weight.sum())

    def density_ratio(self, y: Tensor, weight: Tensor | None = None) -> Tensor:
        return torch.exp(y)

    def __repr__(self) -> str:
        return "PublicKL()"


@register_divergence("squared_hellinger", aliases=("hellinger",))
class SquaredHellinger(FDivergence):
    r"""Squared Hellinger: ``f(x) = (sqrt(x) - 1)^2``.

    ``f*(y) = y / (1 - y)`` and ``f*'(y) = 1 / (1 - y)^2`` on ``y < 1``.
    """

    conjugate_domain_max = 1.0

    def _f(self, x: Tensor) -> Tensor:
        return (torch.sqrt(x) - 1) ** 2

    def _f_star(self, y: Tensor) -> Tensor:
        return y / (1 - y)

    def _f_star_prime(self, y: Tensor) -> Tensor:
        return (1 - y).reciprocal().square()

    def _f_star_prime_inverse(self, ratio: float) -> float:
        return 1.0 - 1.0 / math.sqrt(ratio)


@register_divergence("jensen_shannon", aliases=("js",))
class JensenShannon(FDivergence):
    r"""Jensen-Shannon (the f-GAN convention, twice the JS divergence).

    ``f(x) = x log x - (x + 1) log((x + 1) / 2)``,
    ``f*(y) = -log(2 - exp y)`` and ``f*'(y) = exp(y) / (2 - exp y)`` on
    ``y < log 2``.
    """

    conjugate_domain_max = math.log(2.0)

    def _f(self, x: Tensor) -> Tensor:
        return torch.xlogy(x, x) - torch.xlogy(x + 1, (x + 1) / 2)

    def _f_star(self, y: Tensor) -> Tensor:
        return -torch.log(2 - torch.exp(y))

    def _f_star_prime(self, y: Tensor) -> Tensor:
        e = torch.exp(y)
        return e / (2 - e)

    def _f_star_prime_inverse(self, ratio: float) -> float:
        return math.log(2.0 * ratio / (1.0 + ratio))


@register_divergence("reverse_kl", aliases=("rkl", "reverse_kullback_leibler"))
class ReverseKL(FDivergence):
    r"""Reverse KL: ``f(x) = -log x`` (``f(0)`` saturates to the dtype maximum).

    ``f*(y) = -1 - log(-y)`` and ``f*'(y) = -1 / y`` on ``y < 0``.
    """

    conjugate_domain_max = 0.0

    def _f(self, x: Tensor) -> Tensor:
        return -torch.log(x)

    def _f_star(self, y: Tensor) -> Tensor:
        return -1 - torch.log(-y)

    def _f_star_prime(self, y: Tensor) -> Tensor:
        return -y.reciprocal()

    def _f_star_prime_inverse(self, ratio: float) -> float:
        return -1.0 / ratio


@register_divergence("neyman_chi2", aliases=("neyman",))
class NeymanChi2(FDivergence):
    r"""Neyman chi^2: ``f(x) = (1 - x)^2 / x`` (``f(0)`` saturates).

    ``f*(y) = 2 - 2 sqrt(1 - y)`` and ``f*'(y) = 1 / sqrt(1 - y)`` on ``y < 1``.
    """

    conjugate_domain_max = 1.0

    def _f(self, x: Tensor) -> Tensor:
        return (1 - x) ** 2 / x

    def _f_star(self, y: Tensor) -> Tensor:
        return 2 - 2 * torch.sqrt(1 - y)

    def _f_star_prime(self, y: Tensor) -> Tensor:
        return torch.rsqrt(1 - y)

    def _f_star_prime_inverse(self, ratio: float) -> float:
        return 1.0 - 1.0 / ratio**2


# -- checks of a divergence -------------------------------------------------
# the checks every built-in passes in the test suite, for a user's own divergence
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
