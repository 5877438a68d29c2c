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


def _config(cache, run_dir, algorithm):
    return {
        "task": {"name": "FetchReach"},
        "algorithm": {"name": algorithm, "hidden": [32, 32]},
        "batch_size": 16,
        "fast_path": False,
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


#: TorchRL 0.14.1's own losses, built unchanged by make_iql_loss / make_cql_loss
TORCHRL_MASK_GAPS = {
    "iql": "IQLLoss.qvalue_loss selects its keys before _reduce_loss and drops the mask",
    "cql": "CQLLoss's loss_cql depends on the content of masked transitions",
}


def test_the_loss_mask_is_honoured(built):
    """Masked transitions change nothing, whatever they hold; kept ones count as a subset."""
    name, loss, batch, _ = built
    if name in TORCHRL_MASK_GAPS:
        pytest.xfail(f"TorchRL 0.14.1: {TORCHRL_MASK_GAPS[name]}")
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
