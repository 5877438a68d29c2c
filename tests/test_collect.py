"""Dataset collection: reproducible across worker counts, resumable, atomic."""

from __future__ import annotations

import pytest
import torch

from torchrl_gofar.data import EpisodicDataset, collect
from torchrl_gofar.data.collect import _collect_shard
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
        collect("FetchSlide", "expert", num_episodes=1, num_workers=0, progress=False)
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
