"""``UpdateStep``: the one training step, built from the public pieces.

The step's numbers against the step it replaced are ``tests/test_golden_traces.py``;
here: a hand-written TorchRL loop over the same pieces gives the same weights, the
discriminator cadence, bf16, compile, the packed replay storage, and bad arguments.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from torchrl.data import (
    ImmutableDatasetWriter,
    RandomSampler,
    TensorDictReplayBuffer,
    TensorStorage,
)

from torchrl_gofar.data.packed_storage import PackedTensorStorage
from torchrl_gofar.training import Trainer, UpdateStep


def _config(cache: Path, run_dir: Path, algorithm: str = "gofar", **over) -> dict:
    return {
        "algorithm": {"name": algorithm, "hidden": [32, 32], "discriminator_hidden": [32, 32]}
        if algorithm.startswith("gofar")
        else {"name": algorithm, "hidden": [32, 32]},
        "updates": 10,
        "batch_size": 64,
        "dataset": {"transitions": 500, "cache_dir": str(cache)},
        "run_dir": str(run_dir),
        "log": {"backend": "none"},
        "progress": False,
        **over,
    }


def _gap(a: dict, b: dict) -> float:
    return max(
        float((x - b[k]).abs().max() / x.abs().max().clamp_min(1e-6))
        for k, x in a.items()
        if x.is_floating_point()
    )


def test_a_hand_written_torchrl_loop_trains_what_the_recipe_trains(cache, tmp_path):
    """The loop of docs/gofar_loss.md, over the trainer's own pieces, gives its weights."""
    recipe = Trainer(_config(cache, tmp_path / "a"), log=lambda *_: None)
    user = Trainer(_config(cache, tmp_path / "b"), log=lambda *_: None)
    assert _gap(recipe.algorithm.state_dict(), user.algorithm.state_dict()) == 0
    algo = user.algorithm
    buffer, loss, disc_loss, reward = (
        user.replay_buffer,
        algo.loss,
        algo.discriminator_loss,
        algo.reward,
    )
    torch.manual_seed(5)
    for k in range(10):
        recipe.stepper(k)
    torch.manual_seed(5)
    for k in range(10):
        batch = buffer.sample()
        d = disc_loss(batch)
        algo.discriminator_optimizer.zero_grad()
        (d["loss_discriminator"] + d["loss_gradient_penalty"]).backward()
        algo.discriminator_optimizer.step()
        with torch.no_grad():
            reward(batch)
        out = loss(batch)
        algo.optimizer.zero_grad()
        (out["loss_value"] + out["loss_actor"]).backward()
        algo.optimizer.step()
        if (k + 1) % algo.target_update_every == 0:
            algo.target_updater.step()
    assert _gap(recipe.algorithm.state_dict(), user.algorithm.state_dict()) == 0
    assert recipe.algorithm.optimizer.state  # it trained


def test_the_discriminator_cycle_runs_its_steps_on_their_own_batches(cache, tmp_path):
    cfg = _config(cache, tmp_path)
    cfg["algorithm"]["discriminator_schedule"] = "cycle"
    trainer = Trainer(cfg, log=lambda *_: None)
    step = trainer.stepper
    cycle = step.discriminator_cycle
    assert cycle == 20 and step.discriminator_due(0) == cycle and step.discriminator_due(1) == 0
    drawn = []
    sample = step.sample
    step.sample = lambda: drawn.append(1) or sample()
    step(0)
    assert len(drawn) == cycle + 1  # n discriminator batches + the update's own
    opt = trainer.algorithm.discriminator_optimizer
    assert all(int(s["step"]) == cycle for s in opt.state.values())
    step(1)
    assert len(drawn) == cycle + 2 and all(int(s["step"]) == cycle for s in opt.state.values())


def test_bf16_trains_with_float32_weights_and_close_losses(cache, tmp_path):
    fp32 = Trainer(_config(cache, tmp_path / "a"), log=lambda *_: None)
    bf16 = Trainer(_config(cache, tmp_path / "b", precision="bf16"), log=lambda *_: None)
    torch.manual_seed(0)
    h32 = [fp32.stepper(k) for k in range(5)]
    torch.manual_seed(0)
    h16 = [bf16.stepper(k) for k in range(5)]
    assert all(p.dtype == torch.float32 for p in bf16.algorithm.parameters())
    for state in bf16.algorithm.optimizer.state.values():
        assert state["exp_avg"].dtype == torch.float32
    for a, b in zip(h32, h16, strict=True):
        assert b["loss_value"].dtype == torch.float32 and torch.isfinite(b["loss_value"])
        # bfloat16 keeps ~3 significant digits: the same losses to ~1e-2
        torch.testing.assert_close(b["loss_value"], a["loss_value"], rtol=5e-2, atol=5e-2)
    assert 0 < _gap(fp32.algorithm.state_dict(), bf16.algorithm.state_dict()) < 0.1


@pytest.mark.slow
@pytest.mark.parametrize("algorithm", ["gofar", "ddpg", "ddpg:running", "am", "cql"])
def test_the_compiled_step_equals_the_eager_step(cache, tmp_path, algorithm):
    """The whole update as one graph (``fullgraph=True``: a graph break would raise) computes
    what the eager step computes; the methods with random draws (the penalty's interpolates,
    AM's and CQL's random actions) included, and the running normaliser (its statistics
    move between the compiled calls)."""
    algorithm, _, normalizer = algorithm.partition(":")
    configs = [_config(cache, tmp_path / "a", algorithm), _config(cache, tmp_path / "b", algorithm)]
    configs[1]["compile"] = True
    for config in configs:
        if normalizer:
            config["algorithm"]["normalizer"] = normalizer
    eager = Trainer(configs[0], log=lambda *_: None)
    compiled = Trainer(configs[1], log=print)
    assert compiled.stepper.compiled and not eager.stepper.compiled
    torch.manual_seed(3)
    h_eager = [eager.stepper(k) for k in range(6)]
    torch.manual_seed(3)
    h_compiled = [compiled.stepper(k) for k in range(6)]
    for a, b in zip(h_eager, h_compiled, strict=True):
        for key in a:
            torch.testing.assert_close(b[key], a[key], rtol=1e-4, atol=1e-5, msg=key)
    assert _gap(eager.algorithm.state_dict(), compiled.algorithm.state_dict()) < 1e-4
    # no host read in a compiled update: not in the graph, not in its guards (a 0-dim
    # float64 buffer under TorchRL's functional parameters made every call guard on its value)
    with torch.profiler.profile() as prof:
        compiled.stepper(6)
    reads = [
        e.key for e in prof.key_averages() if e.key in ("aten::item", "aten::_local_scalar_dense")
    ]
    assert not reads, reads


@pytest.mark.slow
def test_a_scheduled_learning_rate_does_not_recompile_the_compiled_step(cache, tmp_path):
    """A cosine schedule changes every update's rate: the compiled step reads it as a tensor
    (a guard on the optimiser's parameter groups recompiled every update until fullgraph's
    recompile limit raised) and follows the eager step through it."""
    configs = [
        _config(cache, tmp_path / name, "gcsl", lr_schedule="cosine", updates=12, compile=flag)
        for name, flag in (("eager", False), ("compiled", True))
    ]
    eager, compiled = (Trainer(c, log=lambda *_: None) for c in configs)
    rates = []
    for k in range(12):  # past the compiler's default limit of 8 recompiles
        for trainer in (eager, compiled):
            torch.manual_seed(k)
            trainer.stepper(k)
        rates.append(compiled.algorithm.optimizer.param_groups[0]["lr"])
    assert len(set(rates)) == 12
    assert _gap(eager.algorithm.state_dict(), compiled.algorithm.state_dict()) < 1e-4


def test_the_traced_adam_is_torchs_adam():
    """The compiled step's Adam arithmetic (run eagerly here) against torch's fused Adam, on
    the optimiser's own state, through a learning-rate change and a state_dict round trip."""
    from torchrl_gofar.training.update_step import _TracedAdam

    torch.manual_seed(0)
    net_a = torch.nn.Sequential(torch.nn.Linear(5, 7), torch.nn.Tanh(), torch.nn.Linear(7, 2))
    net_b = torch.nn.Sequential(torch.nn.Linear(5, 7), torch.nn.Tanh(), torch.nn.Linear(7, 2))
    net_b.load_state_dict(net_a.state_dict())
    groups = lambda net: [  # noqa: E731
        {"params": list(net[0].parameters()), "lr": 1e-2},
        {"params": list(net[2].parameters()), "lr": 3e-3},
    ]
    torch_adam = torch.optim.Adam(groups(net_a), fused=True)
    ours_opt = torch.optim.Adam(groups(net_b), fused=True)
    ours = _TracedAdam(ours_opt)
    for k in range(6):
        x = torch.randn(16, 5)
        if k == 3:  # a scheduled rate changes values, not the traced graph
            for opt in (torch_adam, ours_opt):
                opt.param_groups[1]["lr"] = 1e-3
        torch_adam.zero_grad()
        net_a(x).pow(2).mean().backward()
        torch_adam.step()
        ours.step(net_b(x).pow(2).mean(), ours.state())
    for a, b in zip(net_a.parameters(), net_b.parameters(), strict=True):
        torch.testing.assert_close(b, a, rtol=1e-5, atol=1e-6)  # float rounding
    # the state is the optimiser's own: torch's Adam resumes from it
    state = ours_opt.state_dict()
    torch.testing.assert_close(
        state["state"][0]["exp_avg"], torch_adam.state_dict()["state"][0]["exp_avg"]
    )
    assert float(state["state"][0]["step"]) == 6


def test_compile_refuses_what_it_cannot_trace(cache, tmp_path):
    trainer = Trainer(_config(cache, tmp_path, "gcsl"), log=lambda *_: None)
    loss = trainer.algorithm.loss
    sgd = torch.optim.SGD(loss.parameters(), lr=0.1)
    with pytest.raises(ValueError, match="torch.optim.Adam"):
        UpdateStep(loss, sgd, compile=True)
    decay = torch.optim.Adam(loss.parameters(), lr=0.1, weight_decay=0.01)
    with pytest.raises(ValueError, match="weight_decay"):
        UpdateStep(loss, decay, compile=True)


def test_the_packed_storage_gives_the_plain_storages_batches(cache, tmp_path):
    trainer = Trainer(_config(cache, tmp_path), log=lambda *_: None)
    data = trainer.dataset.data
    kw = {"sampler": RandomSampler(), "writer": ImmutableDatasetWriter(), "batch_size": 32}
    packed = TensorDictReplayBuffer(storage=PackedTensorStorage(data), **kw)
    plain = TensorDictReplayBuffer(storage=TensorStorage(data), **kw)
    assert isinstance(trainer.replay_buffer.storage, PackedTensorStorage)
    torch.manual_seed(1)
    a = packed.sample()
    torch.manual_seed(1)
    b = plain.sample()
    assert set(a.keys(True, True)) == set(b.keys(True, True))
    for key in b.keys(True, True):
        assert a[key].dtype == b[key].dtype and a[key].shape == b[key].shape, key
        assert torch.equal(a[key], b[key]), key
    assert len(packed) == len(plain) == data.batch_size[0]
    assert torch.equal(packed.storage.get(slice(3, 5))["action"], data["action"][3:5])


def test_bad_arguments_are_refused(cache, tmp_path):
    trainer = Trainer(_config(cache, tmp_path), log=lambda *_: None)
    algo = trainer.algorithm
    with pytest.raises(ValueError, match="together"):
        UpdateStep(algo.loss, algo.optimizer, discriminator_loss=algo.discriminator_loss)
    with pytest.raises(ValueError, match="precision"):
        UpdateStep(algo.loss, algo.optimizer, precision="fp16")
    with pytest.raises(ValueError, match="target_update_every"):
        UpdateStep(algo.loss, algo.optimizer, target_update_every=0)
    with pytest.raises(ValueError, match="no replay buffer"):
        UpdateStep(algo.loss, algo.optimizer).sample()


def test_the_library_losses_build_their_in_keys_at_construction(cache, tmp_path):
    """Lazy in_keys made a compiled update recompile on its second call (its guard read
    ``loss._in_keys is None``); TorchRL's own losses build them in ``__init__``."""
    from torchrl_gofar.objectives import (
        ActionableModelLoss,
        GCSLLoss,
        GoalDiscriminatorLoss,
        GoFARLoss,
        WGCSLLoss,
    )

    ours = (ActionableModelLoss, GCSLLoss, GoalDiscriminatorLoss, GoFARLoss, WGCSLLoss)
    seen = set()
    for algorithm in ("gofar", "gcsl", "wgcsl", "am"):
        cfg = _config(cache, tmp_path / algorithm, algorithm)
        built = Trainer(cfg, log=lambda *_: None, build_stepper=False)  # no step touched them
        assert built.stepper is None
        for loss in (built.algorithm.loss, built.algorithm.discriminator_loss):
            if isinstance(loss, ours):
                assert loss._in_keys is not None, type(loss).__name__
                seen.add(type(loss))
    assert seen == set(ours)


def test_a_config_that_still_sets_fast_path_is_told_it_is_gone():
    import subprocess
    import sys

    from torchrl_gofar.training import resolve_config

    with pytest.warns(UserWarning, match="fast path is gone"):
        cfg = resolve_config({"fast_path": True})
    assert "fast_path" not in cfg
    recipe = Path(__file__).resolve().parents[1] / "recipes" / "train.py"
    out = subprocess.run(
        [sys.executable, str(recipe), "fast_path=false", "batch_size=0"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert "fast_path=false is ignored: the plain-tensor fast path is gone" in out.stderr
    assert out.returncode == 1 and "batch_size must be an integer >= 1" in out.stderr


def test_the_running_normaliser_holds_the_statistics_of_the_batches_it_was_given(cache, tmp_path):
    """``algorithm.normalizer=running``: mean / std of exactly the sampled, relabelled
    batches (brute force over the same batches), in the online and the target networks."""
    config = _config(cache, tmp_path / "r", algorithm="ddpg")
    config["algorithm"]["normalizer"] = "running"
    trainer = Trainer(config, log=lambda *_: None)
    step = trainer.stepper
    obs_norm, goal_norm = step.running_normalizers.values()
    assert float(obs_norm.count) == 0 and torch.equal(obs_norm.mean, torch.zeros(obs_norm.dim))
    seen_obs, seen_goal = [], []
    for k in range(4):
        batch = step.sample()
        seen_obs.append(batch["observation"].clone())
        seen_goal.append(batch["desired_goal"].clone())
        step.update(batch, k)
    obs = torch.cat(seen_obs).double()
    goal = torch.cat(seen_goal).double()
    for norm, x in ((obs_norm, obs), (goal_norm, goal)):
        torch.testing.assert_close(norm.mean, x.mean(0).float(), rtol=1e-5, atol=1e-6)
        std = x.std(0, unbiased=False).clamp_min(norm.eps).float()
        torch.testing.assert_close(norm.std, std, rtol=1e-4, atol=1e-6)
    buffers = dict(trainer.algorithm.loss.named_buffers())
    targets = [n for n in buffers if n.startswith("target_") and "normalizer.mean" in n]
    assert len(targets) == 4  # actor and critic targets, observation and goal each
    for name in targets:
        assert torch.equal(buffers[name], buffers[name.removeprefix("target_")])
    # the evaluated actor reads the same statistics
    actor_means = [
        b for n, b in trainer.algorithm.named_buffers() if n.endswith("obs_normalizer.mean")
    ]
    assert actor_means and all(torch.equal(m, obs_norm.mean) for m in actor_means)


def test_the_dataset_normaliser_does_not_move(cache, tmp_path):
    trainer = Trainer(_config(cache, tmp_path / "d", algorithm="ddpg"), log=lambda *_: None)
    assert trainer.stepper.running_normalizers == {}
    before = {n: b.clone() for n, b in trainer.algorithm.named_buffers() if "normalizer" in n}
    for k in range(3):
        trainer.stepper(k)
    after = dict(trainer.algorithm.named_buffers())
    assert all(torch.equal(b, after[n]) for n, b in before.items())
