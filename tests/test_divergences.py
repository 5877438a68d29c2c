"""f-divergences checked against numeric conjugates and closed forms."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.optimize import minimize_scalar

from torchrl_gofar.divergences import (
    _REGISTRY,
    KL,
    Chi2,
    FDivergence,
    available_divergences,
    get_divergence,
    register_divergence,
)

BUILTINS = ["chi2", "kl", "squared_hellinger", "jensen_shannon", "reverse_kl", "neyman_chi2"]
DOCS = Path(__file__).resolve().parents[1] / "docs" / "divergences.md"


def _interior_grid(div: FDivergence, n: int = 25) -> torch.Tensor:
    """Residuals inside the conjugate's domain and below the linear continuation."""
    hi = 3.0
    if math.isfinite(div.conjugate_domain_max):
        hi = min(hi, div._f_star_prime_inverse(50.0))  # ratios the numeric search covers
    return torch.linspace(-4.0, hi, n, dtype=torch.float64)


def _numeric_conjugate(div: FDivergence, y: float) -> tuple[float, float]:
    """sup_{x >= 0} x y - f(x) by bounded scalar search, with the x = 0 boundary."""

    def neg(x: float) -> float:
        return -(x * y - float(div.f(torch.tensor(x, dtype=torch.float64))))

    # the maximiser is f*'(y) <= max_ratio; search well beyond the interior grid's ratios
    res = minimize_scalar(neg, bounds=(0.0, 200.0), method="bounded", options={"xatol": 1e-10})
    candidates = [(-res.fun, res.x)]
    if math.isfinite(float(div.f(torch.tensor(0.0, dtype=torch.float64)))):
        candidates.append((-neg(0.0), 0.0))
    return max(candidates)


@pytest.mark.parametrize("name", BUILTINS)
def test_conjugate_matches_numeric_sup(name):
    div = get_divergence(name)
    for y in _interior_grid(div).tolist():
        value, argmax = _numeric_conjugate(div, y)
        y_t = torch.tensor(y, dtype=torch.float64)
        assert float(div.f_star(y_t)) == pytest.approx(value, abs=1e-6, rel=1e-6), y
        assert float(div.f_star_prime(y_t)) == pytest.approx(argmax, abs=1e-4, rel=1e-4), y


@pytest.mark.parametrize("name", BUILTINS)
def test_f_star_prime_is_the_derivative(name):
    div = get_divergence(name)
    # interior points and points in the linear continuation past y_edge
    y = torch.cat([_interior_grid(div), torch.tensor([5.0, 50.0], dtype=torch.float64)])
    y = y.clone().requires_grad_(True)
    (grad,) = torch.autograd.grad(div.f_star(y).sum(), y)
    torch.testing.assert_close(grad, div.f_star_prime(y.detach()), rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize("name", BUILTINS)
def test_fenchel_young(name):
    div = get_divergence(name)
    g = torch.Generator().manual_seed(0)
    x = torch.rand(2000, generator=g, dtype=torch.float64) * 5
    y = _interior_grid(div, 2000)[torch.randperm(2000, generator=g)]
    # f(x) + f*(y) >= x y for every pair, with equality at x = f*'(y)
    assert (div.f(x) + div.f_star(y) - x * y >= -1e-9).all()
    x_star = div.f_star_prime(y)
    torch.testing.assert_close(div.f(x_star) + div.f_star(y), x_star * y, rtol=1e-7, atol=1e-7)


@pytest.mark.parametrize("name", BUILTINS)
def test_generator_basics(name):
    div = get_divergence(name)
    one = torch.tensor(1.0, dtype=torch.float64)
    assert float(div.f(one)) == pytest.approx(0.0, abs=1e-12)
    x = torch.linspace(0.05, 6, 200, dtype=torch.float64)
    fx = div.f(x)
    second_diff = fx[2:] - 2 * fx[1:-1] + fx[:-2]
    assert (second_diff >= -1e-12).all(), "f must be convex"
    with pytest.raises(ValueError, match="x >= 0"):
        div.f(torch.tensor([0.5, -0.1]))


@pytest.mark.parametrize("name", BUILTINS + ["chi2_paper"])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_finite_for_any_finite_input(name, dtype):
    div = get_divergence(name)
    big = torch.finfo(dtype).max
    values = [-big, -1e30, -1e6, -10.0, -1.0, 0.0, 0.3, 0.69, 0.999, 1.0, 2.0, 1e6, 1e30, big]
    y = torch.tensor(values, dtype=dtype, requires_grad=True)
    assert torch.isfinite(y).all()
    fs = div.f_star(y)
    ratio = div.f_star_prime(y)
    assert torch.isfinite(fs).all() and torch.isfinite(ratio).all()
    assert (ratio >= 0).all()
    (grad,) = torch.autograd.grad(fs.sum(), y)
    assert not torch.isnan(grad).any()
    assert torch.isfinite(div.dual_term(y)).all()
    assert torch.isfinite(div.density_ratio(y)).all()
    assert torch.isfinite(div.f(torch.tensor([0.0, 1e-30, 1.0, 1e30], dtype=dtype))).all()


@pytest.mark.parametrize("name", BUILTINS)
def test_conjugate_convex_and_ratio_monotone(name):
    div = get_divergence(name)
    hi = div.y_edge + 3 if math.isfinite(div.y_edge) else 4.0
    y = torch.linspace(-6, hi, 4001, dtype=torch.float64)
    fs = div.f_star(y)
    assert (fs[2:] - 2 * fs[1:-1] + fs[:-2] >= -1e-12 * fs.abs().max()).all()
    r = div.f_star_prime(y)
    assert (r[1:] - r[:-1] >= -1e-12).all()


@pytest.mark.parametrize(
    "name", ["squared_hellinger", "jensen_shannon", "reverse_kl", "neyman_chi2"]
)
def test_linear_continuation_past_the_domain(name):
    div = get_divergence(name, max_ratio=100.0)
    edge = div.y_edge
    assert edge < div.conjugate_domain_max
    assert float(div.f_star_prime(torch.tensor(edge - 1e-9, dtype=torch.float64))) == pytest.approx(
        100.0, rel=1e-5
    )
    y = torch.tensor([edge + 0.5, edge + 10.0], dtype=torch.float64)
    f_edge = float(div.f_star(torch.tensor(edge, dtype=torch.float64)))
    torch.testing.assert_close(div.f_star(y), f_edge + 100.0 * (y - edge))
    torch.testing.assert_close(div.f_star_prime(y), torch.full_like(y, 100.0))


def test_chi2_forms():
    y = torch.tensor([-3.0, -1.0, 0.0, 2.0], dtype=torch.float64)
    exact, paper = Chi2(), get_divergence("chi2_paper")
    torch.testing.assert_close(exact.f_star(y), 0.5 * (y + 1).clamp(min=0) ** 2 - 0.5)
    torch.testing.assert_close(paper.f_star(y), 0.5 * (y + 1) ** 2)
    # both forms weight the policy by the density ratio max(0, y + 1) (eq. 46)
    for div in (exact, paper):
        torch.testing.assert_close(div.f_star_prime(y), (y + 1).clamp(min=0))
    with pytest.raises(ValueError, match="form"):
        Chi2(form="clipped")


def test_kl_normalised_dual_is_stable_log_mean_exp():
    kl = KL()
    y = torch.tensor([0.3, -1.2, 2.0, 0.0], dtype=torch.float64)
    assert float(kl.dual_term(y)) == pytest.approx(math.log(np.mean(np.exp(y.numpy()))))
    # residuals where exp overflows even float64: compare with the shifted formula
    y_big = torch.tensor([1000.0, 999.0, -5.0], dtype=torch.float32)
    expected = 1000.0 + math.log(np.mean(np.exp(np.array([0.0, -1.0, -1005.0]))))
    assert float(kl.dual_term(y_big)) == pytest.approx(expected, rel=1e-6)
    ratio = kl.density_ratio(y_big)
    assert torch.isfinite(ratio).all()
    assert float(ratio.mean()) == pytest.approx(1.0, rel=1e-4)  # float32
    torch.testing.assert_close(ratio, 3 * torch.softmax(y_big, 0))
    # weighted expectation, as in the tabular dual E_{d^O}
    w = torch.tensor([0.2, 0.5, 0.3], dtype=torch.float64)
    yw = torch.tensor([1.0, -2.0, 0.5], dtype=torch.float64)
    assert float(kl.dual_term(yw, w)) == pytest.approx(math.log(float((w * yw.exp()).sum())))
    assert float((w * kl.density_ratio(yw, w)).sum()) == pytest.approx(1.0)
    # any batch shape
    assert kl.dual_term(torch.randn(4, 5, 1)).shape == ()


def test_kl_unnormalised_is_per_sample_conjugate():
    kl = get_divergence("kl", normalized=False)
    y = torch.tensor([-1.0, 0.0, 1.0], dtype=torch.float64)
    assert float(kl.dual_term(y)) == pytest.approx(float(torch.exp(y - 1).mean()))
    torch.testing.assert_close(kl.density_ratio(y), torch.exp(y - 1))


def test_dual_term_weighted_mean():
    div = get_divergence("chi2")
    y = torch.tensor([[-2.0, 0.5], [1.0, 3.0]], dtype=torch.float64)
    w = torch.tensor([[1.0, 2.0], [0.0, 1.0]], dtype=torch.float64)
    expected = float((div.f_star(y) * w).sum() / w.sum())
    assert float(div.dual_term(y, w)) == pytest.approx(expected)
    assert float(div.dual_term(y)) == pytest.approx(float(div.f_star(y).mean()))


def test_registry_names_and_errors():
    names = available_divergences()
    for n in BUILTINS + ["chi2_paper", "pearson", "js", "hellinger", "rkl", "neyman"]:
        assert n in names
    assert isinstance(get_divergence("Jensen-Shannon"), FDivergence)
    assert get_divergence("KL").name == "kl"
    inst = Chi2()
    assert get_divergence(inst) is inst
    with pytest.raises(ValueError, match="Unknown f-divergence 'nope'.*chi2"):
        get_divergence("nope")
    with pytest.raises(ValueError, match="already registered"):
        register_divergence("kl", Chi2)
    with pytest.raises(TypeError):
        get_divergence(3)
    with pytest.raises(ValueError, match="max_ratio"):
        get_divergence("js", max_ratio=0)


def _docs_code_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", DOCS.read_text(), flags=re.S)


def test_docs_example_registers_a_working_divergence():
    """The 'add your own divergence' page runs as written and its math is right."""
    blocks = _docs_code_blocks()
    assert blocks, "docs/divergences.md has no python example"
    before = set(_REGISTRY)
    try:
        namespace: dict = {}
        for block in blocks:
            exec(compile(block, str(DOCS), "exec"), namespace)
        added = set(_REGISTRY) - before
        assert "triangular" in added
        div = get_divergence("triangular")
        assert namespace["report"].ok  # the docs' check_divergence call
        for y in _interior_grid(div).tolist():
            value, argmax = _numeric_conjugate(div, y)
            y_t = torch.tensor(y, dtype=torch.float64)
            assert float(div.f_star(y_t)) == pytest.approx(value, abs=1e-6)
            assert float(div.f_star_prime(y_t)) == pytest.approx(argmax, abs=1e-4)
    finally:
        for key in set(_REGISTRY) - before:
            del _REGISTRY[key]


@pytest.mark.parametrize("name", BUILTINS)
def test_check_divergence_passes_every_builtin_and_agrees_with_scipy(name):
    from torchrl_gofar.divergences import check_divergence, numeric_conjugate

    report = check_divergence(name)
    assert report.ok and report.failures == []
    div = get_divergence(name)
    y = _interior_grid(div, 9)
    value, argmax = numeric_conjugate(div, y)  # the helper's own search against SciPy's
    for yi, v, a in zip(y.tolist(), value.tolist(), argmax.tolist(), strict=True):
        ref_value, ref_argmax = _numeric_conjugate(div, yi)
        assert v == pytest.approx(ref_value, abs=1e-6) and a == pytest.approx(ref_argmax, abs=1e-4)


def test_check_divergence_catches_wrong_math_and_reports_flat_conjugates():
    from torchrl_gofar.divergences import DivergenceCheckError, check_divergence

    class WrongSlope(Chi2):  # f*' off by 10%: not the derivative, not the maximiser
        def _f_star_prime(self, y):
            return super()._f_star_prime(y) * 1.1

    class NotConvex(KL):  # f*(y) + sin(y): the conjugate is wrong and not convex
        def _f_star(self, y):
            return super()._f_star(y) + torch.sin(3 * y)

    with pytest.raises(DivergenceCheckError, match="not the derivative"):
        check_divergence(WrongSlope())
    report = check_divergence(NotConvex(normalized=False), raise_on_failure=False)
    assert not report.ok and any("numeric sup" in f for f in report.failures)
    assert any("not convex" in f for f in report.failures)
    # the exact chi^2 gives zero weight to every residual below -1: 3/7 of [-4, 3]
    chi2 = check_divergence("chi2")
    assert chi2.zero_weight_fraction == pytest.approx(3 / 7, abs=0.01)
    assert -1.05 < chi2.flat_below <= -1.0
    assert check_divergence("kl").flat_below is None
    assert not check_divergence("chi2_paper", raise_on_failure=False).ok


def test_a_divergence_from_the_users_own_module_reaches_the_recipe(tmp_path, monkeypatch):
    (tmp_path / "my_divs.py").write_text(
        "from torchrl_gofar.divergences import Chi2\n"
        "class HalfChi2(Chi2):\n"
        "    def _f(self, x):\n"
        "        return 0.25 * (x - 1) ** 2\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    from torchrl_gofar.divergences import get_divergence
    from torchrl_gofar.training import ConfigError, resolve_config

    div = get_divergence("my_divs:HalfChi2")
    assert type(div).__name__ == "HalfChi2"
    cfg = resolve_config({"algorithm": {"name": "gofar", "divergence": "my_divs:HalfChi2"}})
    assert cfg["algorithm"]["divergence"] == "my_divs:HalfChi2"
    with pytest.raises(ConfigError, match="Unknown f-divergence 'nope'"):
        resolve_config({"algorithm": {"name": "gofar", "divergence": "nope"}})
    with pytest.raises(ValueError, match="no FDivergence named"):
        get_divergence("my_divs:Missing")


def test_public_kl_is_the_unstable_form_of_the_public_code():
    """``kl_public``: log(mean(exp(y))) without max-shift and unnormalised exp(y) weights."""
    public, stable = get_divergence("kl_public"), get_divergence("kl")
    assert get_divergence("kl_unstable").name == "kl_public"
    y = torch.linspace(-3.0, 4.0, 50, dtype=torch.float64)
    w = torch.rand(50, dtype=torch.float64) + 0.1
    # the same dual as the stable log-mean-exp where nothing overflows, weighted or not
    assert float(public.dual_term(y)) == pytest.approx(float(stable.dual_term(y)), rel=1e-12)
    assert float(public.dual_term(y, w)) == pytest.approx(float(stable.dual_term(y, w)), rel=1e-12)
    assert float(public.dual_term(y)) == pytest.approx(math.log(float(torch.exp(y).mean())))
    # per-sample exp(y), not normalised by the batch (the public code's weights)
    torch.testing.assert_close(public.density_ratio(y), torch.exp(y))
    # one residual past ~88.7 in float32: the public form overflows, the stable one does not
    big = torch.tensor([0.0, 1.0, 100.0])
    assert math.isinf(float(public.dual_term(big)))
    assert math.isfinite(float(stable.dual_term(big)))


def test_the_schemas_list_of_builtin_divergences_is_the_registry():
    """The recipe refuses a misspelled name before torch loads, from this list."""
    import ast
    import subprocess
    import sys

    from torchrl_gofar.training.schema import BUILTIN_DIVERGENCES

    # a fresh interpreter: other tests register divergences of their own in this one
    code = "from torchrl_gofar.divergences import available_divergences as a; print(a())"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert sorted(BUILTIN_DIVERGENCES) == sorted(ast.literal_eval(out.stdout))
