"""The trainer's fast plain-tensor update equals the TensorDict-loss update.

Two trainers from one config (same seed, so the same initial weights) differ
only in ``fast_path``; both draw their batches from the global RNG in the
same order, so after N updates their parameters must agree to float
rounding. N stays small (25, one target update and one discriminator cycle
past the start): with Adam at lr 1e-3 GoFAR amplifies float-rounding
differences (a 1e-7 relative perturbation of the weights grows to ~1e-4 in
the losses by update 45, measured on FetchPush), so longer horizons compare
chaos, not implementations.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from torchrl_gofar.training import ConfigError, Trainer
from torchrl_gofar.training.fast import FastGoFARStep, PackedSampler, _Chain
from torchrl_gofar.training.fast_actor_critic import (
    FastAMStep,
    FastDDPGStep,
    FastGCSLStep,
    FastWGCSLStep,
)

UPDATES = 25


def _config(cache: Path, run_dir: Path, algorithm: str, fast_path, **algo) -> dict:
    return {
        "algorithm": {"name": algorithm, "hidden": [64, 64], **algo},
        "updates": UPDATES,
        "batch_size": 64,
        "dataset": {"transitions": 500, "cache_dir": str(cache)},
        "run_dir": str(run_dir),
        "log": {"backend": "none"},
        "progress": False,
        "fast_path": fast_path,
    }


def _train(trainer: Trainer, updates: int) -> list[dict[str, torch.Tensor]]:
    torch.manual_seed(123)
    step, algo, history = trainer.stepper, trainer.algorithm, []
    for k in range(updates):
        for _ in range(algo.discriminator_due(k)):
            step.discriminator_step(step.sample())
        history.append(step.update(step.sample(), k))
    return history


def _relative_gap(a: dict, b: dict) -> tuple[float, str]:
    worst = (0.0, "")
    for key, x in a.items():
        if not x.is_floating_point():
            continue
        gap = float((x - b[key]).abs().max() / x.abs().max().clamp_min(1e-6))
        worst = max(worst, (gap, key))
    return worst


CASES = [
    ("gofar", {}),
    ("gofar", {"discriminator_schedule": "cycle"}),
    ("gofar", {"delay_value": False}),
    ("gofar_paper", {}),  # ReLU discriminator, sum over action dims, dual_scale 1
    ("gofar_binary", {}),  # task reward, no discriminator
    ("gofar_her", {}),  # relabelled goals
    ("gofar_kl", {}),  # normalised KL dual, clipped weights
    ("gofar_kl", {"divergence": "kl_public"}),  # the public code's unstable form
    ("wgcsl", {}),  # critic + actor and both targets, "data" advantage Q(s, a), offset weights
    ("wgcsl", {"advantage": "policy"}),  # the public code's later fix, Q(s, pi(s))
    ("ddpg", {}),  # clamped TD target, actor through the frozen critic, action penalty
    ("gcsl", {}),  # the actor alone
    ("am", {}),  # conservative term, FetchReach: goal chaining on, the public code's form
    ("am", {"chain_target": "next_q"}),  # the paper's text: random dataset goals, Q'(s', g_c)
    ("am", {"goal_chaining": False, "num_random_actions": 3}),
]


@pytest.mark.parametrize(("algorithm", "options"), CASES)
def test_fast_path_equals_tensordict_losses(cache, tmp_path, algorithm, options):
    torch.set_num_threads(1)
    slow = Trainer(_config(cache, tmp_path / "a", algorithm, False, **options), log=print)
    fast = Trainer(_config(cache, tmp_path / "b", algorithm, True, **options), log=print)
    expected = {
        "wgcsl": FastWGCSLStep,
        "ddpg": FastDDPGStep,
        "gcsl": FastGCSLStep,
        "am": FastAMStep,
    }.get(algorithm, FastGoFARStep)
    assert not slow.fast and isinstance(fast.stepper, expected)
    assert _relative_gap(slow.algorithm.state_dict(), fast.algorithm.state_dict())[0] == 0.0
    h_slow, h_fast = _train(slow, UPDATES), _train(fast, UPDATES)
    for k, (a, b) in enumerate(zip(h_slow, h_fast, strict=True)):
        assert set(a) == set(b)
        for key in a:
            torch.testing.assert_close(b[key], a[key], rtol=1e-4, atol=1e-5, msg=f"{key} @ {k}")
    gap, key = _relative_gap(slow.algorithm.state_dict(), fast.algorithm.state_dict())
    assert gap < 1e-4, (gap, key)
    # both trained: the weights moved from their initial values
    assert slow.algorithm.optimizer.state and fast.algorithm.optimizer.state


def test_packed_sampler_draws_the_replay_buffers_batches(cache, tmp_path):
    trainer = Trainer(_config(cache, tmp_path, "gofar_her", False), log=print)
    relabel = next(t for t in trainer.replay_buffer.transform if hasattr(t, "draw"))
    sampler = PackedSampler(trainer.dataset, relabel, 64)
    torch.manual_seed(7)
    td = trainer.replay_buffer.sample()
    torch.manual_seed(7)
    b = sampler.sample()
    assert (td["goal_source"] != 0).all()  # gofar_her relabels every goal
    pairs = [
        (b.observation, td["observation"]),
        (b.achieved_goal, td["achieved_goal"]),
        (b.goal, td["desired_goal"]),
        (b.goal, td["next", "desired_goal"]),
        (b.action, td["action"]),
        (b.next_observation, td["next", "observation"]),
        (b.next_achieved_goal, td["next", "achieved_goal"]),
        (b.reward, td["next", "reward"]),
        (b.not_terminated, (~td["next", "terminated"]).float()),
        (b.initial_observation, td["initial", "observation"]),
        (b.goal_offset, td["goal_offset"]),
    ]
    for got, want in pairs:
        torch.testing.assert_close(
            got, want if got.dtype == torch.int64 else want.float(), rtol=0, atol=0
        )
    # and the RNG advanced by the same amount
    assert (
        torch.rand(()) == (torch.manual_seed(7), trainer.replay_buffer.sample(), torch.rand(()))[2]
    )


@pytest.mark.parametrize("activation", [torch.nn.Tanh, torch.nn.ReLU])
def test_hand_written_input_gradient_matches_double_backward(activation):
    torch.manual_seed(0)
    layers = [torch.nn.Linear(6, 32), activation(), torch.nn.Linear(32, 32), activation()]
    mlp = torch.nn.Sequential(*layers, torch.nn.Linear(32, 1))
    chain = _Chain.from_module(mlp)
    x = torch.randn(40, 6)
    rows = slice(10, 40)
    out, grad = chain.with_input_grad(x, rows)
    torch.testing.assert_close(out, mlp(x))
    xi = x[rows].clone().requires_grad_()
    (ref,) = torch.autograd.grad(mlp(xi).sum(), xi, create_graph=True)
    torch.testing.assert_close(grad, ref)
    # the penalty's gradient in the weights: first-order autograd == double backward
    # (biases enter only through tanh' ; ReLU's and the output bias's are unused)
    params = list(mlp.parameters())

    def penalty_grads(g):
        grads = torch.autograd.grad((g.norm(dim=-1) - 1).pow(2).mean(), params, allow_unused=True)
        return [torch.zeros_like(p) if d is None else d for p, d in zip(params, grads, strict=True)]

    for a, b in zip(penalty_grads(grad), penalty_grads(ref), strict=True):
        torch.testing.assert_close(a, b)


def test_fast_path_choice_and_fallback(cache, tmp_path):
    messages = []
    # IQL has no fast path (nor does a probabilistic GCSL actor)
    trainer = Trainer(_config(cache, tmp_path / "a", "iql", "auto"), log=messages.append)
    assert not trainer.fast and any("fast path not available" in m for m in messages)
    with pytest.raises(ConfigError, match="no fast path"):
        Trainer(_config(cache, tmp_path / "b", "iql", True), log=print)
    with pytest.raises(ConfigError, match="fast_path"):
        Trainer(_config(cache, tmp_path / "c", "gofar", "yes"), log=print)
    with pytest.raises(ConfigError, match="precision"):
        Trainer({**_config(cache, tmp_path / "d", "gofar", True), "precision": "fp16"}, log=print)
    assert Trainer(_config(cache, tmp_path / "e", "gofar", "auto"), log=print).fast


@pytest.mark.parametrize("fast_path", [True, False])
def test_bf16_trains_with_float32_weights(cache, tmp_path, fast_path):
    torch.set_num_threads(1)
    base = _config(cache, tmp_path / "fp32", "gofar", fast_path)
    fp32 = Trainer(base, log=print)
    bf16 = Trainer({**base, "run_dir": str(tmp_path / "bf16"), "precision": "bf16"}, log=print)
    h32, h16 = _train(fp32, 5), _train(bf16, 5)
    for p in bf16.algorithm.parameters():
        assert p.dtype == torch.float32
    for state in bf16.algorithm.optimizer.state.values():
        assert state["exp_avg"].dtype == torch.float32
    for a, b in zip(h32, h16, strict=True):
        assert torch.isfinite(b["loss_value"]) and torch.isfinite(b["loss_actor"])
        # bfloat16 keeps ~3 significant digits: the same losses to ~1e-2
        torch.testing.assert_close(b["loss_value"], a["loss_value"], rtol=5e-2, atol=5e-2)
    gap, _ = _relative_gap(fp32.algorithm.state_dict(), bf16.algorithm.state_dict())
    assert 0 < gap < 0.1


@pytest.mark.parametrize("algorithm", ["gofar", "wgcsl", "ddpg", "am"])
def test_compiled_fast_step_equals_eager_fast_step(cache, tmp_path, algorithm):
    torch.set_num_threads(1)
    cfg = _config(cache, tmp_path / "a", algorithm, True)
    eager = Trainer(cfg, log=print)
    compiled = Trainer({**cfg, "run_dir": str(tmp_path / "b"), "compile": True}, log=print)
    h_e, h_c = _train(eager, 4), _train(compiled, 4)
    for a, b in zip(h_e, h_c, strict=True):
        for key in a:
            torch.testing.assert_close(b[key], a[key], rtol=1e-4, atol=1e-5)
    gap, key = _relative_gap(eager.algorithm.state_dict(), compiled.algorithm.state_dict())
    assert gap < 1e-4, (gap, key)
