"""OGBench dataset generation with OGBench's own scripted oracles (small sizes)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

pytest.importorskip(
    "ogbench",
    reason="ogbench is not installed (pip install ogbench==1.2.2): OGBench generation untested",
)

from torchrl_gofar.data import EpisodicDataset, load_ogbench_npz  # noqa: E402
from torchrl_gofar.data.ogbench_generate import (  # noqa: E402
    _generate_chunk,
    generate_ogbench_dataset,
    npz_achieved_goal_fn,
    play_stats,
)
from torchrl_gofar.envs import get_task  # noqa: E402
from torchrl_gofar.envs.ogbench_tasks import achieved_goal_from_observation  # noqa: E402

CUBE = "OGBench-cube-single"
# one cube pick-and-place plan takes about 90 steps
CUBE_STEPS = 100


@pytest.fixture(scope="module")
def cube_play(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("cube")
    state = np.random.get_state()  # noqa: NPY002  (the oracles use the legacy global)
    ds = generate_ogbench_dataset(
        CUBE,
        num_transitions=2 * CUBE_STEPS - 10,  # the last episode is shortened to fit
        episode_length=CUBE_STEPS,
        seed=3,
        path=tmp / "ds",
        npz_path=tmp / "cube.npz",
        progress=False,
    )
    after = np.random.get_state()  # noqa: NPY002
    return ds, tmp, state, after


def test_layout_and_goals(cube_play):
    ds, _, _, _ = cube_play
    task = get_task(CUBE)
    assert len(ds) == 2 * CUBE_STEPS - 10
    assert ds.episode_length.tolist() == [CUBE_STEPS, CUBE_STEPS - 10]
    data = ds.data
    # the achieved goal (raw simulator state) matches the observation's cube position
    ag = achieved_goal_from_observation(task, data["observation"])
    torch.testing.assert_close(data["achieved_goal"], ag, atol=1e-6, rtol=0)
    # desired goal = the episode's final (next) achieved goal
    last = ds.episode_end - 1
    for e in range(ds.num_episodes):
        rows = slice(int(ds.episode_start[e]), int(ds.episode_end[e]))
        final = data[("next", "achieved_goal")][last[e]]
        assert torch.equal(data["desired_goal"][rows], final.expand_as(data["desired_goal"][rows]))
    # rewards / success from the task's functions, episode ends truncated
    expected = task.reward_fn(data[("next", "achieved_goal")], data["desired_goal"])
    assert torch.equal(data[("next", "reward")].squeeze(-1), expected)
    assert bool(data[("next", "is_success")][last].all())
    assert not bool(data[("next", "terminated")].any())
    assert int(data[("next", "truncated")].sum()) == ds.num_episodes
    # actions are in the env's range, obs and next obs chain within episodes
    assert float(data["action"].abs().max()) <= 1.0
    same = ds.data["episode"][1:] == ds.data["episode"][:-1]
    assert torch.equal(data["observation"][1:][same], data[("next", "observation")][:-1][same])
    src = ds.metadata["source"]
    assert src["dataset_type"] == "play" and src["oracles"] == {"cube": "CubePlanOracle"}
    assert src["env_kwargs"]["mode"] == "data_collection"


def test_reproducible_and_leaves_global_numpy_alone(cube_play):
    ds, _, before, after = cube_play
    assert before[0] == after[0] and np.array_equal(before[1], after[1]) and before[2] == after[2]
    again = generate_ogbench_dataset(
        CUBE, num_transitions=2 * CUBE_STEPS - 10, episode_length=CUBE_STEPS, seed=3, progress=False
    )
    assert again.compute_checksum() == ds.compute_checksum()
    other = generate_ogbench_dataset(
        CUBE, num_transitions=CUBE_STEPS, episode_length=CUBE_STEPS, seed=4, progress=False
    )
    assert not torch.equal(other.data["observation"], ds.data["observation"][:CUBE_STEPS])


def test_saved_dataset_and_npz_round_trip(cube_play):
    ds, tmp, _, _ = cube_play
    loaded = EpisodicDataset.load(tmp / "ds")
    assert loaded.checksum == ds.compute_checksum()
    with np.load(tmp / "cube.npz") as f:
        assert {"observations", "actions", "terminals", "qpos", "qvel"} <= set(f.files)
        assert len(f["observations"]) == len(ds) + ds.num_episodes  # L+1 states per episode
        assert f["terminals"].sum() == ds.num_episodes and f["terminals"][-1] == 1
    back = load_ogbench_npz(tmp / "cube.npz", CUBE, achieved_goal_fn=npz_achieved_goal_fn(CUBE))
    assert back.episode_length.tolist() == ds.episode_length.tolist()
    for key in ("observation", ("next", "observation"), "action", "episode", "step"):
        assert torch.equal(back.data[key], ds.data[key]), key
    # goals from observations equal the raw-state goals to float32 rounding
    for key in ("achieved_goal", "desired_goal"):
        torch.testing.assert_close(back.data[key], ds.data[key], atol=1e-6, rtol=0)


def test_oracle_moves_the_cube_unlike_random_actions(cube_play):
    ds, _, _, _ = cube_play
    stats = play_stats(ds)
    assert stats["cube_moved_fraction"] == 1.0
    assert stats["mean_max_cube_displacement_m"] > 0.1
    assert ds.metadata["source"]["subtasks"]["cube"]["succeeded"] >= 1
    rand = generate_ogbench_dataset(
        CUBE,
        num_transitions=2 * CUBE_STEPS,
        episode_length=CUBE_STEPS,
        seed=3,
        dataset_type="random",
        progress=False,
    )
    rstats = play_stats(rand)
    assert rstats["cube_moved_fraction"] == 0.0
    assert rstats["mean_max_cube_displacement_m"] < 0.01


def test_puzzle_oracle_presses_buttons(tmp_path):
    name = "OGBench-puzzle-3x3"
    ds = generate_ogbench_dataset(
        name,
        num_transitions=80,
        episode_length=40,
        seed=0,
        npz_path=tmp_path / "p.npz",
        progress=False,
    )
    stats = play_stats(ds)
    assert stats["buttons_changed_fraction"] == 1.0
    sub = ds.metadata["source"]["subtasks"]["button"]
    assert sub["succeeded"] >= 2
    with np.load(tmp_path / "p.npz") as f:
        states = f["button_states"]
    assert states.shape == (len(ds) + ds.num_episodes, 9)
    back = load_ogbench_npz(tmp_path / "p.npz", name, achieved_goal_fn=npz_achieved_goal_fn(name))
    assert torch.equal(back.data["achieved_goal"], ds.data["achieved_goal"])  # exact {0, 1}
    # the stored button states are the achieved goals
    first_rows = np.concatenate([[0], np.cumsum(ds.episode_length.numpy() + 1)[:-1]])
    assert np.array_equal(states[first_rows], ds.data["achieved_goal"][ds.episode_start].numpy())


def test_scene_generates_with_all_oracles_and_episodes_are_independent():
    name = "OGBench-scene"
    ds = generate_ogbench_dataset(
        name, num_transitions=120, episode_length=60, seed=1, progress=False
    )
    assert len(ds) == 120
    src = ds.metadata["source"]
    assert set(src["oracles"]) == {"cube", "button", "drawer", "window"}
    assert sum(v["finished"] for v in src["subtasks"].values()) >= 2
    assert play_stats(ds)["moved_fraction"] == 1.0
    # episode 1 generated alone (as a worker process would) equals episode 1
    # generated after episode 0 on the same env: workers do not change the data
    (alone,) = _generate_chunk(name, 1, [(1, 60)], "play", 0.1, False)
    rows = slice(60, 120)
    assert torch.equal(torch.from_numpy(alone["obs"][:-1]), ds.data["observation"][rows])
    assert torch.equal(torch.from_numpy(alone["actions"]), ds.data["action"][rows])


def test_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="not an OGBench task"):
        generate_ogbench_dataset("FetchReach", num_transitions=10, progress=False)
    with pytest.raises(ValueError, match="dataset_type"):
        generate_ogbench_dataset(CUBE, num_transitions=10, dataset_type="expert", progress=False)
    with pytest.raises(ValueError, match="num_transitions"):
        generate_ogbench_dataset(CUBE, num_transitions=0, progress=False)
    (tmp_path / "x.npz").write_bytes(b"")
    with pytest.raises(FileExistsError):
        generate_ogbench_dataset(
            CUBE, num_transitions=10, npz_path=tmp_path / "x.npz", progress=False
        )
