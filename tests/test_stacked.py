"""Stacked seeds: K members trained in one process are K ordinary runs.

K=2 stacked members (trained in lockstep, each on its own RNG stream) must end
with exactly the weights of 2 separate runs with the same seeds, write the same
files, and resume exactly.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from torchrl_gofar.training import ConfigError, train, train_stacked
from torchrl_gofar.training.stacked import member_run_dirs
from torchrl_gofar.training.trainer import CHECKPOINT


def _config(cache: Path, algorithm: str = "gofar", updates: int = 25, **algo) -> dict:
    return {
        "algorithm": {"name": algorithm, "hidden": [64, 64], **algo},
        "updates": updates,
        "batch_size": 64,
        "dataset": {"transitions": 500, "cache_dir": str(cache)},
        "eval": {"every": 10, "episodes": 2, "final_episodes": 2, "num_envs": 1},
        "checkpoint": {"every": 10},
        "log": {"backend": "none"},
        "progress": False,
    }


def _weights(run_dir: Path) -> dict[str, torch.Tensor]:
    state = torch.load(run_dir / CHECKPOINT, weights_only=True)
    return state["algorithm"]["modules"]


def _gap(a: dict, b: dict) -> float:
    return max(
        float((x - b[k]).abs().max() / x.abs().max().clamp_min(1e-6))
        for k, x in a.items()
        if x.is_floating_point()
    )


@pytest.mark.parametrize(
    ("algorithm", "options"),
    [
        ("gofar", {}),
        ("gofar", {"discriminator_schedule": "cycle"}),
        ("gofar_kl", {}),
        ("wgcsl", {}),
        ("ddpg", {}),
        ("gcsl", {}),
        ("am", {}),
        ("iql", {}),
    ],
)
def test_stacked_members_equal_separate_runs(cache, tmp_path, algorithm, options):
    torch.set_num_threads(1)
    cfg = _config(cache, algorithm, **options)
    separate = [
        train({**cfg, "seed": s, "run_dir": str(tmp_path / "sep" / f"seed{s}")}, log=print)
        for s in (0, 1)
    ]
    stacked = train_stacked({**cfg, "run_dir": str(tmp_path / "stk" / "seed0")}, [0, 1], log=print)
    assert [f["seed"] for f in stacked] == [0, 1]
    assert all(f["stacked_members"] == 2 for f in stacked)
    for s in (0, 1):
        sep, stk = tmp_path / "sep" / f"seed{s}", tmp_path / "stk" / f"seed{s}"
        # the same numbers: each member's update is a separate run's, on its own stream
        assert _gap(_weights(sep), _weights(stk)) == 0.0
        # the same evaluations at the same updates, with the same metrics
        rows = [
            (stk / "eval.csv").read_text().splitlines(),
            (sep / "eval.csv").read_text().splitlines(),
        ]
        drop_time = [[c for i, c in enumerate(r.split(",")) if i != 1] for r in rows[0]]
        assert drop_time == [[c for i, c in enumerate(r.split(",")) if i != 1] for r in rows[1]]
    # the two members are different runs
    assert _gap(_weights(tmp_path / "stk" / "seed0"), _weights(tmp_path / "stk" / "seed1")) > 1e-2
    assert separate[0]["updates"] == stacked[0]["updates"] == 25


def test_stacked_resume_is_exact(cache, tmp_path):
    torch.set_num_threads(1)
    full = train_stacked(
        {**_config(cache), "run_dir": str(tmp_path / "a" / "seed0")}, [0, 1], log=print
    )
    part = {**_config(cache, updates=10), "run_dir": str(tmp_path / "b" / "seed0")}
    train_stacked(part, [0, 1], log=print)
    resumed = train_stacked({**part, "updates": 25, "resume": True}, [0, 1], log=print)
    assert [f["updates"] for f in resumed] == [25, 25] == [f["updates"] for f in full]
    for s in (0, 1):
        a, b = _weights(tmp_path / "a" / f"seed{s}"), _weights(tmp_path / "b" / f"seed{s}")
        assert _gap(a, b) == 0.0
    # and a stacked member resumes alone, as an ordinary run
    alone = {**_config(cache, updates=30), "seed": 1, "run_dir": str(tmp_path / "b" / "seed1")}
    assert train({**alone, "resume": True}, log=print)["updates"] == 30


def test_member_run_dirs_and_bad_seeds(cache, tmp_path):
    assert member_run_dirs("r/{seed}/x", 0, [1, 2]) == ["r/1/x", "r/2/x"]
    with pytest.raises(ConfigError, match="run_dir"):
        member_run_dirs("runs/mine", 0, [0, 1])
    with pytest.raises(ConfigError, match="seeds"):
        train_stacked({**_config(cache), "run_dir": str(tmp_path / "seed0")}, [0, 0], log=print)
    with pytest.raises(ConfigError, match="train_stacked"):
        train({**_config(cache), "seeds": [0, 1], "run_dir": str(tmp_path / "x")}, log=print)


def test_stacked_seeds_resume_from_different_updates(cache, tmp_path):
    """Seed 0's checkpoint is at 10 and seed 1 has none: resuming trains both to the end."""
    cfg = {**_config(cache, "iql", updates=20), "run_dir": str(tmp_path / "seed0")}
    train({**cfg, "updates": 10}, log=lambda *_: None)  # seed 0's checkpoint is at 10
    finals = train_stacked({**cfg, "resume": True}, [0, 1], log=lambda *_: None)
    assert [f["updates"] for f in finals] == [20, 20]
    train({**cfg, "run_dir": str(tmp_path / "fresh0")}, log=lambda *_: None)
    assert _gap(_weights(tmp_path / "seed0"), _weights(tmp_path / "fresh0")) == 0
