"""One harness for every loss, in the pattern of TorchRL's own loss tests.

Each method's loss (and GoFAR's discriminator loss) is built the way the
recipe builds it and checked for the TorchRL conventions a user relies on
when dropping it into a TorchRL training loop: keyword-tensor calls,
reductions, the loss mask, ``set_keys``, ``select_out_keys``, state dicts,
``reset_parameters_recursive`` and ``torch.compile`` without graph breaks.
"""

from __future__ import annotations

import copy

import pytest
import torch
from tensordict import TensorDict

from torchrl_gofar.training import Trainer, available_algorithms

ALGORITHMS = available_algorithms()
#: each method's built OfflineAlgorithm (and task), filled by the ``built`` fixture
_BUILT: dict[str, tuple] = {}


def _config(cache, run_dir, algorithm):
    return {
        "task": {"name": "FetchReach"},
        "algorithm": {"name": algorithm, "hidden": [32, 32]},
        "batch_size": 16,
        "num_threads": 1,
        "dataset": {"transitions": 500, "cache_dir": str(cache)},
        "run_dir": str(run_dir),
        "progress": False,
        "log": {"backend": "none"},
    }


@pytest.fixture(scope="module", params=ALGORITHMS)
def built(request, cache, tmp_path_factory):
    """(algorithm name, its loss, a training batch, the discriminator loss or None)."""
    name = request.param
    trainer = Trainer(_config(cache, tmp_path_factory.mktemp(name), name), log=lambda *_: None)
    trainer.start()
    torch.manual_seed(0)
    batch = trainer.stepper.sample().clone()
    algo = trainer.algorithm
    _BUILT[name] = (algo, trainer.task)
    yield name, algo.loss, batch, getattr(algo, "discriminator_loss", None)
    trainer.close()
    trainer._unlock()


def _losses(out: TensorDict) -> dict[str, torch.Tensor]:
    return {k: v for k, v in out.items() if k.startswith("loss_")}


def _call(loss, batch, seed=0):
    torch.manual_seed(seed)  # AM / CQL draw random actions; both calls see the same draws
    return loss(batch.clone())


def test_keyword_tensor_call_equals_tensordict_call(built):
    name, loss, batch, _ = built
    expected = _losses(_call(loss, batch))
    kwargs = {"_".join(k) if isinstance(k, tuple) else k: batch.get(k) for k in loss.in_keys}
    kwargs = {k: v for k, v in kwargs.items() if v is not None}
    torch.manual_seed(0)
    values = loss(**kwargs)
    values = values if isinstance(values, tuple) else (values,)
    got = dict(zip(loss.out_keys, values, strict=False))
    for key, value in expected.items():
        assert key in got, f"{name}: {key} missing from the keyword call's outputs {list(got)}"
        torch.testing.assert_close(got[key], value)


def test_out_keys_are_complete_and_selectable(built):
    name, loss, batch, _ = built
    out = _call(loss, batch)
    written = set(_losses(out))
    assert written <= set(loss.out_keys), f"{name} writes {written - set(loss.out_keys)}"
    selected = copy.deepcopy(loss)
    first = sorted(written)[0]
    selected.select_out_keys(first)
    assert set(_losses(_call(selected, batch))) == {first}


@pytest.mark.parametrize("reduction", ["sum", "none"])
def test_reduction(built, reduction):
    name, loss, batch, _ = built
    mean = _losses(_call(loss, batch))
    other = copy.deepcopy(loss)
    other.reduction = reduction
    if reduction == "none" and name == "gofar_kl":  # the KL dual is normalised over the batch
        with pytest.raises(ValueError, match="per-transition terms"):
            _call(other, batch)
        return
    reduced = _losses(_call(other, batch))
    n = batch.batch_size.numel()
    for key, value in mean.items():
        got = reduced[key]
        if reduction == "sum":
            assert got.shape == value.shape
            torch.testing.assert_close(got, value * n, rtol=1e-5, atol=1e-5)
        else:
            assert got.shape[:1] == batch.batch_size, f"{name}.{key}: {tuple(got.shape)}"
            torch.testing.assert_close(got.mean(), value, rtol=1e-5, atol=1e-5)


#: losses that draw random actions per transition: a subset draws other numbers
RANDOM_DRAWS = {"am", "cql"}


#: make_iql_loss / make_cql_loss cut a masked batch to its kept rows (TorchRL 0.14.1's
#: IQLLoss drops the mask in its value loss, CQLLoss's regulariser reads masked rows)


def test_the_loss_mask_is_honoured(built):
    """Masked transitions change nothing, whatever they hold; kept ones count as a subset."""
    name, loss, batch, _ = built
    keep = torch.arange(batch.batch_size[0]) % 3 != 0
    masked = batch.clone()
    masked.set(("collector", "mask"), keep)
    junk = masked.clone()
    for key in ("observation", "action", ("next", "observation"), ("next", "reward")):
        value = junk.get(key)
        value[~keep] = value[~keep] * 7 + 3  # far from the data, still finite
    got = _losses(_call(loss, masked))
    for key, value in _losses(_call(loss, junk)).items():
        torch.testing.assert_close(value, got[key], rtol=1e-5, atol=1e-5, msg=f"{name}.{key}")
    if name in RANDOM_DRAWS:
        return
    for key, value in _losses(_call(loss, batch[keep])).items():
        torch.testing.assert_close(got[key], value, rtol=1e-5, atol=1e-5, msg=f"{name}.{key}")


def test_set_keys_changes_what_is_read(built):
    name, loss, batch, _ = built
    renamed = copy.deepcopy(loss)
    renamed.set_keys(reward="my_reward") if "reward" in renamed.tensor_keys.__dict__ else None
    key = "reward" if "reward" in renamed.tensor_keys.__dict__ else None
    if key is None:
        pytest.skip(f"{name} reads no reward")
    moved = batch.clone()
    moved.set(("next", "my_reward"), moved.get(("next", "reward")))
    del moved["next", "reward"]
    expected = _losses(_call(loss, batch))
    got = _losses(_call(renamed, moved))
    for k, v in expected.items():
        torch.testing.assert_close(got[k], v)


def test_state_dict_round_trip_and_reset(built):
    name, loss, batch, _ = built
    state = copy.deepcopy(loss.state_dict())
    fresh = copy.deepcopy(loss)
    torch.manual_seed(1234)  # not the seed the networks were built from
    fresh.reset_parameters_recursive()
    changed = [
        k
        for k, v in fresh.state_dict().items()
        if v.is_floating_point() and v.numel() > 1 and not torch.equal(v, state[k])
    ]
    assert changed, f"{name}: reset_parameters_recursive changed nothing"
    fresh.load_state_dict(state)
    for k, v in fresh.state_dict().items():
        assert torch.equal(v, state[k]), k
    expected = _losses(_call(loss, batch))
    for k, v in _losses(_call(fresh, batch)).items():
        torch.testing.assert_close(v, expected[k])


def test_compiles_without_graph_breaks(built):
    name, loss, batch, _ = built
    import torch._dynamo as dynamo

    dynamo.reset()
    explanation = dynamo.explain(loss)(batch.clone())
    assert explanation.graph_break_count == 0, (
        f"{name}: {explanation.graph_break_count} graph breaks: "
        + "; ".join(str(b.reason)[:120] for b in explanation.break_reasons[:4])
    )


#: TorchRL 0.14.1's own losses: ``convert_to_functional(expand_dim=num_qvalue_nets)``
#: resamples the expanded critics with ``.item()`` (no meta build) and their forwards
#: read ``.data`` (not allowed under ``torch.vmap``)
TORCHRL_FUNCTIONAL_GAPS = {"iql", "cql"}


def test_builds_on_the_meta_device_and_materializes(built):
    """Shapes without storage; materialize() with the real build's state equals it."""
    name, loss, batch, _ = built
    from torchrl_gofar.networks import InputNormalizer
    from torchrl_gofar.training import build_algorithm

    algo, task = _BUILT[name]
    if name in TORCHRL_FUNCTIONAL_GAPS:
        pytest.xfail("TorchRL 0.14.1: convert_to_functional(expand_dim=...) calls .item()")
    with torch.device("meta"):
        norms = (InputNormalizer(task.obs_dim), InputNormalizer(task.goal_dim))
        meta = build_algorithm(name, task, norms, algo._build_spec[2])
    assert meta.is_meta and not algo.is_meta
    assert all(t.is_meta for t in meta.state_dict().values())
    shapes = {k: v.shape for k, v in algo.state_dict().items()}
    assert {k: v.shape for k, v in meta.state_dict().items()} == shapes
    real = meta.materialize("cpu", algo.state_dict())
    assert not real.is_meta
    assert (real.target_updater is None) == (algo.target_updater is None)
    expected = _losses(_call(loss, batch))
    for key, value in _losses(_call(real.loss, batch)).items():
        torch.testing.assert_close(value, expected[key], msg=f"{name}.{key}")
    with pytest.raises(ValueError, match="meta device"):
        real.materialize()


def _stacked_check(name, loss, batch, randomness="different"):
    from torchrl_gofar.objectives import StackedLoss

    _call(loss, batch)  # an eager call first: the stack must not reuse what it cached
    other = copy.deepcopy(loss)
    torch.manual_seed(99)
    other.reset_parameters_recursive()
    members = [loss, other]
    for member in members:
        # TorchRL losses cache detached views of their parameters (DDPG's critic); a deep
        # copy carries a copy of that cache, which the reset above leaves behind
        getattr(member, "_erase_cache", lambda: None)()
    stacked = StackedLoss(members, randomness=randomness)
    torch.manual_seed(0)  # with "same", the members draw what a separate call draws
    out = stacked(batch.clone())
    total = sum(v.sum() for k, v in out.items() if k.startswith("loss_"))
    total.backward()
    for k, member in enumerate(members):
        member = copy.deepcopy(member)
        separate = _losses(_call(member, batch))
        assert set(separate) <= set(out.keys())
        for key, value in separate.items():
            assert out[key].shape == (2, *value.shape)
            if name not in RANDOM_DRAWS:
                torch.testing.assert_close(out[key][k], value, rtol=1e-4, atol=1e-5, msg=key)
        if name in RANDOM_DRAWS:
            continue
        member.zero_grad()
        sum(separate.values()).backward()
        for set_name in stacked.names:
            grads = stacked.params.get(set_name)
            for key, p in getattr(member, set_name).items(True, True):
                if isinstance(p, torch.nn.Parameter) and p.grad is not None:
                    torch.testing.assert_close(
                        grads.get(key).grad[k], p.grad, rtol=1e-4, atol=1e-6, msg=str(key)
                    )
    # member() gives an ordinary loss back; soft_update is SoftUpdate's lerp
    back = stacked.member(1)
    for key, value in _losses(_call(back, batch)).items():
        if name not in RANDOM_DRAWS:
            torch.testing.assert_close(value, _losses(_call(other, batch))[key])
    targets = [n for n in stacked.names if n.startswith("target_")]
    if targets:
        before = stacked.params.get(targets[0]).clone()
        stacked.soft_update(0.25)
        online = stacked.params.get(targets[0][len("target_") :])
        after = stacked.params.get(targets[0])
        lerped = 0
        for key, value in online.items(include_nested=True, leaves_only=True):
            if isinstance(value, torch.nn.Parameter):  # SoftUpdate's lerp
                expected = before.get(key) * 0.75 + value.data * 0.25
                lerped += 1
            else:  # buffers (normaliser statistics) stay, as SoftUpdate leaves them
                expected = before.get(key)
            torch.testing.assert_close(after.get(key).data, expected, msg=str(key))
        assert lerped > 0


def test_k_stacked_parameter_sets_equal_separate_losses(built):
    """Two members in one vmapped loss: each member's losses and gradients are its own."""
    name, loss, batch, disc = built
    if name in TORCHRL_FUNCTIONAL_GAPS:
        from torchrl_gofar.objectives import StackedLoss

        # refused with one clear error: IQL reads .data in forward (not allowed under
        # vmap), CQL also holds a parameter (log_alpha) outside its functional sets
        with pytest.raises((RuntimeError, ValueError), match="under torch.vmap|outside"):
            StackedLoss([loss, copy.deepcopy(loss)])(batch.clone())
        pytest.xfail("TorchRL 0.14.1's IQL / CQL cannot be stacked (refused clearly)")
    _stacked_check(name, copy.deepcopy(loss), batch)
    if disc is not None:
        # the gradient penalty's interpolates are random: "same" draws the separate call's
        _stacked_check(f"{name}/discriminator", copy.deepcopy(disc), batch, randomness="same")


def test_stacked_loss_refuses_mixed_or_unstackable_losses(built):
    name, loss, batch, disc = built
    from torchrl_gofar.objectives import StackedLoss

    with pytest.raises(ValueError, match="at least one"):
        StackedLoss([])
    if disc is not None:
        with pytest.raises(ValueError, match="one class"):
            StackedLoss([loss, disc])
    if name == "cql":  # log_alpha lies outside its functional sets
        with pytest.raises(ValueError, match="outside its functional sets"):
            StackedLoss([loss, loss])
        return
    stacked = StackedLoss([loss, loss], shared_batch=False)
    with pytest.raises(ValueError, match="leading member dimension"):
        stacked(batch.clone())


def test_multi_step_value_estimators_are_refused_clearly(built):
    """Offline data are one-step transitions: TD(0) only, and TD(1) / TD(lambda) say so."""
    from torchrl.objectives.utils import ValueEstimators

    name, loss, batch, _ = built
    if name in ("iql", "cql"):
        pytest.skip("TorchRL's own IQL / CQL implement TD(1) / TD(lambda) with its semantics")
    if not hasattr(loss, "make_value_estimator") or name == "gcsl":
        pytest.skip(f"{name} has no value estimator")
    for kind in (ValueEstimators.TD1, ValueEstimators.TDLambda):
        with pytest.raises(NotImplementedError, match="TD0"):
            copy.deepcopy(loss).make_value_estimator(kind)
