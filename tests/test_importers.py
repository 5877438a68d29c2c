"""Importers: GoFAR/WGCSL pickles (restricted unpickler), Minari HDF5, OGBench npz."""

from __future__ import annotations

import collections
import json
import os
import pickle
from pathlib import Path

import numpy as np
import pytest
import torch
from toy_tasks import _reward, toy_task

from torchrl_gofar.data import (
    DatasetError,
    DatasetTaskMismatchError,
    EpisodicDataset,
    RestrictedUnpickler,
    load_gofar_pickle,
    load_minari,
    load_ogbench_npz,
    save_gofar_pickle,
)
from torchrl_gofar.envs import registry
from torchrl_gofar.envs.registry import register_task

OBS, GOAL, ACT, T = 5, 3, 2, 4


def _task(name, obs=OBS, goal=GOAL, act=ACT, steps=T):
    return toy_task(name, obs, goal, act, steps)


@pytest.fixture
def task():
    t = register_task(_task("_TestImportToy"), overwrite=True)
    yield t
    registry._TASKS.pop(t.name, None)


@pytest.fixture
def full_state_task():  # OGBench-like: goals are observations
    t = register_task(_task("_TestImportFullState", obs=4, goal=4, act=2, steps=5), overwrite=True)
    yield t
    registry._TASKS.pop(t.name, None)


def _buffer(n=3, steps=T, seed=0):
    rng = np.random.default_rng(seed)
    return {
        "o": rng.normal(size=(n, steps + 1, OBS)),  # float64, as numpy makes it
        "ag": rng.normal(size=(n, steps + 1, GOAL)),
        "g": rng.normal(size=(n, steps, GOAL)),
        "u": rng.uniform(-1, 1, size=(n, steps, ACT)).astype(np.float32),
    }


# --------------------------------------------------------------------------- GoFAR pickle


@pytest.mark.parametrize("protocol", [0, 2, 4, 5])
def test_gofar_pickle_load(task, tmp_path, protocol):
    buf = _buffer()
    buf["info_is_success"] = np.zeros((3, T, 1))
    buf["notes"] = collections.OrderedDict(seeds={1, 2}, name=b"wgcsl", scale=np.float32(2))
    path = tmp_path / "buffer.pkl"
    with open(path, "wb") as f:
        pickle.dump(buf, f, protocol=protocol)
    ds = load_gofar_pickle(path, task)
    n = 3 * T
    assert len(ds) == n and ds.num_episodes == 3
    o = torch.as_tensor(buf["o"], dtype=torch.float32)
    ag = torch.as_tensor(buf["ag"], dtype=torch.float32)
    g = torch.as_tensor(buf["g"], dtype=torch.float32)
    assert torch.equal(ds.data["observation"], o[:, :-1].reshape(n, OBS))
    assert torch.equal(ds.data["next", "observation"], o[:, 1:].reshape(n, OBS))
    assert torch.equal(ds.data["next", "reward"], _reward(ag[:, 1:], g).reshape(n, 1))
    assert ds.metadata["source"]["format"] == "gofar_pickle"
    assert ds.metadata["source"]["ignored_keys"] == ["info_is_success", "notes"]


def test_gofar_pickle_round_trip(task, tmp_path):
    buf = _buffer(seed=1)
    path = tmp_path / "buffer.pkl"
    with open(path, "wb") as f:
        pickle.dump(buf, f)
    ds = load_gofar_pickle(path, task)
    out = save_gofar_pickle(ds, tmp_path / "out.pkl")
    with open(out, "rb") as f:
        written = RestrictedUnpickler(f).load()
    for key in ("o", "ag", "g", "u"):
        assert written[key].dtype == np.float32
        np.testing.assert_array_equal(written[key], buf[key].astype(np.float32))
    again = load_gofar_pickle(out, task)
    assert again.compute_checksum() == ds.compute_checksum()
    with pytest.raises(FileExistsError):
        save_gofar_pickle(ds, out)
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_gofar_pickle_refuses_variable_length(task, tmp_path):
    eps = [
        {
            "obs": np.zeros((n + 1, OBS)),
            "ag": np.zeros((n + 1, GOAL)),
            "g": np.zeros((n, GOAL)),
            "actions": np.zeros((n, ACT)),
        }
        for n in (2, 3)
    ]
    ds = EpisodicDataset.from_episode_list(eps, task=task)
    with pytest.raises(DatasetError, match="fixed-length"):
        save_gofar_pickle(ds, tmp_path / "x.pkl")


class _Evil:
    def __init__(self, command):
        self.command = command

    def __reduce__(self):
        return (os.system, (self.command,))


@pytest.mark.parametrize("protocol", [0, 4])
def test_malicious_pickle_refused(task, tmp_path, protocol):
    sentinel = tmp_path / "pwned"
    for payload in (
        {"o": _Evil(f"touch {sentinel}"), "ag": 0, "g": 0, "u": 0},
        _Evil(f"touch {sentinel}"),
    ):
        path = tmp_path / "evil.pkl"
        with open(path, "wb") as f:
            pickle.dump(payload, f, protocol=protocol)
        with pytest.raises(pickle.UnpicklingError, match=r"forbidden global (posix|os|nt)\.system"):
            load_gofar_pickle(path, task)
        assert not sentinel.exists()


def test_pickle_other_globals_refused(task, tmp_path):
    for obj, name in (
        ({"o": eval}, "builtins.eval"),
        (
            {
                "o": np.array([1, 2], dtype=object).tolist(),
                "c": __import__("collections").Counter(),
            },
            "collections.Counter",
        ),
        ({"o": np.random.default_rng(0)}, "numpy.random"),
    ):
        path = tmp_path / "x.pkl"
        with open(path, "wb") as f:
            pickle.dump(obj, f)
        with pytest.raises(pickle.UnpicklingError, match=f"forbidden global {name}"):
            load_gofar_pickle(path, task)


def test_gofar_pickle_bad_content(task, tmp_path):
    path = tmp_path / "b.pkl"

    def write(obj):
        with open(path, "wb") as f:
            pickle.dump(obj, f)

    write([1, 2, 3])
    with pytest.raises(DatasetError, match="expected a dict"):
        load_gofar_pickle(path, task)
    buf = _buffer()
    del buf["g"]
    write(buf)
    with pytest.raises(DatasetError, match="lacks the keys"):
        load_gofar_pickle(path, task)
    buf = _buffer()
    buf["o"] = buf["o"][..., :4]
    write(buf)
    with pytest.raises(DatasetTaskMismatchError, match="'o' has 4 features.*obs_dim=5"):
        load_gofar_pickle(path, task)
    buf = _buffer()
    buf["ag"] = buf["ag"][:, :-1]
    write(buf)
    with pytest.raises(DatasetError, match="'ag' has shape"):
        load_gofar_pickle(path, task)
    write(_buffer())
    path.write_bytes(path.read_bytes()[:-40])
    with pytest.raises((DatasetError, pickle.UnpicklingError)):
        load_gofar_pickle(path, task)


# --------------------------------------------------------------------------- Minari

try:
    import minari as _minari_pkg
except ImportError:  # the h5py fallback is tested either way
    _minari_pkg = None

needs_minari = pytest.mark.skipif(_minari_pkg is None, reason="the minari package is not installed")
# every reader load_minari has here: the h5py fallback, and minari's when installed
READERS = ["h5py", pytest.param("minari", marks=needs_minari)]


def _box(n, dtype="float64"):
    """A gymnasium Box of ``n`` floats as Minari serialises it in metadata.json."""
    inf = float("inf")
    return {"type": "Box", "dtype": dtype, "shape": [n], "low": [-inf] * n, "high": [inf] * n}


def _write_minari(root, lengths, *, terminate_last=None, seed=0, dict_obs=True, total=None):
    h5py = pytest.importorskip("h5py")
    rng = np.random.default_rng(seed)
    data = root / "data"
    data.mkdir(parents=True)
    episodes = []
    with h5py.File(data / "main_data.hdf5", "w") as f:
        for i, n in enumerate(lengths):
            grp = f.create_group(f"episode_{i}")
            grp.attrs["id"] = i
            grp.attrs["total_steps"] = n
            ep = {
                "observation": rng.normal(size=(n + 1, OBS)),
                "achieved_goal": rng.normal(size=(n + 1, GOAL)),
                "desired_goal": np.repeat(rng.normal(size=(1, GOAL)), n + 1, 0),
                "actions": rng.uniform(-1, 1, size=(n, ACT)),
                "rewards": rng.normal(size=n),
                "terminations": np.zeros(n, bool),
                "truncations": np.zeros(n, bool),
            }
            if terminate_last == i:
                ep["terminations"][-1] = True
            else:
                ep["truncations"][-1] = True
            if dict_obs:
                obs = grp.create_group("observations")
                for k in ("observation", "achieved_goal", "desired_goal"):
                    obs.create_dataset(k, data=ep[k])
            else:
                grp.create_dataset("observations", data=ep["observation"])
            for k in ("actions", "rewards", "terminations", "truncations"):
                grp.create_dataset(k, data=ep[k])
            infos = grp.create_group("infos")
            infos.create_dataset("success", data=np.zeros(n + 1, bool))
            episodes.append(ep)
    meta = {
        "dataset_id": "test/toy-v0",
        "total_episodes": len(lengths) if total is None else total,
        "total_steps": int(sum(lengths)),
        "data_format": "hdf5",
        "algorithm_name": "scripted",
        "minari_version": "0.5.4",
        "observation_space": json.dumps(
            {
                "type": "Dict",
                "subspaces": {"observation": _box(OBS), "achieved_goal": _box(GOAL)}
                | {"desired_goal": _box(GOAL)},
            }
            if dict_obs
            else _box(OBS)
        ),
        "action_space": json.dumps(_box(ACT)),
    }
    (data / "metadata.json").write_text(json.dumps(meta))
    return episodes


@pytest.mark.parametrize("reader", READERS)
def test_minari_load(task, tmp_path, reader):
    lengths = [3, 1, 4, 2, 5, 2, 3, 1, 2, 3, 4, 2]  # 12 episodes: episode_10 sorts after _9
    eps = _write_minari(tmp_path / "toy", lengths, terminate_last=10)
    ds = load_minari(tmp_path / "toy", task, reader=reader)
    assert ds.metadata["source"]["reader"].split()[0] == reader
    assert ds.episode_length.tolist() == lengths
    for i in (0, 9, 10, 11):
        part = ds.episode(i)
        assert torch.allclose(part["observation"], torch.tensor(eps[i]["observation"][:-1]).float())
        assert torch.allclose(
            part["next", "achieved_goal"], torch.tensor(eps[i]["achieved_goal"][1:]).float()
        )
        assert torch.allclose(
            part["desired_goal"], torch.tensor(eps[i]["desired_goal"][:-1]).float()
        )
    ends = ds.episode_end - 1
    terminated = ds.data["next", "terminated"].reshape(-1)
    assert terminated.nonzero().reshape(-1).tolist() == [int(ends[10])]
    assert ds.data["next", "truncated"].reshape(-1)[ends].sum() == len(lengths) - 1
    expected = _reward(ds.data["next", "achieved_goal"], ds.data["desired_goal"]).reshape(-1, 1)
    assert torch.equal(ds.data["next", "reward"], expected)
    assert ds.metadata["policy"] == "scripted"
    assert ds.metadata["source"]["minari"]["dataset_id"] == "test/toy-v0"
    file_rewards = load_minari(
        tmp_path / "toy" / "data", task, recompute_reward=False, reader=reader
    )
    first = torch.tensor(eps[0]["rewards"], dtype=torch.float32)
    assert torch.equal(file_rewards.episode(0)["next", "reward"].reshape(-1), first)


@pytest.mark.parametrize("reader", READERS)
def test_minari_errors(task, tmp_path, reader):
    _write_minari(tmp_path / "flat", [2, 3], dict_obs=False)
    with pytest.raises(DatasetError, match="must be a group"):
        load_minari(tmp_path / "flat", task, reader=reader)
    _write_minari(tmp_path / "short", [2, 3], total=3)
    with pytest.raises(DatasetError, match="incomplete"):
        load_minari(tmp_path / "short", task, reader=reader)
    with pytest.raises(FileNotFoundError, match="no Minari dataset"):
        load_minari(tmp_path / "nothing", task, reader=reader)
    with pytest.raises(ValueError, match="reader must be one of"):
        load_minari(tmp_path / "short", task, reader="pandas")


def test_minari_auto_reader_prefers_the_package(task, tmp_path):
    _write_minari(tmp_path / "toy", [2, 3])
    ds = load_minari(tmp_path / "toy", task)
    expected = f"minari {_minari_pkg.__version__}" if _minari_pkg is not None else "h5py"
    assert ds.metadata["source"]["reader"] == expected


@needs_minari
def test_minari_reader_refuses_what_the_package_would_do_unsafely(task, tmp_path):
    _write_minari(tmp_path / "toy", [2, 3])
    meta_path = tmp_path / "toy" / "data" / "metadata.json"
    meta = json.loads(meta_path.read_text())
    # without its spaces, minari would gym.make the env_spec the file names
    meta.pop("action_space")
    meta["env_spec"] = json.dumps({"id": "Evil-v0", "entry_point": "os:system"})
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match="lacks 'action_space'"):
        load_minari(tmp_path / "toy", task, reader="minari")
    # a bare HDF5 file (no metadata.json beside it) is only for the h5py reader
    bare = tmp_path / "bare.hdf5"
    bare.write_bytes((tmp_path / "toy" / "data" / "main_data.hdf5").read_bytes())
    with pytest.raises(DatasetError, match="reader='h5py'"):
        load_minari(bare, task, reader="minari")
    assert len(load_minari(bare, task, reader="h5py")) == 5


@needs_minari
@pytest.mark.filterwarnings("ignore::UserWarning")  # minari's notes on unset metadata
def test_minari_dataset_made_by_the_minari_package(task, tmp_path, monkeypatch):
    import gymnasium as gym
    from minari.data_collector import EpisodeBuffer

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    rng = np.random.default_rng(3)
    space = gym.spaces.Dict(
        {
            "observation": gym.spaces.Box(-np.inf, np.inf, (OBS,), np.float64),
            "achieved_goal": gym.spaces.Box(-np.inf, np.inf, (GOAL,), np.float64),
            "desired_goal": gym.spaces.Box(-np.inf, np.inf, (GOAL,), np.float64),
        }
    )
    lengths, buffers = [3, 5, 2], []
    for n in lengths:
        goal = np.repeat(rng.normal(size=(1, GOAL)), n + 1, 0)
        buffers.append(
            EpisodeBuffer(
                observations={
                    "observation": rng.normal(size=(n + 1, OBS)),
                    "achieved_goal": rng.normal(size=(n + 1, GOAL)),
                    "desired_goal": goal,
                },
                actions=rng.uniform(-1, 1, size=(n, ACT)).astype(np.float32),
                rewards=list(rng.normal(size=n)),
                terminations=[False] * n,
                truncations=[False] * (n - 1) + [True],
                infos={"success": np.zeros(n + 1, bool)},
            )
        )
    made = _minari_pkg.create_dataset_from_buffers(
        "test/tiny-v0",
        buffers,
        observation_space=space,
        action_space=gym.spaces.Box(-1, 1, (ACT,), np.float32),
        algorithm_name="random",
    )
    root = tmp_path / "minari" / "test" / "tiny-v0"
    ds = load_minari(root, task, recompute_reward=False)
    assert ds.metadata["source"]["reader"].startswith("minari ")
    assert ds.metadata["source"]["minari"]["dataset_id"] == "test/tiny-v0"
    assert ds.metadata["policy"] == "random"
    assert ds.episode_length.tolist() == lengths
    for i, episode in enumerate(made.iterate_episodes()):
        part = ds.episode(i)
        obs = episode.observations
        assert torch.equal(part["observation"], torch.tensor(obs["observation"][:-1]).float())
        assert torch.equal(
            part["next", "achieved_goal"], torch.tensor(obs["achieved_goal"][1:]).float()
        )
        assert torch.equal(part["action"], torch.from_numpy(episode.actions))
        rewards = torch.tensor(episode.rewards, dtype=torch.float32)
        assert torch.equal(part["next", "reward"].reshape(-1), rewards)
    # the h5py fallback reads the very same dataset
    fallback = load_minari(root, task, recompute_reward=False, reader="h5py")
    assert fallback.compute_checksum() == ds.compute_checksum()


# --------------------------------------------------------------------------- OGBench


def _ogbench_states(lengths, obs_dim=4, act=2, seed=0):
    """OGBench raw layout: each trajectory stores L+1 states, terminal on the last."""
    rng = np.random.default_rng(seed)
    obs, actions, terminals = [], [], []
    for n in lengths:
        obs.append(rng.normal(size=(n + 1, obs_dim)).astype(np.float32))
        actions.append(rng.uniform(-1, 1, size=(n + 1, act)).astype(np.float32))
        t = np.zeros(n + 1, np.float32)
        t[-1] = 1
        terminals.append(t)
    return np.concatenate(obs), np.concatenate(actions), np.concatenate(terminals)


def test_ogbench_states_layout(full_state_task, tmp_path):
    lengths = [5, 3, 5]
    obs, actions, terminals = _ogbench_states(lengths)
    path = tmp_path / "cube.npz"
    np.savez(
        path,
        observations=obs,
        actions=actions,
        terminals=terminals,
        qpos=np.zeros((len(obs), 7), np.float32),
    )
    ds = load_ogbench_npz(path, full_state_task)
    assert ds.episode_length.tolist() == lengths
    assert len(ds) == len(obs) - len(lengths)
    start = 0
    for i, n in enumerate(lengths):
        part = ds.episode(i)
        rows = slice(start, start + n)
        assert torch.equal(part["observation"], torch.from_numpy(obs[rows]))
        assert torch.equal(
            part["next", "observation"], torch.from_numpy(obs[start + 1 : start + n + 1])
        )
        assert torch.equal(part["action"], torch.from_numpy(actions[rows]))
        final = torch.from_numpy(obs[start + n])
        assert torch.equal(part["desired_goal"], final.expand(n, -1))
        assert bool(part["next", "is_success"][-1])  # the final goal is reached at the end
        start += n + 1
    assert not ds.data["next", "terminated"].any()
    assert ds.metadata["source"]["ignored_keys"] == ["qpos"]


def test_ogbench_goal_fn_and_transitions_layout(task, full_state_task, tmp_path):
    lengths = [3, 2]
    obs, actions, terminals = _ogbench_states(lengths, obs_dim=OBS, act=ACT)
    path = tmp_path / "s.npz"
    np.savez(path, observations=obs, actions=actions, terminals=terminals)
    with pytest.raises(DatasetTaskMismatchError, match="achieved_goal_fn"):
        load_ogbench_npz(path, task)
    ds = load_ogbench_npz(path, task, achieved_goal_fn=lambda o: o[:, :GOAL])
    assert torch.equal(ds.data["achieved_goal"], ds.data["observation"][:, :GOAL])
    with pytest.raises(DatasetTaskMismatchError, match="returned shape"):
        load_ogbench_npz(path, task, achieved_goal_fn=lambda o: o[:, :1])
    with pytest.raises(DatasetTaskMismatchError, match="obs_dim"):
        load_ogbench_npz(path, full_state_task)
    # the same data as one transition per row, with next_observations
    keep = terminals == 0
    nxt = np.concatenate([[False], keep[:-1]])
    ends = np.concatenate([terminals[1:], [1]])[keep]
    path2 = tmp_path / "t.npz"
    np.savez(
        path2,
        observations=obs[keep],
        next_observations=obs[nxt],
        actions=actions[keep],
        terminals=ends,
    )
    ds2 = load_ogbench_npz(path2, task, achieved_goal_fn=lambda o: o[:, :GOAL])
    assert ds2.compute_checksum() == ds.compute_checksum()
    np.savez(tmp_path / "bad.npz", observations=obs, actions=actions)
    with pytest.raises(DatasetError, match="lacks the keys"):
        load_ogbench_npz(tmp_path / "bad.npz", task)


def test_ogbench_npz_is_parsed_by_ogbench_load_dataset(full_state_task, tmp_path, monkeypatch):
    import ogbench.utils

    lengths = [4, 2]
    obs, actions, terminals = _ogbench_states(lengths)
    states, rows = tmp_path / "states.npz", tmp_path / "rows.npz"
    np.savez(states, observations=obs, actions=actions, terminals=terminals)
    keep = terminals == 0
    np.savez(
        rows,
        observations=obs[keep],
        next_observations=obs[np.concatenate([[False], keep[:-1]])],
        actions=actions[keep],
        terminals=np.concatenate([terminals[1:], [1]])[keep],
    )
    calls, original = [], ogbench.utils.load_dataset

    def recording(path, **kwargs):
        calls.append((path, kwargs))
        return original(path, **kwargs)

    monkeypatch.setattr(ogbench.utils, "load_dataset", recording)
    a = load_ogbench_npz(states, full_state_task)
    b = load_ogbench_npz(rows, full_state_task)
    assert [(Path(p).name, kw["compact_dataset"]) for p, kw in calls] == [
        ("states.npz", False),  # its transitions are load_dataset's regular output
        ("rows.npz", True),  # rows as stored; next_observations read beside it
    ]
    assert all(kw["ob_dtype"] == np.float32 and not kw["add_info"] for _, kw in calls)
    assert a.episode_length.tolist() == lengths
    assert a.compute_checksum() == b.compute_checksum()
    # load_dataset's errors name the file
    monkeypatch.setattr(
        ogbench.utils, "load_dataset", lambda *a, **k: (_ for _ in ()).throw(ValueError("bad"))
    )
    with pytest.raises(DatasetError, match="states.npz: ogbench.utils.load_dataset cannot"):
        load_ogbench_npz(states, full_state_task)


def test_ogbench_shapes_are_checked_from_the_headers(full_state_task, tmp_path):
    obs, actions, terminals = _ogbench_states([3, 2])
    path = tmp_path / "col.npz"
    np.savez(path, observations=obs, actions=actions, terminals=terminals[:, None])
    with pytest.raises(DatasetError, match=r"must be \[M, obs\], \[M, act\], \[M\]"):
        load_ogbench_npz(path, full_state_task)


@pytest.mark.parametrize("reader", READERS)
def test_minari_refuses_links_external_storage_and_huge_declared_sizes(task, tmp_path, reader):
    import h5py

    secret = tmp_path / "secret.bin"
    secret.write_bytes(np.arange(1000, dtype=np.float64).tobytes())
    cases = {}
    # 1. the actions array stored in another file's bytes
    _write_minari(tmp_path / "external", [3])
    with h5py.File(tmp_path / "external" / "data" / "main_data.hdf5", "a") as f:
        del f["episode_0/actions"]
        f["episode_0"].create_dataset(
            "actions", shape=(3, ACT), dtype="f8", external=[(str(secret), 0, 3 * ACT * 8)]
        )
    cases["external"] = "external files"
    # 2. an external link for the observations
    _write_minari(tmp_path / "link", [3])
    with h5py.File(tmp_path / "link" / "data" / "main_data.hdf5", "a") as f:
        del f["episode_0/observations"]
        f["episode_0/observations"] = h5py.ExternalLink(str(secret), "/x")
    cases["link"] = "links to another file"
    # 2b. the actions as an external link (was: h5py's KeyError from a type check)
    _write_minari(tmp_path / "link_actions", [3])
    with h5py.File(tmp_path / "link_actions" / "data" / "main_data.hdf5", "a") as f:
        del f["episode_0/actions"]
        f["episode_0/actions"] = h5py.ExternalLink(str(secret), "/x")
    cases["link_actions"] = "actions is an external link"
    # 3. a tiny file declaring a huge (compressed, never written) array
    _write_minari(tmp_path / "huge", [3])
    with h5py.File(tmp_path / "huge" / "data" / "main_data.hdf5", "a") as f:
        del f["episode_0/actions"]
        f["episode_0"].create_dataset(
            "actions", shape=(10**11, ACT), dtype="f8", chunks=(1024, ACT), compression="gzip"
        )
    cases["huge"] = "more than the file can hold"
    # 4. infos (ignored by the h5py reader, read by minari's) are checked as well
    _write_minari(tmp_path / "link_infos", [3])
    with h5py.File(tmp_path / "link_infos" / "data" / "main_data.hdf5", "a") as f:
        f["episode_0/infos/secret"] = h5py.ExternalLink(str(secret), "/x")
    cases["link_infos"] = "infos/secret is an external link"
    for name, message in cases.items():
        with pytest.raises(DatasetError, match=message):
            load_minari(tmp_path / name, task, reader=reader)


# --------------------------------------------------------------------------- declared sizes, NaN


def test_crafted_declared_sizes_are_refused_without_allocating(task, tmp_path):
    import struct
    import zipfile

    # a 12-byte pickle asking for a 10 TiB byte string (was: MemoryError)
    huge = tmp_path / "huge.pkl"
    huge.write_bytes(b"\x80\x04\x8e" + struct.pack("<Q", 10 * 2**40) + b"abc")
    with pytest.raises(DatasetError, match="refused before allocating"):
        load_gofar_pickle(huge, task)
    # an .npz whose observations header declares 10^12 rows that are not there
    path = tmp_path / "crafted.npz"
    np.savez(path, actions=np.zeros((3, 2), np.float32), terminals=np.ones(3, np.float32))
    header = {"descr": "<f4", "fortran_order": False, "shape": (10**12, 4)}
    with zipfile.ZipFile(path, "a") as z, z.open("observations.npy", "w") as f:
        np.lib.format.write_array_header_1_0(f, header)
        f.write(b"\0" * 64)
    with pytest.raises(DatasetError, match="observations.npy declares 16000000000000 bytes"):
        load_ogbench_npz(path, task)
    path.write_bytes(b"not a zip")
    with pytest.raises(DatasetError, match="not a valid .npz"):
        load_ogbench_npz(path, task)


def test_importers_refuse_nan_unless_allowed(task, tmp_path):
    from torchrl_gofar.data import DatasetNonFiniteError

    buf = _buffer()
    buf["u"][1, 2, 0] = np.nan
    path = tmp_path / "buffer.pkl"
    path.write_bytes(pickle.dumps(buf, protocol=4))
    with pytest.raises(DatasetNonFiniteError, match=rf"'action'.*row {1 * T + 2}"):
        load_gofar_pickle(path, task)
    assert len(load_gofar_pickle(path, task, allow_nonfinite=True)) == 3 * T
