"""Tests for torchrl_gofar.tabular (appendix D of the GoFAR paper).

The checks are independent of the implementation where possible: the dual
objective is rebuilt from explicit T, B, D matrices, the flow constraints are
written out with loops, occupancies are checked against a truncated power
series, and a tiny MDP is solved with scipy.
"""

from __future__ import annotations

import doctest
import importlib

import numpy as np
import pytest
import torch
from scipy.optimize import minimize

from torchrl_gofar.divergences import get_divergence
from torchrl_gofar.tabular import (
    GridWorld,
    augmented_index,
    bellman_flow_residual,
    empirical_mdp,
    goal_augment,
    gofar_closed_form,
    gofar_tabular_dual,
    occupancy,
    policy_from_occupancy,
    solve_gridworld_example,
    split_augmented_index,
    tabular_dual_objective,
)


# -- helpers (written independently of the package) ----------------------------
def random_mdp(X=6, A=3, seed=0, reward_scale=1.0, sparse=False):
    rng = np.random.default_rng(seed)
    P = rng.dirichlet(np.full(X, 0.5), size=(X, A))
    if sparse:  # deterministic transitions
        P = np.eye(X)[rng.integers(X, size=(X, A))]
    d_O = rng.dirichlet(np.ones(X * A)).reshape(X, A)
    mu0 = rng.dirichlet(np.ones(X))
    R = reward_scale * rng.random(X)
    return P, d_O, mu0, R


def explicit_matrices(P):
    """T[(s,a), s'] = P[s,a,s'], B[(s,a), s] = 1, as dense matrices."""
    X, A, _ = P.shape
    T = np.zeros((X * A, X))
    B = np.zeros((X * A, X))
    for s in range(X):
        for a in range(A):
            T[s * A + a] = P[s, a]
            B[s * A + a, s] = 1.0
    return T, B


def paper_dual_torch(V, P, d_O, mu0, R, gamma):
    """J(V) of eq. 50 with explicit matrices, in torch (for autograd)."""
    T, B = (torch.as_tensor(m) for m in explicit_matrices(P))
    D = torch.diag(torch.as_tensor(d_O).reshape(-1))
    z = B @ torch.as_tensor(R) + gamma * T @ V - B @ V + 1.0
    return (1 - gamma) * torch.as_tensor(mu0) @ V + 0.5 * z @ D @ z


def flow_residual_loops(P, d, mu0, gamma):
    X, A, _ = P.shape
    res = np.zeros(X)
    for s in range(X):
        inflow = sum(P[t, b, s] * d[t, b] for t in range(X) for b in range(A))
        res[s] = d[s].sum() - (1 - gamma) * mu0[s] - gamma * inflow
    return res


def occupancy_power_series(P, pi, mu0, gamma, horizon=3000):
    X, A, _ = P.shape
    p_s = mu0.copy()
    d = np.zeros((X, A))
    for t in range(horizon):
        d += (1 - gamma) * gamma**t * p_s[:, None] * pi
        p_s = np.einsum("s,sa,sat->t", p_s, pi, P)
    return d


def chi2_primal(d, d_O, R):
    """sum d R - D_chi2(d || d_O), f(x) = (x - 1)^2 / 2."""
    return float((d * R[:, None]).sum() - 0.5 * (d_O * (d / d_O - 1) ** 2).sum())


def kl_primal(d, d_O, R):
    return float((d * R[:, None]).sum() - (d * np.log(d / d_O)).sum())


# -- closed form -------------------------------------------------------------------
@pytest.mark.parametrize("gamma", [0.0, 0.5, 0.95])
@pytest.mark.parametrize("seed", [0, 1])
def test_closed_form_is_a_stationary_point_of_the_dual(gamma, seed):
    P, d_O, mu0, R = random_mdp(seed=seed, reward_scale=3.0)
    sol = gofar_closed_form(P, d_O, mu0, R, gamma)
    V = torch.tensor(sol.value, requires_grad=True)
    J = paper_dual_torch(V, P, d_O, mu0, R, gamma)
    (grad,) = torch.autograd.grad(J, V)
    assert grad.abs().max().item() < 1e-12
    assert sol.objective == pytest.approx(J.item(), abs=1e-12)
    # and it is the minimum: random perturbations only increase J
    rng = np.random.default_rng(seed)
    for _ in range(5):
        Vp = torch.tensor(sol.value + 1e-2 * rng.standard_normal(V.shape))
        assert paper_dual_torch(Vp, P, d_O, mu0, R, gamma).item() > J.item()


@pytest.mark.parametrize("reward_scale", [0.5, 10.0])
def test_closed_form_occupancy_satisfies_bellman_flow(reward_scale):
    P, d_O, mu0, R = random_mdp(X=7, A=4, seed=3, reward_scale=reward_scale)
    gamma = 0.9
    sol = gofar_closed_form(P, d_O, mu0, R, gamma)
    if reward_scale == 10.0:  # the unclipped solution is signed here
        assert (sol.occupancy < 0).any()
    np.testing.assert_allclose(flow_residual_loops(P, sol.occupancy, mu0, gamma), 0, atol=1e-12)
    np.testing.assert_allclose(bellman_flow_residual(P, sol.occupancy, mu0, gamma), 0, atol=1e-12)
    # eq. 52 with the +1
    y = R[:, None] + gamma * P @ sol.value - sol.value[:, None]
    np.testing.assert_allclose(sol.residual, y, atol=1e-12)
    np.testing.assert_allclose(sol.occupancy, d_O * (y + 1), atol=1e-12)
    assert sol.occupancy.sum() == pytest.approx(1.0, abs=1e-12)


def test_closed_form_policy_reproduces_its_occupancy_when_nonnegative():
    # d_O is the occupancy of a behaviour policy and rewards are small, so
    # d* stays close to d_O and is positive everywhere.
    rng = np.random.default_rng(7)
    P, _, mu0, _ = random_mdp(X=6, A=3, seed=7)
    gamma = 0.8
    pi_b = rng.dirichlet(np.ones(3), size=6)
    d_O = occupancy_power_series(P, pi_b, mu0, gamma)
    R = 0.3 * rng.random(6)
    sol = gofar_closed_form(P, d_O, mu0, R, gamma)
    assert (sol.occupancy > 0).all()
    np.testing.assert_allclose(occupancy(P, sol.policy, mu0, gamma), sol.occupancy, atol=1e-12)
    # with R = 0 the data occupancy is already optimal: V* = 0, d* = d_O
    sol0 = gofar_closed_form(P, d_O, mu0, np.zeros(6), gamma)
    np.testing.assert_allclose(sol0.value, 0, atol=1e-10)
    np.testing.assert_allclose(sol0.occupancy, d_O, atol=1e-12)


def test_closed_form_policy_clips_negative_mass():
    P, d_O, mu0, R = random_mdp(X=7, A=4, seed=3, reward_scale=10.0)
    sol = gofar_closed_form(P, d_O, mu0, R, 0.9)
    assert (sol.occupancy < 0).any()
    pos = np.maximum(sol.occupancy, 0)
    mass = pos.sum(1, keepdims=True)
    expected = np.where(mass > 0, pos / np.where(mass > 0, mass, 1), 1 / 4)
    np.testing.assert_allclose(sol.policy, expected, atol=1e-14)
    np.testing.assert_allclose(sol.policy.sum(1), 1, atol=1e-14)
    assert (sol.policy[sol.occupancy < 0] == 0).all()


@pytest.mark.parametrize("X", [2, 3])
def test_closed_form_matches_scipy_minimisation(X):
    P, d_O, mu0, R = random_mdp(X=X, A=2, seed=11 + X, reward_scale=2.0)
    gamma = 0.7

    def J(V):  # eq. 49 written out element by element
        total = (1 - gamma) * float(mu0 @ V)
        for s in range(X):
            for a in range(2):
                y = R[s] + gamma * sum(P[s, a, t] * V[t] for t in range(X)) - V[s]
                total += 0.5 * d_O[s, a] * (y + 1) ** 2
        return total

    res = minimize(J, np.zeros(X), method="BFGS", options={"gtol": 1e-12})
    sol = gofar_closed_form(P, d_O, mu0, R, gamma)
    np.testing.assert_allclose(sol.value, res.x, atol=1e-6)
    assert sol.objective == pytest.approx(res.fun, abs=1e-10)
    assert sol.objective <= res.fun + 1e-12


def test_closed_form_array_kinds():
    P, d_O, mu0, R = random_mdp(seed=2)
    ref = gofar_closed_form(P, d_O, mu0, R, 0.9)
    for field in ref[:4]:
        assert isinstance(field, np.ndarray) and field.dtype == np.float64
    assert isinstance(ref.objective, float)

    t = [torch.tensor(x, dtype=torch.float32) for x in (P, d_O, mu0, R)]
    t[0] = t[0] / t[0].sum(-1, keepdim=True)
    out = gofar_closed_form(*t, 0.9)
    for field in out[:4]:
        assert torch.is_tensor(field) and field.dtype == torch.float32
        assert field.device == t[0].device
    np.testing.assert_allclose(out.value.numpy(), ref.value, rtol=1e-4, atol=1e-4)

    out64 = gofar_closed_form(*(torch.tensor(x) for x in (P, d_O, mu0, R)), 0.9)
    assert out64.value.dtype == torch.float64
    np.testing.assert_allclose(out64.value.numpy(), ref.value, rtol=0, atol=1e-12)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_closed_form_cuda_in_cuda_out():
    P, d_O, mu0, R = random_mdp(seed=2)
    ref = gofar_closed_form(P, d_O, mu0, R, 0.9)
    out = gofar_closed_form(*(torch.tensor(x, device="cuda") for x in (P, d_O, mu0, R)), 0.9)
    assert out.value.device.type == "cuda"
    np.testing.assert_allclose(out.value.cpu().numpy(), ref.value, atol=1e-10)


def test_closed_form_input_errors():
    P, d_O, mu0, R = random_mdp(X=4, A=2, seed=5)
    with pytest.raises(ValueError, match="shape"):
        gofar_closed_form(P[:, :, :3], d_O, mu0, R, 0.9)
    with pytest.raises(ValueError, match="d_O must have shape"):
        gofar_closed_form(P, d_O[:, :1], mu0, R, 0.9)
    with pytest.raises(ValueError, match="mu0 must have shape"):
        gofar_closed_form(P, d_O, mu0[:3], R, 0.9)
    with pytest.raises(ValueError, match="R must have shape"):
        gofar_closed_form(P, d_O, mu0, R[:3], 0.9)
    with pytest.raises(ValueError, match="not stochastic"):
        gofar_closed_form(P * 1.1, d_O, mu0, R, 0.9)
    bad = P.copy()
    bad[0, 0, 0] = -0.1
    bad[0, 0, 1] += 0.1
    with pytest.raises(ValueError, match="negative"):
        gofar_closed_form(bad, d_O, mu0, R, 0.9)
    for gamma in (1.0, -0.1, 1.5):
        with pytest.raises(ValueError, match="gamma"):
            gofar_closed_form(P, d_O, mu0, R, gamma)
    with pytest.raises(ValueError, match="d_O must be non-negative"):
        gofar_closed_form(P, d_O - d_O.max() / 2, mu0, R, 0.9)
    with pytest.raises(ValueError, match="d_O must sum to 1"):
        gofar_closed_form(P, 2 * d_O, mu0, R, 0.9)
    with pytest.raises(ValueError, match="mu0 must sum to 1"):
        gofar_closed_form(P, d_O, 0.5 * mu0, R, 0.9)
    with np.errstate(divide="ignore"), pytest.raises(ValueError, match="Dirac"):
        gofar_closed_form(P, d_O, mu0, np.log(np.eye(4)[0]), 0.9)


def test_closed_form_singular_system_is_reported():
    # state 2 has no data and no covered pair leads to it: V(2) is free.
    P = np.zeros((3, 2, 3))
    P[0, :, 1] = 1.0
    P[1, :, 0] = 1.0
    P[2, :, 2] = 1.0
    d_O = np.array([[0.25, 0.25], [0.25, 0.25], [0.0, 0.0]])
    mu0 = np.array([1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="singular.*insufficient coverage.*\\[2\\]"):
        gofar_closed_form(P, d_O, mu0, np.zeros(3), 0.9)
    # covering it restores a unique solution
    d_O[2] = 0.05
    d_O /= d_O.sum()
    gofar_closed_form(P, d_O, mu0, np.zeros(3), 0.9)


# -- numeric dual ----------------------------------------------------------------------
@pytest.mark.parametrize("reward_scale", [1.0, 10.0])
def test_dual_chi2_paper_matches_closed_form(reward_scale):
    P, d_O, mu0, R = random_mdp(X=6, A=3, seed=4, reward_scale=reward_scale)
    gamma = 0.9
    closed = gofar_closed_form(P, d_O, mu0, R, gamma)
    num = gofar_tabular_dual(P, d_O, mu0, R, gamma, get_divergence("chi2", form="paper"))
    assert num.converged
    np.testing.assert_allclose(num.value, closed.value, rtol=1e-8, atol=1e-8)
    assert num.objective == pytest.approx(closed.objective, abs=1e-12)
    # the numeric path returns eq. 46's clipped occupancy
    np.testing.assert_allclose(num.occupancy, np.maximum(closed.occupancy, 0), atol=1e-9)
    np.testing.assert_allclose(num.policy, closed.policy, atol=1e-8)
    same = gofar_tabular_dual(P, d_O, mu0, R, gamma, "chi2_paper")
    np.testing.assert_allclose(same.value, num.value, atol=1e-9)


def test_dual_exact_chi2_is_the_nonnegative_solution():
    P, d_O, mu0, R = random_mdp(X=6, A=3, seed=4, reward_scale=10.0)
    gamma = 0.9
    closed = gofar_closed_form(P, d_O, mu0, R, gamma)
    assert (closed.occupancy < 0).any()  # so the exact problem differs
    num = gofar_tabular_dual(P, d_O, mu0, R, gamma, "chi2")
    assert num.converged
    d = num.occupancy
    assert (d >= 0).all() and (d == 0).any()
    np.testing.assert_allclose(flow_residual_loops(P, d, mu0, gamma), 0, atol=1e-9)
    # d* is the occupancy of the extracted policy
    np.testing.assert_allclose(occupancy(P, num.policy, mu0, gamma), d, atol=1e-9)
    # strong duality: the primal value of d* equals the dual minimum
    assert chi2_primal(d, d_O, R) == pytest.approx(num.objective, abs=1e-8)
    # weak duality: no policy's occupancy beats it
    rng = np.random.default_rng(0)
    for _ in range(20):
        pi = rng.dirichlet(np.ones(3), size=6)
        assert chi2_primal(occupancy(P, pi, mu0, gamma), d_O, R) <= num.objective + 1e-10
    # f*_exact(y) <= f*_paper(y) - 1/2 pointwise, hence these orderings
    J_exact_at_closed = tabular_dual_objective(closed.value, P, d_O, mu0, R, gamma, "chi2")
    assert num.objective <= J_exact_at_closed + 1e-12
    assert num.objective <= closed.objective - 0.5 + 1e-12
    assert num.objective < closed.objective - 0.5  # strict: the sign constraint binds


def test_dual_exact_chi2_equals_closed_form_when_closed_form_is_nonnegative():
    P, d_O, mu0, R = random_mdp(X=6, A=3, seed=4, reward_scale=0.2)
    gamma = 0.9
    closed = gofar_closed_form(P, d_O, mu0, R, gamma)
    assert (closed.occupancy > 0).all()
    num = gofar_tabular_dual(P, d_O, mu0, R, gamma, "chi2")
    np.testing.assert_allclose(num.value, closed.value, atol=1e-8)
    np.testing.assert_allclose(num.occupancy, closed.occupancy, atol=1e-9)
    assert num.objective == pytest.approx(closed.objective - 0.5, abs=1e-12)


def test_dual_kl_normalised():
    P, d_O, mu0, R = random_mdp(X=6, A=3, seed=8, reward_scale=3.0)
    gamma = 0.9
    num = gofar_tabular_dual(P, d_O, mu0, R, gamma, "kl")
    assert num.converged
    d = num.occupancy
    assert (d > 0).all()
    assert d.sum() == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(flow_residual_loops(P, d, mu0, gamma), 0, atol=1e-9)
    np.testing.assert_allclose(occupancy(P, num.policy, mu0, gamma), d, atol=1e-9)
    assert kl_primal(d, d_O, R) == pytest.approx(num.objective, abs=1e-8)
    rng = np.random.default_rng(1)
    for _ in range(20):
        pi = rng.dirichlet(np.ones(3), size=6)
        assert kl_primal(occupancy(P, pi, mu0, gamma), d_O, R) <= num.objective + 1e-10
    # V is only defined up to a constant; the objective is shift invariant
    shifted = tabular_dual_objective(num.value + 3.0, P, d_O, mu0, R, gamma, "kl")
    assert shifted == pytest.approx(num.objective, abs=1e-12)


@pytest.mark.parametrize(
    "name,kwargs",
    [("kl", {"normalized": False}), ("squared_hellinger", {}), ("jensen_shannon", {})],
)
def test_dual_other_divergences_satisfy_flow(name, kwargs):
    P, d_O, mu0, R = random_mdp(X=5, A=2, seed=9, reward_scale=0.5)
    gamma = 0.8
    num = gofar_tabular_dual(P, d_O, mu0, R, gamma, name, divergence_kwargs=kwargs)
    assert num.converged
    assert (num.occupancy >= 0).all()
    np.testing.assert_allclose(bellman_flow_residual(P, num.occupancy, mu0, gamma), 0, atol=1e-9)
    np.testing.assert_allclose(occupancy(P, num.policy, mu0, gamma), num.occupancy, atol=1e-9)


def test_dual_torch_in_torch_out_and_non_convergence_warning():
    P, d_O, mu0, R = random_mdp(X=4, A=2, seed=1)
    out = gofar_tabular_dual(*(torch.tensor(x, dtype=torch.float32) for x in (P, d_O, mu0, R)), 0.9)
    assert torch.is_tensor(out.value) and out.value.dtype == torch.float32
    with pytest.warns(RuntimeWarning, match="did not reach gtol"):
        res = gofar_tabular_dual(P, d_O, mu0, R, 0.9, gtol=1e-30, max_iter=3)
    assert not res.converged
    with pytest.raises(RuntimeError, match="did not reach gtol"):
        gofar_tabular_dual(P, d_O, mu0, R, 0.9, gtol=1e-30, max_iter=3, raise_on_failure=True)


# -- MDP utilities ---------------------------------------------------------------------------
def test_empirical_mdp_counts_to_probabilities():
    # S = 3, A = 2; (2, 1) and (1, 0), (1, 1)... are never seen
    s = [0, 0, 0, 0, 1, 2, 2]
    a = [0, 0, 0, 1, 1, 0, 0]
    s2 = [1, 1, 2, 0, 2, 2, 0]
    mdp = empirical_mdp(s, a, s2, num_states=3, num_actions=2, initial_states=[0, 0, 2])
    expected = np.full((3, 2, 3), 1 / 3)
    expected[0, 0] = [0, 2 / 3, 1 / 3]
    expected[0, 1] = [1, 0, 0]
    expected[1, 1] = [0, 0, 1]
    expected[2, 0] = [1 / 2, 0, 1 / 2]
    np.testing.assert_array_equal(mdp.P, expected)
    np.testing.assert_array_equal(mdp.d_O, np.array([[3, 1], [0, 1], [2, 0]]) / 7)
    np.testing.assert_array_equal(mdp.mu0, [2 / 3, 0, 1 / 3])
    assert mdp.counts[0, 0, 1] == 2 and mdp.counts.sum() == 7
    assert empirical_mdp(s, a, s2, 3, 2).mu0 is None
    tmdp = empirical_mdp(torch.tensor(s), torch.tensor(a), torch.tensor(s2), 3, 2)
    assert torch.is_tensor(tmdp.P)
    np.testing.assert_array_equal(tmdp.P.numpy(), expected)
    with pytest.raises(ValueError, match="same length"):
        empirical_mdp(s, a[:-1], s2, 3, 2)
    with pytest.raises(ValueError, match="next_states must lie"):
        empirical_mdp(s, a, [3] * 7, 3, 2)


def test_occupancy_matches_power_series_and_flow():
    P, _, mu0, _ = random_mdp(X=5, A=3, seed=6)
    pi = np.random.default_rng(6).dirichlet(np.ones(3), size=5)
    d = occupancy(P, pi, mu0, 0.9)
    np.testing.assert_allclose(d, occupancy_power_series(P, pi, mu0, 0.9), atol=1e-12)
    np.testing.assert_allclose(flow_residual_loops(P, d, mu0, 0.9), 0, atol=1e-14)
    assert d.sum() == pytest.approx(1.0)


def test_policy_from_occupancy():
    d = np.array([[0.2, -0.1, 0.6], [0.0, -1.0, 0.0]])
    np.testing.assert_allclose(policy_from_occupancy(d), [[0.25, 0, 0.75], [1 / 3] * 3])
    assert torch.is_tensor(policy_from_occupancy(torch.tensor(d)))


def test_goal_augment_structure_and_decoupling():
    P, d_O, mu0, _ = random_mdp(X=4, A=2, seed=12)
    G, gamma = 3, 0.9
    aug = goal_augment(P, G, mu0=mu0, d_O=d_O)
    assert aug.P.shape == (12, 2, 12)
    for g in range(G):
        for g2 in range(G):
            block = aug.P[g * 4 : (g + 1) * 4, :, g2 * 4 : (g2 + 1) * 4]
            np.testing.assert_array_equal(block, P if g == g2 else 0)
    x = augmented_index(3, 2, 4)
    assert x == 11 and split_augmented_index(x, 4) == (3, 2)
    np.testing.assert_allclose(aug.mu0.reshape(G, 4), np.tile(mu0 / G, (G, 1)))
    np.testing.assert_allclose(aug.d_O.reshape(G, 4, 2), np.tile(d_O / G, (G, 1, 1)))
    # the augmented problem splits into one problem per goal
    rewards = np.random.default_rng(0).random((G, 4))
    full = gofar_closed_form(aug.P, aug.d_O, aug.mu0, rewards.ravel(), gamma)
    for g in range(G):
        single = gofar_closed_form(P, d_O, mu0, rewards[g], gamma)
        np.testing.assert_allclose(full.value[g * 4 : (g + 1) * 4], single.value, atol=1e-10)
        np.testing.assert_allclose(full.policy[g * 4 : (g + 1) * 4], single.policy, atol=1e-10)
    taug = goal_augment(torch.tensor(P), G, goal_probs=torch.tensor([0.5, 0.25, 0.25]))
    assert torch.is_tensor(taug.P) and taug.mu0 is None
    np.testing.assert_array_equal(taug.P.numpy(), aug.P)


# -- gridworld ----------------------------------------------------------------------------------
def test_gridworld_dynamics_and_distances():
    env = GridWorld(3, 4, walls=[(1, 1), (1, 2)], slip=0.0)
    assert env.num_states == 10
    P = env.transition_matrix()
    np.testing.assert_allclose(P.sum(-1), 1)
    s = env.state_of((0, 1))
    assert P[s, 0, s] == 1  # stay
    assert P[s, 2, s] == 1  # down into a wall: stay
    assert P[s, 4, env.state_of((0, 2))] == 1  # right
    dist = env.shortest_path_lengths()
    assert dist[env.state_of((0, 1)), env.state_of((2, 1))] == 4
    slippery = GridWorld(3, 4, walls=[(1, 1), (1, 2)], slip=0.5).transition_matrix()
    np.testing.assert_allclose(slippery.sum(-1), 1)
    assert slippery[s, 4, env.state_of((0, 2))] == pytest.approx(0.5 + 0.5 / 5)
    with pytest.raises(ValueError):
        env.state_of((1, 1))


def test_gridworld_dataset_is_seeded_uniform_random():
    env = GridWorld(3, 3)
    a = env.sample_dataset(200, 20, seed=3)
    b = env.sample_dataset(200, 20, seed=np.random.default_rng(3))
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    assert a.states.size == 4000 and a.initial_states.size == 200
    np.testing.assert_array_equal(a.next_states, env.next_state[a.states, a.actions])
    np.testing.assert_array_equal(a.states[::20], a.initial_states)
    freq = np.bincount(a.actions, minlength=5) / a.actions.size
    np.testing.assert_allclose(freq, 0.2, atol=0.02)


def test_gridworld_rewards():
    env = GridWorld(2, 2)
    R = env.binary_reward(goals=[3])
    np.testing.assert_array_equal(R, [0, 0, 0, 1])
    d_s = np.full(4, 0.25)
    r = env.log_ratio_reward(d_s, goals=[0], smoothing=0.2)
    np.testing.assert_allclose(r, np.log([0.85 / 0.25, 0.05 / 0.25, 0.05 / 0.25, 0.05 / 0.25]))
    with pytest.raises(ValueError, match="Dirac"):
        env.log_ratio_reward(d_s, smoothing=0.0)


def test_gofar_gridworld_reaches_goals_from_random_data():
    res = solve_gridworld_example(4, 4, walls=[(1, 1), (1, 2)], gamma=0.9, seed=1)
    assert res.num_transitions == 2_500_000
    assert res.gofar.num_pairs == 14 * 13
    # greedy GoFAR reaches the goal within shortest path + 2 from >= 95% of pairs
    assert res.gofar.success_rate >= 0.95
    assert res.gofar.mean_excess_steps < 0.5
    # the uniform behaviour policy mostly does not
    assert res.behaviour.success_rate < 0.3
    assert res.gofar.success_rate - res.behaviour.success_rate > 0.6
    # a sampled greedy rollout agrees with the exact evaluation
    env, S = res.env, res.env.num_states
    dist = env.shortest_path_lengths()
    for goal in (0, S - 1):
        pi = res.solution.policy[goal * S : (goal + 1) * S]
        for start in range(S):
            if start == goal:
                continue
            roll = env.rollout(pi, start, goal, max_steps=int(dist[start, goal]) + 2, seed=0)
            assert roll.reached == bool(res.gofar.success[goal, start] == 1.0)


def test_gofar_gridworld_log_ratio_reward_and_goal_subset():
    goals = [0, 5, 13]
    res = solve_gridworld_example(
        gamma=0.9, num_episodes=10_000, reward="log_ratio", goals=goals, seed=0
    )
    assert res.solution.policy.shape == (3 * 14, 5)
    assert res.gofar.num_pairs == 3 * 13
    assert res.gofar.success_rate >= 0.95
    assert res.behaviour.success_rate < 0.3


@pytest.mark.parametrize(
    "module",
    ["mdp", "closed_form", "dual", "gridworld"],
)
def test_docstring_examples(module):
    mod = importlib.import_module(f"torchrl_gofar.tabular.{module}")
    result = doctest.testmod(mod, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0 and result.failed == 0
