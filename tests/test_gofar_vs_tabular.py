"""GoFARLoss, minimised on a finite MDP, recovers the tabular solution of appendix D.

With deterministic transitions the sample mean of f*(R + gamma V(s') - V(s))
over a dataset equals the tabular dual with the empirical MDP built from the
same samples, so a tabular value network trained with GoFARLoss must land on
the closed form (chi^2, paper form) and on the numeric dual (exact chi^2, KL):
two independent implementations of the same objective.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn

from torchrl_gofar.objectives import GoFARLoss
from torchrl_gofar.tabular import empirical_mdp, gofar_closed_form, gofar_tabular_dual

X, A, N, GAMMA = 6, 3, 4000, 0.8


class Table(nn.Module):
    def __init__(self, rows: int, cols: int):
        super().__init__()
        self.table = nn.Parameter(torch.zeros(rows, cols, dtype=torch.float64))

    def forward(self, index: torch.Tensor) -> torch.Tensor:
        return self.table[index]


def _dataset(seed: int = 0):
    rng = np.random.default_rng(seed)
    step = rng.integers(X, size=(X, A))  # deterministic s' = step[s, a]
    s = rng.integers(X, size=N)
    a = rng.integers(A, size=N)
    s_next = step[s, a]
    s0 = rng.integers(X, size=N)
    reward = rng.normal(size=X)
    mdp = empirical_mdp(s, a, s_next, X, A, initial_states=s0)
    batch = TensorDict(
        {
            "observation": torch.as_tensor(s),
            "action": nn.functional.one_hot(torch.as_tensor(a), A).double(),
            "next": {
                "observation": torch.as_tensor(s_next),
                "reward": torch.as_tensor(reward[s])[:, None],
                "done": torch.zeros(N, 1, dtype=torch.bool),
                "terminated": torch.zeros(N, 1, dtype=torch.bool),
            },
            "initial": {"observation": torch.as_tensor(s0)},
        },
        [N],
    )
    return batch, mdp, reward


def _train_tabular_value(batch: TensorDict, divergence: str) -> np.ndarray:
    value = TensorDictModule(Table(X, 1), ["observation"], ["state_value"])
    actor = TensorDictModule(Table(X, A), ["observation"], ["action"])
    # Algorithm 2's dual (scale 1, gradient through V(s')): the tabular solution it matches
    loss = GoFARLoss(actor, value, divergence=divergence, delay_value=False, dual_scale=1.0)
    loss.make_value_estimator(gamma=GAMMA)
    params = [p for n, p in loss.named_parameters() if n.startswith("value_network_params")]
    opt = torch.optim.LBFGS(
        params,
        max_iter=500,
        tolerance_grad=1e-12,
        tolerance_change=1e-15,
        history_size=50,
        line_search_fn="strong_wolfe",
    )

    def closure():
        opt.zero_grad()
        out = loss(batch)
        out["loss_value"].backward()
        return out["loss_value"]

    for _ in range(5):
        opt.step(closure)
    return value.module.table.detach().squeeze(-1).numpy()


def test_chi2_paper_form_matches_closed_form():
    batch, mdp, reward = _dataset()
    v_loss = _train_tabular_value(batch, "chi2_paper")
    sol = gofar_closed_form(mdp.P, mdp.d_O, mdp.mu0, reward, GAMMA)
    np.testing.assert_allclose(v_loss, sol.value, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("divergence", ["chi2", "kl"])
def test_exact_chi2_and_kl_match_the_numeric_tabular_dual(divergence):
    batch, mdp, reward = _dataset(seed=1)
    v_loss = _train_tabular_value(batch, divergence)
    sol = gofar_tabular_dual(mdp.P, mdp.d_O, mdp.mu0, reward, GAMMA, divergence)
    assert sol.converged
    if divergence == "kl":
        # the normalised KL dual fixes V only up to an additive constant
        v_loss, ref = v_loss - v_loss.mean(), sol.value - sol.value.mean()
    else:
        ref = sol.value
    np.testing.assert_allclose(v_loss, ref, rtol=1e-5, atol=1e-5)
