"""Dataset collection: reproducible across worker counts, resumable, atomic."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from torchrl_gofar.data import EpisodicDataset, collect
from torchrl_gofar.data.shards import _collect_shard
from torchrl_gofar.envs import get_task


def test_same_dataset_whatever_the_number_of_workers(tmp_path):
    serial = collect(
        "FetchReach",
        "random",
        num_episodes=6,
        shard_episodes=2,
        num_workers=0,
        seed=3,
        progress=False,
    )
    parallel = collect(
        "FetchReach",
        "random",
        num_episodes=6,
        shard_episodes=2,
        num_workers=2,
        seed=3,
        progress=False,
        path=tmp_path / "ds",
    )
    assert serial.compute_checksum() == parallel.compute_checksum()
    loaded = EpisodicDataset.load(tmp_path / "ds", task="FetchReach")
    assert loaded.checksum == serial.compute_checksum()
    assert loaded.num_episodes == 6 and len(loaded) == 6 * 50
    assert not (tmp_path / "ds.shards").exists()  # shards cleaned up after saving
    other_seed = collect(
        "FetchReach",
        "random",
        num_episodes=2,
        shard_episodes=2,
        num_workers=0,
        seed=4,
        progress=False,
    )
    assert other_seed.compute_checksum() != serial.compute_checksum()


def test_rewards_and_success_are_the_simulators(tmp_path):
    ds = collect("FetchReach", "expert", num_episodes=2, num_workers=0, seed=0, progress=False)
    task = get_task("FetchReach")
    data = ds.data
    reward = task.reward_fn(data["next", "achieved_goal"], data["desired_goal"])
    torch.testing.assert_close(data["next", "reward"].squeeze(-1), reward)
    assert ds.episode_stats()["success_rate"] == 1.0  # the scripted reach expert


def test_resume_reuses_finished_shards(tmp_path):
    work = tmp_path / "shards"
    work.mkdir()
    _collect_shard("FetchReach", "random", 5, 0, 2, str(work / "shard_000000.pt"))
    marker = (work / "shard_000000.pt").stat().st_mtime_ns
    resumed = collect(
        "FetchReach",
        "random",
        num_episodes=4,
        shard_episodes=2,
        num_workers=0,
        seed=5,
        work_dir=work,
        progress=False,
    )
    assert (work / "shard_000000.pt").stat().st_mtime_ns == marker  # not recomputed
    fresh = collect(
        "FetchReach",
        "random",
        num_episodes=4,
        shard_episodes=2,
        num_workers=0,
        seed=5,
        progress=False,
    )
    assert resumed.compute_checksum() == fresh.compute_checksum()


def test_bad_requests(tmp_path):
    with pytest.raises(ValueError, match="exactly one"):
        collect("FetchReach", num_episodes=1, num_transitions=50, progress=False)
    with pytest.raises(ValueError, match="No scripted expert"):
        collect("PointMass", "expert", num_episodes=1, num_workers=0, progress=False)
    (tmp_path / "exists").mkdir()
    with pytest.raises(FileExistsError):
        collect("FetchReach", num_episodes=1, path=tmp_path / "exists", progress=False)
    with pytest.raises(ValueError, match="Unknown task"):
        collect("FetchRun", num_episodes=1, progress=False)


def test_resume_refuses_shards_of_another_collection(tmp_path):
    work = tmp_path / "shards"
    collect(
        "FetchReach",
        "random",
        num_episodes=2,
        shard_episodes=2,
        num_workers=0,
        seed=1,
        work_dir=work,
        progress=False,
    )
    with pytest.raises(ValueError, match="another collection"):
        collect(
            "FetchReach",
            "random",
            num_episodes=2,
            shard_episodes=2,
            num_workers=0,
            seed=2,
            work_dir=work,
            progress=False,
        )


def test_a_damaged_shard_or_manifest_is_named_and_recoverable(tmp_path):
    from torchrl_gofar.data import DatasetCorruptedError

    work = tmp_path / "shards"
    kwargs = dict(num_episodes=4, shard_episodes=2, num_workers=0, seed=3, progress=False)
    first = collect("FetchReach", "random", work_dir=work, **kwargs)
    shard = work / "shard_000001.pt"
    shard.write_bytes(shard.read_bytes()[:100])  # truncated (e.g. copied from a full disk)
    with pytest.raises(DatasetCorruptedError, match=r"shard_000001.pt is unreadable.*delete it"):
        collect("FetchReach", "random", work_dir=work, **kwargs)
    shard.unlink()  # what the message says to do: only that shard is collected again
    again = collect("FetchReach", "random", work_dir=work, **kwargs)
    assert again.compute_checksum() == first.compute_checksum()
    (work / "manifest.json").write_text('{"task": "FetchRe')
    with pytest.raises(DatasetCorruptedError, match=r"manifest.json is not valid JSON.*remove"):
        collect("FetchReach", "random", work_dir=work, **kwargs)


def _children(pid: int) -> list[int]:
    out = []
    for status in Path("/proc").glob("[0-9]*/status"):
        try:
            text = status.read_text()
        except OSError:
            continue
        ppid = next(
            (line.split()[1] for line in text.splitlines() if line.startswith("PPid:")), None
        )
        if ppid == str(pid):
            out.append(int(status.parent.name))
    return out


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs /proc (Linux)")
def test_collection_workers_die_with_a_killed_parent(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    script = (
        "from torchrl_gofar.data import collect\n"
        f"collect('FetchReach', 'random', num_episodes=2000, num_workers=2, progress=False, "
        f"path={str(tmp_path / 'data')!r})\n"
    )
    parent = subprocess.Popen([sys.executable, "-c", script])
    try:
        deadline = time.time() + 60
        workers: list[int] = []
        while time.time() < deadline:
            # the spawn workers (the resource tracker is a child too: wait for three)
            workers = _children(parent.pid)
            if len(workers) >= 3:
                break
            time.sleep(0.2)
        assert len(workers) >= 3, workers
        time.sleep(2.0)  # let the workers run their initializer
        parent.send_signal(signal.SIGKILL)
        parent.wait()
        # a worker still importing torch on a loaded machine reaches its initializer late and
        # exits there (its parent is gone); the loop ends as soon as all have exited
        deadline = time.time() + 60
        alive = workers
        while alive and time.time() < deadline:
            time.sleep(0.2)
            alive = [
                w
                for w in workers
                if Path(f"/proc/{w}").exists()
                and "Z" not in Path(f"/proc/{w}/stat").read_text().split()[2]
            ]
        assert not alive, f"workers {alive} outlived their parent"
    finally:
        if parent.poll() is None:
            parent.kill()


def _bytes(t: torch.Tensor) -> torch.Tensor:
    t = t.contiguous()
    return t.to(torch.uint8) if t.dtype == torch.bool else t.view(torch.uint8)


@pytest.mark.parametrize(("task", "policy"), [("FetchReach", "random"), ("FetchPush", "expert")])
def test_direct_gym_episodes_equal_torchrl_rollouts(tmp_path, task, policy):
    """The bare-simulator episode loop records exactly what ``env.rollout`` records."""
    from torchrl_gofar.data.shards import _collect_shard, _direct_gym, make_policy
    from torchrl_gofar.envs import make_env

    # the direct loop is the one taken for this task and policy (else the test compares
    # the TorchRL path with itself)
    env = make_env(task, seed=0)
    assert _direct_gym(env, make_policy(policy, task, 0)) is not None
    env.close()
    for direct in (False, True):
        _collect_shard(task, policy, 5, 2, 3, str(tmp_path / f"{direct}.pt"), direct=direct)
    slow = torch.load(tmp_path / "False.pt", weights_only=True)
    fast = torch.load(tmp_path / "True.pt", weights_only=True)
    assert len(slow) == len(fast) == 3
    for a, b in zip(slow, fast, strict=True):
        assert a.keys() == b.keys()
        for key in a:
            assert a[key].dtype == b[key].dtype and a[key].shape == b[key].shape, key
            # bytes, not values: torch.equal(-0.0, 0.0) holds, a checksum tells them apart
            assert torch.equal(_bytes(a[key]), _bytes(b[key])), key
    # the episodes differ from one another (the seeds advanced): not a constant record
    assert not torch.equal(slow[0]["obs"], slow[1]["obs"])


def test_direct_gym_collection_gives_the_torchrl_checksum(tmp_path, monkeypatch):
    """A whole small dataset: the same sha256 through either episode loop (rewards' -0.0 too)."""
    import functools
    import importlib

    module = importlib.import_module("torchrl_gofar.data.collection")
    real = module._collect_shard
    kwargs = dict(num_episodes=6, shard_episodes=3, num_workers=0, progress=False)
    direct = collect("FetchReach", "random", path=tmp_path / "direct", **kwargs)
    monkeypatch.setattr(module, "_collect_shard", functools.partial(real, direct=False))
    torchrl = collect("FetchReach", "random", path=tmp_path / "torchrl", **kwargs)
    assert direct.checksum == torchrl.checksum


def _collect_recipe():
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "collect_recipe_out", Path(__file__).parents[1] / "recipes" / "collect.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_collect_recipe_errors_name_the_out_path_given(tmp_path):
    """``--out`` that cannot be written is said of ``--out``, not of the work directories kept
    beside it (was: ``[Errno 20] Not a directory: '.../ds.shards'``)."""
    recipe = _collect_recipe()
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    args = ["--task", "FetchReach", "--episodes", "2", "--workers", "0"]
    with pytest.raises(
        SystemExit, match=rf"error: cannot write --out {blocker}/ds: {blocker} is not a directory"
    ):
        recipe.main([*args, "--out", str(blocker / "ds")])
    out = tmp_path / "ds"
    for work, extra in (
        (tmp_path / "ds.shards", []),
        (tmp_path / ".ds.expert", ["--mixture", "expert=0.5", "random=0.5"]),
    ):
        work.write_text("")  # the work directory cannot be made
        with pytest.raises(OSError) as caught:
            recipe.main([*args, *extra, "--out", str(out)])
        assert str(caught.value) == f"[Errno 17] cannot write --out {out}: File exists"
        work.unlink()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a-file"]
