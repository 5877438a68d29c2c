"""EpisodicDataset: layout, episode index, save/load integrity, replay buffer, mixtures."""

from __future__ import annotations

import json
import os
import warnings
from pathlib import Path

import pytest
import torch
from tensordict import MemoryMappedTensor, TensorDict
from torchrl.envs.transforms import Transform
from toy_tasks import _reward, _success, toy_task

import torchrl_gofar.data.dataset as dataset_module
from torchrl_gofar.data import (
    FORMAT_VERSION,
    DatasetCorruptedError,
    DatasetError,
    DatasetFormatError,
    DatasetTaskMismatchError,
    EpisodicDataset,
    mix_datasets,
)
from torchrl_gofar.envs import registry
from torchrl_gofar.envs.registry import register_task

OBS, GOAL, ACT, T = 4, 2, 3, 6


def _make_task(name, obs=OBS, goal=GOAL, act=ACT, steps=T):
    return toy_task(name, obs, goal, act, steps)


@pytest.fixture
def task():
    t = register_task(_make_task("_TestDataToy"), overwrite=True)
    yield t
    registry._TASKS.pop(t.name, None)


@pytest.fixture
def other_task():
    t = register_task(_make_task("_TestDataOther"), overwrite=True)
    yield t
    registry._TASKS.pop(t.name, None)


def _episodes(e=5, steps=T, seed=0, action_value=None):
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(e, steps + 1, OBS, generator=g)
    ag = torch.randn(e, steps + 1, GOAL, generator=g)
    goal = torch.randn(e, steps, GOAL, generator=g)
    u = torch.rand(e, steps, ACT, generator=g) * 2 - 1
    if action_value is not None:
        u = torch.full_like(u, action_value)
    return obs, ag, goal, u


def _dataset(task, e=5, seed=0, **kwargs):
    return EpisodicDataset.from_episodes(
        *_episodes(e, seed=seed, **kwargs),
        task=task,
        metadata={"policy": "random", "seeds": [seed]},
    )


def _variable(task, lengths=(1, 3, 7, 2)):
    g = torch.Generator().manual_seed(1)
    eps = [
        {
            "obs": torch.randn(n + 1, OBS, generator=g),
            "ag": torch.randn(n + 1, GOAL, generator=g),
            "g": torch.randn(n, GOAL, generator=g),
            "actions": torch.randn(n, ACT, generator=g),
        }
        for n in lengths
    ]
    return EpisodicDataset.from_episode_list(eps, task=task, metadata={"policy": "test"}), eps


def _leaves(td):
    return {k: v for k, v in td.items(include_nested=True, leaves_only=True)}


def _assert_same(a, b):
    la, lb = _leaves(a), _leaves(b)
    assert set(la) == set(lb)
    for k in la:
        assert la[k].dtype == lb[k].dtype, k
        assert torch.equal(la[k], lb[k]), k


# --------------------------------------------------------------------------- layout


def test_from_episodes_layout_and_rewards(task):
    obs, ag, goal, u = _episodes(4)
    ds = EpisodicDataset.from_episodes(obs, ag, goal, u, task=task)
    n = 4 * T
    assert len(ds) == n and ds.num_episodes == 4
    d = ds.data
    assert torch.equal(d["observation"], obs[:, :-1].reshape(n, OBS))
    assert torch.equal(d["next", "observation"], obs[:, 1:].reshape(n, OBS))
    assert torch.equal(d["achieved_goal"], ag[:, :-1].reshape(n, GOAL))
    assert torch.equal(d["next", "achieved_goal"], ag[:, 1:].reshape(n, GOAL))
    assert torch.equal(d["desired_goal"], goal.reshape(n, GOAL))
    assert torch.equal(d["next", "desired_goal"], goal.reshape(n, GOAL))
    expected_r = _reward(ag[:, 1:], goal).reshape(n, 1)
    assert torch.equal(d["next", "reward"], expected_r)
    assert torch.equal(d["next", "is_success"], _success(ag[:, 1:], goal).reshape(n, 1))
    assert d["next", "reward"].dtype == torch.float32 and d["next", "done"].dtype == torch.bool
    last = (torch.arange(n) % T == T - 1).reshape(n, 1)
    assert torch.equal(d["next", "done"], last)
    assert torch.equal(d["next", "truncated"], last)
    assert not d["next", "terminated"].any()
    assert torch.equal(d["episode"], torch.arange(n) // T)
    assert torch.equal(d["step"], torch.arange(n) % T)


def test_from_episodes_given_reward_and_terminal(task):
    obs, ag, goal, u = _episodes(3)
    term = torch.zeros(3, T, dtype=torch.bool)
    term[1, -1] = True
    ds = EpisodicDataset.from_episodes(
        obs, ag, goal, u, task=task, reward=torch.ones(3, T), terminated=term
    )
    d = ds.data
    assert torch.equal(d["next", "reward"], torch.ones(3 * T, 1))
    assert torch.equal(d["next", "terminated"].reshape(3, T), term)
    assert torch.equal(d["next", "truncated"].reshape(3, T)[:, -1], torch.tensor([1, 0, 1]).bool())
    term[0, 2] = True
    with pytest.raises(DatasetError, match="terminated before its episode's last step"):
        EpisodicDataset.from_episodes(obs, ag, goal, u, task=task, terminated=term)


def test_shape_mismatch_with_task(task):
    obs, ag, goal, u = _episodes(2)
    with pytest.raises(DatasetTaskMismatchError, match="expected"):
        EpisodicDataset.from_episodes(obs[..., :3], ag, goal, u, task=task)
    with pytest.raises(DatasetError, match="expected"):
        EpisodicDataset.from_episodes(obs, ag[:, :-1], goal, u, task=task)


def test_episode_index_variable_length(task):
    lengths = (1, 3, 7, 2)
    ds, eps = _variable(task, lengths)
    assert ds.episode_length.tolist() == list(lengths)
    assert ds.episode_start.tolist() == [0, 1, 4, 11]
    assert ds.episode_end.tolist() == [1, 4, 11, 13]
    assert ds.episode_start.dtype == torch.int64
    assert ds.data["step"].tolist() == [0, 0, 1, 2, 0, 1, 2, 3, 4, 5, 6, 0, 1]
    assert ds.data["episode"].tolist() == [0, 1, 1, 1, 2, 2, 2, 2, 2, 2, 2, 3, 3]
    done = ds.data["next", "done"].reshape(-1)
    assert done.nonzero().reshape(-1).tolist() == [0, 3, 10, 12]
    for i, ep in enumerate(eps):
        part = ds.episode(i)
        assert torch.equal(part["observation"], ep["obs"][:-1])
        assert torch.equal(part["next", "observation"], ep["obs"][1:])
        assert torch.equal(part["desired_goal"], ep["g"])
    stats = ds.episode_stats()
    assert stats["num_episodes"] == 4 and stats["mean_length"] == pytest.approx(13 / 4)
    assert stats["min_length"] == 1 and stats["max_length"] == 7
    final = ds.data["next", "is_success"].reshape(-1)[ds.episode_end - 1].float().mean()
    assert stats["success_rate"] == pytest.approx(float(final))


def test_episode_index_validation(task):
    ds, _ = _variable(task)
    base = ds.data

    def broken(edit):
        data = base.clone()
        edit(data)
        return data

    def swap(d):  # rows of episode 2 and 3 interleaved: not contiguous
        d["episode"][10], d["episode"][11] = 3, 2

    cases = {
        "stored contiguously": swap,
        "step": lambda d: d["step"].__setitem__(5, 3),
        "done must be True": lambda d: d["next", "done"].__setitem__(3, False),
        "does not end": lambda d: d["next", "done"].__setitem__(5, True),
        "ids start at 0": lambda d: d["episode"].add_(1),
        "terminated | truncated": lambda d: d["next", "truncated"].__setitem__(3, False),
    }
    for message, edit in cases.items():
        with pytest.raises(DatasetError, match=message):
            EpisodicDataset(broken(edit), task=task)
    missing = base.clone().exclude(("next", "is_success"))
    with pytest.raises(DatasetError, match="lacks"):
        EpisodicDataset(missing, task=task)
    wrong_dtype = base.clone()
    wrong_dtype["step"] = wrong_dtype["step"].int()
    with pytest.raises(DatasetError, match="dtype"):
        EpisodicDataset(wrong_dtype, task=task)


# --------------------------------------------------------------------------- save / load


def test_round_trip_memmapped(task, tmp_path):
    ds, _ = _variable(task)
    checksum = ds.compute_checksum()
    out = ds.save(tmp_path / "ds")
    assert out == (tmp_path / "ds").absolute() and ds.checksum == checksum
    loaded = EpisodicDataset.load(tmp_path / "ds")
    assert loaded.task is task and loaded.task_name == task.name
    _assert_same(loaded.data, ds.data)
    assert loaded.checksum == checksum and loaded.compute_checksum() == checksum
    assert torch.equal(loaded.episode_start, ds.episode_start)
    assert torch.equal(loaded.episode_length, ds.episode_length)
    assert loaded.metadata == {"policy": "test"}
    for key, value in _leaves(loaded.data).items():
        assert isinstance(value, MemoryMappedTensor), key
        assert Path(value.filename).resolve().is_relative_to((tmp_path / "ds").resolve())
    meta = loaded.file_metadata
    assert meta["format_version"] == FORMAT_VERSION
    assert meta["task"] == task.name and meta["obs_dim"] == OBS and meta["goal_dim"] == GOAL
    assert meta["action_dim"] == ACT and meta["max_steps"] == T
    assert meta["num_transitions"] == 13 and meta["num_episodes"] == 4
    assert meta["policy"] == "test" and "created" in meta
    for pkg in ("torch", "torchrl", "tensordict", "numpy", "gymnasium"):
        assert pkg in meta["versions"]
    # the CPU and the kernel levels, for tracing a checksum that differs on another machine
    assert meta["machine"]["cpu_model"] and meta["machine"]["cpu_count"] >= 1
    assert "torch_cpu_capability" in meta["machine"] and "numpy_simd" in meta["machine"]
    # the same content gives the same checksum whatever the creation time
    ds.save(tmp_path / "again")
    assert EpisodicDataset.load(tmp_path / "again").checksum == checksum
    # a loaded (memory-mapped) dataset can itself be saved elsewhere
    loaded.save(tmp_path / "copy")
    assert EpisodicDataset.load(tmp_path / "copy").checksum == checksum


def test_save_refuses_to_overwrite(task, tmp_path):
    ds = _dataset(task, e=2)
    other = _dataset(task, e=3, seed=1)
    ds.save(tmp_path / "ds")
    with pytest.raises(FileExistsError, match="overwrite=True"):
        other.save(tmp_path / "ds")
    other.save(tmp_path / "ds", overwrite=True)
    assert EpisodicDataset.load(tmp_path / "ds").num_episodes == 3
    (tmp_path / "notes").mkdir()
    (tmp_path / "notes" / "keep.txt").write_text("important")
    with pytest.raises(FileExistsError, match="not a dataset"):
        ds.save(tmp_path / "notes", overwrite=True)
    assert (tmp_path / "notes" / "keep.txt").read_text() == "important"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds", "notes"]


@pytest.fixture
def saved(task, tmp_path):
    ds, _ = _variable(task)
    ds.save(tmp_path / "ds")
    return tmp_path / "ds"


def _meta(path):
    return json.loads((path / "metadata.json").read_text())


def test_truncated_tensor_file(saved):
    f = saved / _meta(saved)["tensors"]["observation"]["file"]
    data = f.read_bytes()
    f.write_bytes(data[:-5])
    with pytest.raises(DatasetCorruptedError, match="truncated"):
        EpisodicDataset.load(saved)
    with pytest.raises(DatasetCorruptedError, match="truncated"):
        EpisodicDataset.load(saved, verify=False)


def test_flipped_byte_detected(saved):
    f = saved / _meta(saved)["tensors"]["next/achieved_goal"]["file"]
    data = bytearray(f.read_bytes())
    data[7] ^= 0x01
    f.write_bytes(bytes(data))
    with pytest.raises(DatasetCorruptedError, match="checksum mismatch in 'next/achieved_goal'"):
        EpisodicDataset.load(saved)
    with pytest.warns(UserWarning, match="without checksum verification"):
        EpisodicDataset.load(saved, verify=False)


def test_edited_metadata_detected(saved):
    meta = _meta(saved)
    meta["num_transitions"] = 12
    (saved / "metadata.json").write_text(json.dumps(meta))
    with pytest.raises(DatasetCorruptedError, match="modified"):
        EpisodicDataset.load(saved)
    (saved / "metadata.json").write_text('{"format": ')
    with pytest.raises(DatasetCorruptedError, match="not valid JSON"):
        EpisodicDataset.load(saved)


def test_unknown_format_version(saved):
    meta = _meta(saved)
    meta["format_version"] = FORMAT_VERSION + 1
    meta["metadata_sha256"] = dataset_module._metadata_digest(meta)
    (saved / "metadata.json").write_text(json.dumps(meta))
    with pytest.raises(DatasetFormatError, match="format version"):
        EpisodicDataset.load(saved)


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("shape", "abc", "a shape of integers"),
        ("tensors", None, "'tensors' must map"),
        ("num_episodes", -3, "num_episodes must be an integer"),
        ("checksum", [], "'checksum' must hold"),
    ],
)
def test_crafted_metadata_with_a_valid_digest_is_one_clear_error(saved, field, value, message):
    """The digest catches accidents; a crafted file recomputes it (was: raw ValueError /
    AttributeError)."""
    meta = _meta(saved)
    if field == "shape":
        meta["tensors"][sorted(meta["tensors"])[0]]["shape"] = value
    else:
        meta[field] = value
    meta.pop("metadata_sha256")
    meta["metadata_sha256"] = dataset_module._metadata_digest(meta)
    (saved / "metadata.json").write_text(json.dumps(meta))
    with pytest.raises(DatasetCorruptedError, match=message):
        EpisodicDataset.load(saved)


def test_wrong_task(saved, other_task):
    with pytest.raises(
        DatasetTaskMismatchError,
        match="dataset was collected for _TestDataToy, you asked for _TestDataOther",
    ):
        EpisodicDataset.load(saved, task=other_task)
    same_name_other_dims = _make_task("_TestDataToy", obs=OBS + 1)
    with pytest.raises(DatasetTaskMismatchError, match="obs_dim"):
        EpisodicDataset.load(saved, task=same_name_other_dims)


def test_unregistered_task_loads_with_warning(saved, task):
    registry._TASKS.pop(task.name)
    with pytest.warns(UserWarning, match="not registered"):
        ds = EpisodicDataset.load(saved)
    assert ds.task is None and ds.task_name == task.name and ds.obs_dim == OBS


def test_missing_files(saved, tmp_path):
    with pytest.raises(FileNotFoundError):
        EpisodicDataset.load(tmp_path / "nowhere")
    (saved / _meta(saved)["tensors"]["next/reward"]["file"]).unlink()
    with pytest.raises(DatasetCorruptedError, match="missing"):
        EpisodicDataset.load(saved)
    (saved / "metadata.json").unlink()
    with pytest.raises(DatasetFormatError, match="no metadata.json"):
        EpisodicDataset.load(saved)


def test_tensordict_layout_file_checked(saved):
    layout = saved / "data" / "meta.json"
    layout.write_text(layout.read_text().replace('"cpu"', '"meta"', 1))
    with pytest.raises(DatasetCorruptedError, match="meta.json"):
        EpisodicDataset.load(saved)
    layout.unlink()
    with pytest.raises(DatasetCorruptedError, match="missing"):
        EpisodicDataset.load(saved)


class _Interrupt(Exception):
    pass


def _raise(*args, **kwargs):
    raise _Interrupt("simulated crash")


def test_interrupted_save_leaves_nothing(task, tmp_path, monkeypatch):
    ds = _dataset(task, e=3)
    monkeypatch.setattr("torchrl_gofar.data.dataset._fsync_tree", _raise)
    with pytest.raises(_Interrupt):
        ds.save(tmp_path / "ds")
    assert list(tmp_path.iterdir()) == []
    # interrupting an overwrite keeps the old dataset intact
    monkeypatch.undo()
    _dataset(task, e=2).save(tmp_path / "ds")
    monkeypatch.setattr("torchrl_gofar.data.dataset._fsync_tree", _raise)
    with pytest.raises(_Interrupt):
        ds.save(tmp_path / "ds", overwrite=True)
    assert [p.name for p in tmp_path.iterdir()] == ["ds"]
    assert EpisodicDataset.load(tmp_path / "ds").num_episodes == 2


@pytest.mark.parametrize("crash_in", ["_hash_files", "_fsync_tree"])
def test_hard_crash_leaves_nothing_loadable(task, tmp_path, monkeypatch, crash_in):
    # a crash where even the clean-up does not run (power cut, SIGKILL)
    ds = _dataset(task, e=3)
    monkeypatch.setattr("torchrl_gofar.data.dataset._remove_tree", lambda path: None)
    monkeypatch.setattr(f"torchrl_gofar.data.dataset.{crash_in}", _raise)
    with pytest.raises(_Interrupt):
        ds.save(tmp_path / "ds")
    assert not (tmp_path / "ds").exists()
    (partial,) = list(tmp_path.iterdir())
    assert partial.name.startswith(".ds.partial-")
    with pytest.raises(DatasetFormatError):
        EpisodicDataset.load(partial)
    renamed = tmp_path / "renamed"
    os.rename(partial, renamed)
    if crash_in == "_hash_files":  # metadata.json is written last: not there yet
        with pytest.raises(DatasetFormatError, match="no metadata.json"):
            EpisodicDataset.load(renamed)


# --------------------------------------------------------------------------- replay buffer


class _Mark(Transform):
    def _call(self, td):
        td.set("marked", torch.ones(td.shape, dtype=torch.bool))
        return td

    def forward(self, td):
        return self._call(td)


def test_to_replay_buffer_no_copy(saved):
    ds = EpisodicDataset.load(saved)
    rb = ds.to_replay_buffer(32, transforms=[_Mark()])
    storage = rb.storage._storage
    for key, value in _leaves(ds.data).items():
        assert storage.get(key).data_ptr() == value.data_ptr(), key
        assert isinstance(storage.get(key), MemoryMappedTensor)
    assert len(rb) == len(ds)
    batch = rb.sample()
    assert batch.batch_size == torch.Size([32])
    for key in ("episode", "step", "index", "marked"):
        assert key in batch.keys(), key
    idx = batch["index"]
    assert torch.equal(batch["episode"], ds.data["episode"][idx])
    assert torch.equal(batch["step"], ds.data["step"][idx])
    assert torch.equal(batch["observation"], ds.data["observation"][idx])
    assert torch.equal(batch["next", "reward"], ds.data["next", "reward"][idx])
    with pytest.raises(RuntimeError, match="doesn't allow writing"):
        rb.extend(ds.data[:2].clone())


def test_to_replay_buffer_in_memory_and_sampler(task):
    from torchrl.data import SamplerWithoutReplacement

    ds = _dataset(task, e=4)
    rb = ds.to_replay_buffer(len(ds), sampler=SamplerWithoutReplacement())
    assert rb.storage._storage["observation"].data_ptr() == ds.data["observation"].data_ptr()
    batch = rb.sample()
    assert sorted(batch["index"].tolist()) == list(range(len(ds)))


# --------------------------------------------------------------------------- combining


def _sources(task, steps=T):
    expert = EpisodicDataset.from_episodes(
        *_episodes(30, steps=steps, seed=1, action_value=0.5),
        task=task,
        metadata={"policy": "expert", "seeds": [1]},
    )
    rand = EpisodicDataset.from_episodes(
        *_episodes(200, steps=steps, seed=2, action_value=-0.5),
        task=task,
        metadata={"policy": "random", "seeds": [2]},
    )
    return expert, rand


def _expert_episodes(ds):
    first = ds.data["action"][ds.episode_start, 0]
    return int((first > 0).sum())


def test_mix_exact_fractions_unlabeled(task):
    expert, rand = _sources(task)
    mix = EpisodicDataset.mix([(expert, 0.1), (rand, 0.9)], num_episodes=100, seed=0)
    assert mix.num_episodes == 100 and len(mix) == 100 * T
    assert _expert_episodes(mix) == 10
    # no column tells the source apart
    assert set(_leaves(mix.data)) == set(_leaves(expert.data))
    assert torch.equal(mix.data["episode"], torch.arange(100 * T) // T)
    # the episodes are shuffled: experts are not all first
    expert_ids = (mix.data["action"][mix.episode_start, 0] > 0).nonzero().reshape(-1)
    assert expert_ids.tolist() != list(range(10))
    # every mixed episode is a whole episode of one source
    for e in expert_ids.tolist()[:3]:
        ep = mix.episode(e)
        matches = (expert.data["observation"] == ep["observation"][0]).all(-1).nonzero()
        s = int(matches[0])
        assert torch.equal(expert.data["observation"][s : s + T], ep["observation"])
    comp = mix.metadata["mixture"]["components"]
    assert [c["num_episodes"] for c in comp] == [10, 90]
    assert [c["source"]["policy"] for c in comp] == ["expert", "random"]
    assert mix.metadata["mixture"]["seed"] == 0
    again = mix_datasets([(expert, 0.1), (rand, 0.9)], num_episodes=100, seed=0)
    assert again.compute_checksum() == mix.compute_checksum()
    other = mix_datasets([(expert, 0.1), (rand, 0.9)], num_episodes=100, seed=1)
    assert other.compute_checksum() != mix.compute_checksum()


def test_mix_by_transitions(task):
    expert, rand = _sources(task, steps=10)
    mix = EpisodicDataset.mix([(expert, 0.1), (rand, 0.9)], num_transitions=1000, seed=3)
    assert len(mix) == 1000 and mix.num_episodes == 100
    assert _expert_episodes(mix) == 10
    with pytest.raises(DatasetError, match="too few"):
        EpisodicDataset.mix([(expert, 0.5), (rand, 0.5)], num_transitions=1000, seed=0)
    with pytest.raises(DatasetError, match="sum to 1"):
        EpisodicDataset.mix([(expert, 0.5), (rand, 0.6)], num_episodes=10, seed=0)
    with pytest.raises(DatasetError, match="exactly one"):
        EpisodicDataset.mix([(expert, 1.0)], seed=0)


def test_mix_other_task_refused(task, other_task):
    a = _dataset(task, e=3)
    b = _dataset(other_task, e=3)
    with pytest.raises(DatasetTaskMismatchError, match="collected for"):
        EpisodicDataset.mix([(a, 0.5), (b, 0.5)], num_episodes=2, seed=0)


def test_concat(task):
    a, _ = _variable(task, (2, 3))
    b, _ = _variable(task, (4,))
    c = EpisodicDataset.concat([a, b])
    assert c.episode_length.tolist() == [2, 3, 4]
    assert c.data["episode"].tolist() == [0, 0, 1, 1, 1, 2, 2, 2, 2]
    assert torch.equal(c.data["observation"][5:], b.data["observation"])
    assert len(c.metadata["concat"]) == 2


def test_constructor_accepts_ted_tensordict(task):
    ds = _dataset(task, e=2)
    td = TensorDict({k: v.clone() for k, v in _leaves(ds.data).items()}, batch_size=[len(ds)])
    again = EpisodicDataset(td, task=task.name, metadata={"policy": "copy"})
    assert again.compute_checksum() == ds.compute_checksum()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert repr(again).startswith("EpisodicDataset(task='_TestDataToy'")
    with pytest.raises(DatasetError, match="JSON"):
        EpisodicDataset(td, task=task, metadata={"bad": object()})


def test_save_cleans_what_an_interrupted_save_left_behind(task, tmp_path):
    import os
    import subprocess

    path = tmp_path / "data"
    _dataset(task).save(path)
    dead = subprocess.Popen(["true"])
    dead.wait()
    stale = tmp_path / f".data.partial-{dead.pid}-abc"
    live = tmp_path / f".data.partial-{os.getpid()}-def"  # a save running right now
    old = tmp_path / ".data.old-123"
    for d in (stale, live, old):
        d.mkdir()
    second = _dataset(task, seed=1)
    second.save(path, overwrite=True)
    assert not stale.exists() and not old.exists() and live.exists()
    # killed between moving the old dataset aside and moving the new one in: restored
    os.rename(path, tmp_path / ".data.old-456")
    with pytest.warns(UserWarning, match="restored the previous dataset from .data.old-456"):
        with pytest.raises(FileExistsError):
            _dataset(task, seed=2).save(path)  # the previous dataset is back in place
    assert EpisodicDataset.load(path).checksum == second.checksum


# --------------------------------------------------------------------------- reliability


def test_nan_and_inf_are_refused_where_data_enters(task, tmp_path):
    from torchrl_gofar.data import DatasetNonFiniteError

    obs, ag, goal, u = _episodes(4)
    obs[2, 0, 3] = float("nan")  # episode 2's first state: row 2 * T of "observation" only
    with pytest.raises(DatasetNonFiniteError, match=rf"'observation'.*1 row.*row {2 * T}\b"):
        EpisodicDataset.from_episodes(obs, ag, goal, u, task=task)
    bad = EpisodicDataset.from_episodes(obs, ag, goal, u, task=task, allow_nonfinite=True)
    good = _dataset(task, e=3)
    with pytest.raises(DatasetNonFiniteError, match="saving to"):
        bad.save(tmp_path / "bad")
    assert not (tmp_path / "bad").exists()
    bad.save(tmp_path / "bad", allow_nonfinite=True)
    with pytest.raises(DatasetNonFiniteError, match=r"'observation'"):
        EpisodicDataset.load(tmp_path / "bad")
    assert len(EpisodicDataset.load(tmp_path / "bad", allow_nonfinite=True)) == len(bad)
    with pytest.raises(DatasetNonFiniteError):
        EpisodicDataset.concat([good, bad])
    assert len(EpisodicDataset.concat([good, bad], allow_nonfinite=True)) == len(good) + len(bad)
    with pytest.raises(DatasetNonFiniteError):
        EpisodicDataset.mix([(good, 3 / 7), (bad, 4 / 7)], num_episodes=7, seed=0)  # all
    inf_actions = u.clone()
    inf_actions[0, 0, 0] = float("inf")
    with pytest.raises(DatasetNonFiniteError, match="'action'.*row 0"):
        EpisodicDataset.from_episodes(obs.nan_to_num(), ag, goal, inf_actions, task=task)


_FULL_DISK_SCRIPT = r"""
import errno, os, shutil, sys, torch
sys.path.insert(0, {tests!r})
from toy_tasks import toy_task
from torchrl_gofar.envs.registry import register_task
from torchrl_gofar.data import EpisodicDataset, DatasetWriteError
task = register_task(toy_task("_FullDiskToy", 64, 3, 2, 50), overwrite=True)
def make(e, seed):
    g = torch.Generator().manual_seed(seed)
    return EpisodicDataset.from_episodes(
        torch.randn(e, 51, 64, generator=g), torch.randn(e, 51, 3, generator=g),
        torch.randn(e, 50, 3, generator=g), torch.rand(e, 50, 2, generator=g) * 2 - 1, task=task)
root = {root!r}
small, big = make(10, 0), make(200, 1)  # ~0.3 MiB and ~6 MiB, onto a 2 MiB disk
real_usage = shutil.disk_usage
for mode in ("free_space", "fallocate", "no_fallocate"):  # each adds a patch to the last
    if mode == "fallocate":  # free space misreported: the block reservation must catch it
        shutil.disk_usage = lambda p: real_usage(p)._replace(free=1 << 50)
    elif mode == "no_fallocate":  # a filesystem without fallocate: ordinary writes instead
        def refuse(fd, offset, length):
            raise OSError(errno.EOPNOTSUPP, "not supported")
        os.posix_fallocate = refuse
    small.save(os.path.join(root, "ds"), overwrite=True)
    try:
        big.save(os.path.join(root, "ds"), overwrite=True)
    except DatasetWriteError as err:
        print(mode, "REFUSED", err)
    print(mode, "LOADS", EpisodicDataset.load(os.path.join(root, "ds")).checksum == small.checksum)
    print(mode, "LEFT", sorted(os.listdir(root)))
"""


def test_a_full_disk_is_a_clear_error_not_a_signal(tmp_path):
    """A save onto a full disk (a real 2 MiB tmpfs) raises, keeps the old dataset, cleans up:
    by the free-space check, by the block reservation (free space misreported), and by the
    ordinary-write fallback of a filesystem without fallocate. It used to die with SIGBUS
    (exit 135) from writes through the memory map."""
    import subprocess
    import sys

    disk = tmp_path / "disk"
    disk.mkdir()
    if (
        os.geteuid() != 0
        or subprocess.run(
            ["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(disk)], capture_output=True
        ).returncode
    ):
        pytest.skip("needs root to mount a small tmpfs")
    try:
        script = _FULL_DISK_SCRIPT.format(tests=str(Path(__file__).parent), root=str(disk))
        out = subprocess.run(
            [sys.executable, "-c", script], capture_output=True, text=True, timeout=600
        )
    finally:
        subprocess.run(["umount", "-l", str(disk)], check=False)
    assert out.returncode == 0, (out.returncode, out.stderr[-2000:])  # 135 = SIGBUS
    for mode in ("free_space", "fallocate", "no_fallocate"):
        assert f"{mode} REFUSED [Errno 28] could not save the dataset to" in out.stdout
        assert f"{mode} LOADS True" in out.stdout  # the previous dataset is intact
        assert f"{mode} LEFT ['ds']" in out.stdout  # no partial directory left behind
    assert "nothing was changed there" in out.stdout


# --------------------------------------------------------------------------- crash-safe replace


def _save_killed_at(ds, path, step):
    """``ds.save(path, overwrite=True)`` in a forked child that dies (``os._exit``, no clean-up)
    at ``step``: ``("before" | "after", n)`` the n-th rename in the dataset's directory, or
    ``"removing_old"`` inside the removal of the dataset moved aside."""
    import shutil

    pid = os.fork()
    if pid == 0:  # the child never returns into pytest
        try:
            renames = [0]
            real_rename, parent = os.rename, str(path.parent)

            def rename(src, dst, *args, **kwargs):
                mine = os.path.dirname(os.path.abspath(src)) == parent
                renames[0] += mine
                if mine and step == ("before", renames[0]):
                    os._exit(0)
                real_rename(src, dst, *args, **kwargs)
                if mine and step == ("after", renames[0]):
                    os._exit(0)

            os.rename = rename
            if step == "removing_old":
                shutil.rmtree = lambda *args, **kwargs: os._exit(0)
            ds.save(path, overwrite=True)
        finally:
            os._exit(3)  # the save finished: the kill was never reached
    _, status = os.waitpid(pid, 0)
    assert os.WIFEXITED(status) and os.WEXITSTATUS(status) == 0, status


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs fork to kill a save mid-way")
@pytest.mark.parametrize(
    ("step", "had_one", "loads", "note"),
    [
        (("before", 1), True, "old", None),
        (("after", 1), True, "old", "restored the previous dataset"),  # between the renames
        (("after", 2), True, "new", None),
        ("removing_old", True, "new", None),
        (("before", 1), False, "new", "restored the complete new copy"),  # a first save
    ],
)
def test_a_save_killed_at_any_step_loses_no_dataset(task, tmp_path, step, had_one, loads, note):
    """Killed before, between or after the two renames of a replace, or while removing the old
    copy: the next load finds a dataset (restoring it, and saying so, when the path is missing;
    was: 'no dataset at PATH' until the next save), and the next save cleans up."""
    path = tmp_path / "ds"
    old, new = _dataset(task, e=2, seed=1), _dataset(task, e=3, seed=2)
    if had_one:
        old.save(path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # fork of a threaded process
        _save_killed_at(new, path, step)
    expected = (old if loads == "old" else new).compute_checksum()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        loaded = EpisodicDataset.load(path)
    notes = [str(w.message) for w in caught if "was missing" in str(w.message)]
    assert loaded.checksum == expected
    if note is None:
        assert not notes
    else:
        assert len(notes) == 1 and note in notes[0] and str(path) in notes[0], notes
    third = _dataset(task, e=4, seed=3)
    third.save(path, overwrite=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]
    assert EpisodicDataset.load(path).checksum == third.checksum


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs fork to kill a save mid-way")
def test_the_next_save_restores_a_dataset_killed_between_renames(task, tmp_path):
    path = tmp_path / "ds"
    old = _dataset(task, e=2, seed=1)
    old.save(path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        _save_killed_at(_dataset(task, e=3, seed=2), path, ("after", 1))
    assert not path.exists()
    with pytest.warns(UserWarning, match="restored the previous dataset"):
        with pytest.raises(FileExistsError, match="overwrite=True"):
            _dataset(task, e=4, seed=3).save(path)  # without overwrite: it is back, so refused
    assert EpisodicDataset.load(path).checksum == old.checksum


_FILE_SIZE_LIMIT_SCRIPT = r"""
import os, resource, signal, sys, torch
sys.path.insert(0, {tests!r})
from toy_tasks import toy_task
from torchrl_gofar.envs.registry import register_task
from torchrl_gofar.data import EpisodicDataset, DatasetWriteError
import torchrl_gofar.data.dataset as dataset_module
task = register_task(toy_task("_FileSizeToy", 64, 3, 2, 50), overwrite=True)
def make(e, seed):
    g = torch.Generator().manual_seed(seed)
    return EpisodicDataset.from_episodes(
        torch.randn(e, 51, 64, generator=g), torch.randn(e, 51, 3, generator=g),
        torch.randn(e, 50, 3, generator=g), torch.rand(e, 50, 2, generator=g) * 2 - 1, task=task)
root = {root!r}
small, big = make(4, 0), make(200, 1)  # observation files of 51 KiB and 2.5 MiB
small.save(os.path.join(root, "ds"))
resource.setrlimit(resource.RLIMIT_FSIZE, (1 << 20, resource.RLIM_INFINITY))  # ulimit -f 1024
for mode in ("checked", "written"):
    if mode == "written":  # past the check: torch's own EFBIG, SIGXFSZ ignored
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        dataset_module._file_size_limit = lambda: None
    try:
        big.save(os.path.join(root, "ds"), overwrite=True)
    except DatasetWriteError as err:
        print(mode, "REFUSED", err)
    print(mode, "LOADS", EpisodicDataset.load(os.path.join(root, "ds")).checksum == small.checksum)
    print(mode, "LEFT", sorted(os.listdir(root)))
"""


def test_a_file_size_limit_is_a_clear_error_not_a_signal(tmp_path):
    """A save over ``ulimit -f`` is a DatasetWriteError naming the limit, the path untouched,
    whether the limit is seen first (no write: SIGXFSZ would kill the process) or only by a
    write (was: ``RuntimeError: unable to resize file ... File too large (27)``)."""
    import subprocess
    import sys

    script = _FILE_SIZE_LIMIT_SCRIPT.format(tests=str(Path(__file__).parent), root=str(tmp_path))
    out = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0, (out.returncode, out.stderr[-2000:])  # -25: SIGXFSZ
    for mode in ("checked", "written"):
        assert f"{mode} REFUSED [Errno 27] could not save the dataset to" in out.stdout, out.stdout
        assert f"{mode} LOADS True" in out.stdout and f"{mode} LEFT ['ds']" in out.stdout
    limit = "File too large (a file-size limit (ulimit -f) of 1.0 MiB per file; its largest file"
    assert f"{limit} needs 2.4 MiB); nothing was changed there" in out.stdout
    assert out.stdout.count("nothing was changed there") == 2
