"""The recipe front ends: Hydra ``recipes/train.py`` for every algorithm, sweep, collect."""

from __future__ import annotations

import importlib.util
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from torchrl_gofar.data import EpisodicDataset, collect
from torchrl_gofar.training import collect_composition
from torchrl_gofar.training.defaults import CONFIG_DIR

ROOT = Path(__file__).resolve().parents[1]
RECIPES = ROOT / "recipes"
ALGORITHMS = sorted(p.stem for p in (CONFIG_DIR / "algorithm").glob("*.yaml"))


def _load(name: str):
    spec = importlib.util.spec_from_file_location(f"recipe_{name}", RECIPES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def cache(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("cache")
    collect(
        "FetchReach",
        "random",
        num_episodes=4,
        num_workers=0,
        progress=False,
        path=root / "FetchReach-random-200-seed0",
    )
    return root


def tiny_overrides(cache: Path, run_dir: Path) -> list[str]:
    return [
        "updates=4",
        "batch_size=16",
        "num_threads=1",
        "algorithm.hidden=[16]",
        "dataset.transitions=200",
        f"dataset.cache_dir={cache}",
        "eval.every=2",
        "eval.episodes=1",
        "eval.final_episodes=1",
        "eval.num_envs=1",
        "checkpoint.every=2",
        "progress=false",
        f"run_dir={run_dir}",
    ]


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_hydra_recipe_trains_every_algorithm_on_fetchreach(cache, tmp_path, algorithm, capsys):
    from hydra import compose, initialize_config_dir

    train = _load("train")
    run_dir = tmp_path / algorithm
    with initialize_config_dir(str(CONFIG_DIR), version_base="1.3"):
        cfg = compose("config", [f"algorithm={algorithm}", *tiny_overrides(cache, run_dir)])
    final = train.main(cfg)  # Hydra passes an explicit config straight through
    assert final["algorithm"] == algorithm and final["updates"] == 4
    assert json.loads((run_dir / "final.json").read_text()) == final
    assert final["machine"]["cpu_model"] and final["machine"]["torch_threads"] >= 1
    assert "success rate" in capsys.readouterr().out


def _run(args: list[str], **kw) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, *args], cwd=ROOT, capture_output=True, text=True, timeout=300, **kw
    )


def test_train_cli_end_to_end_and_resume(cache, tmp_path):
    run_dir = tmp_path / "run"
    args = [str(RECIPES / "train.py"), "algorithm=gcsl", *tiny_overrides(cache, run_dir)]
    done = _run(args)
    assert done.returncode == 0, done.stderr
    assert "GCSL on FetchReach (seed 0, 4 updates" in done.stdout
    assert (run_dir / ".hydra" / "config.yaml").exists()
    same = _run(args)  # the same finished run: reported, not retrained
    assert same.returncode == 0 and "already finished" in same.stdout
    again = _run([*args, "seed=1"])  # another run in the same run_dir: one clear line
    assert again.returncode != 0
    assert "already holds a run: pass resume=true" in again.stderr
    assert "Traceback" not in again.stderr
    more = _run([*args, "resume=true", "updates=6"])
    assert more.returncode == 0, more.stderr
    assert json.loads((run_dir / "final.json").read_text())["updates"] == 6


@pytest.mark.parametrize(
    "override, message",
    [
        ("updates=0", "error: updates must be an integer >= 1, got 0."),
        ("algorithm.lr_actor=-1", "error: gofar.lr_actor must be a positive finite number"),
        ("eval.episode=3", "Could not override 'eval.episode'"),  # Hydra's own check
        ("algorithm=sac", "Could not find 'algorithm/sac'"),
        ("task=FetchJump", "Could not find 'task/FetchJump'"),
    ],
)
def test_train_cli_config_errors(tmp_path, override, message):
    done = _run([str(RECIPES / "train.py"), override, f"run_dir={tmp_path / 'r'}"])
    assert done.returncode != 0
    assert message in done.stderr
    assert not (tmp_path / "r" / "checkpoints").exists()


def test_train_cli_rejects_a_dataset_of_another_task(tmp_path):
    push = tmp_path / "push"
    collect("FetchPush", "random", num_episodes=1, num_workers=0, progress=False, path=push)
    done = _run([str(RECIPES / "train.py"), f"dataset.path={push}", f"run_dir={tmp_path / 'r'}"])
    assert done.returncode != 0
    assert "error:" in done.stderr and "FetchPush" in done.stderr
    assert "Traceback" not in done.stderr


def test_sweep_runs_in_parallel_and_skips_finished_runs(cache, tmp_path):
    root = tmp_path / "sweep"
    overrides = [o for o in tiny_overrides(cache, root) if not o.startswith("run_dir")]
    # two runs on two jobs (the CI's budget: each is a train.py process)
    args = [str(RECIPES / "sweep.py"), "--algorithms", "gcsl", "--seeds", "0", "1"]
    args += ["--root", str(root), "--jobs", "2", "--", *overrides]
    done = _run(args)
    assert done.returncode == 0, done.stdout + done.stderr
    finals = sorted(root.glob("FetchReach/*/seed*/final.json"))
    assert len(finals) == 2
    again = _run(args)
    assert again.returncode == 0 and "2 runs, 2 already finished" in again.stdout
    bad = _run([*args[: -len(overrides)], "seed=3"])
    assert bad.returncode != 0 and "set by the sweep" in bad.stderr
    # asking for more updates extends the finished runs (train.py resume=true)
    more = _run(
        [*args[: -len(overrides)], *[o for o in overrides if o != "updates=4"], "updates=6"]
    )
    assert more.returncode == 0 and "2 runs, 0 already finished" in more.stdout, more.stdout
    assert {json.loads(f.read_text())["updates"] for f in finals} == {6}


def test_sweep_stacks_seeds_in_one_process(cache, tmp_path):
    root = tmp_path / "stacked"
    overrides = [o for o in tiny_overrides(cache, root) if not o.startswith("run_dir")]
    args = [str(RECIPES / "sweep.py"), "--algorithms", "gofar", "--seeds", "0", "1"]
    summaries = tmp_path / "committed"
    args += ["--root", str(root), "--jobs", "1", "--stack", "2", "--summaries", str(summaries)]
    args += ["--", *overrides]
    dry = _run([*args[: -len(overrides) - 1], "--dry-run", "--", *overrides])
    assert dry.returncode == 0 and dry.stdout.count("seeds=[0,1]") == 1, dry.stdout
    done = _run(args)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "1 runs, 0 already finished" in done.stdout
    finals = [
        json.loads((root / "FetchReach" / "gofar" / f"seed{s}" / "final.json").read_text())
        for s in (0, 1)
    ]
    assert [f["seed"] for f in finals] == [0, 1]
    assert all(f["stacked_members"] == 2 for f in finals)
    # --summaries: both members' small files, no checkpoints, in the runs' layout
    copied = sorted(p.relative_to(summaries).as_posix() for p in summaries.rglob("*.*"))
    for s in (0, 1):
        for name in ("config.yaml", "eval.csv", "final.json"):
            assert f"FetchReach/gofar/seed{s}/{name}" in copied
    assert not [c for c in copied if "checkpoint" in c or c.endswith(".pt")]
    assert (summaries / "FetchReach/gofar/seed1/final.json").read_bytes() == (
        root / "FetchReach/gofar/seed1/final.json"
    ).read_bytes()
    again = _run(args)
    assert again.returncode == 0 and "1 runs, 1 already finished" in again.stdout
    # a fresh checkout has the committed summaries but no runs/: nothing is trained again
    shutil.rmtree(root)
    fresh = _run(args)
    assert fresh.returncode == 0 and "1 runs, 1 already finished" in fresh.stdout, fresh.stdout
    assert "2 of them finished in the summaries" in fresh.stdout and not root.exists()


def test_collect_recipe_writes_the_training_recipes_dataset(tmp_path):
    collect_recipe = _load("collect")
    out = tmp_path / "cli"
    args = ["--task", "FetchPush", "--episodes", "4", "--workers", "0", "--out", str(out)]
    collect_recipe.main([*args, "--mixture", "expert=0.5", "random=0.5"])
    lib = collect_composition(
        "FetchPush",
        {"expert": 0.5, "random": 0.5},
        num_episodes=4,
        path=tmp_path / "lib",
        num_workers=0,
        progress=False,
    )
    assert EpisodicDataset.load(out).checksum == lib.checksum
    with pytest.raises(ValueError, match="no scripted expert"):
        collect_composition(
            "PointMass", {"expert": 0.1, "random": 0.9}, num_episodes=2, path=tmp_path / "s"
        )


def test_collect_recipe_noisy_expert_changes_only_the_expert_part(tmp_path, capsys):
    collect_recipe = _load("collect")
    args = ["--task", "FetchPush", "--episodes", "4", "--workers", "0"]
    mix = ["--mixture", "expert=0.5", "random=0.5"]
    clean = collect_recipe.main([*args, *mix, "--out", str(tmp_path / "clean")])
    noisy = collect_recipe.main(
        [*args, *mix, "--expert-noise", "0.3", "--out", str(tmp_path / "n")]
    )
    again = collect_recipe.main(
        [*args, *mix, "--expert-noise", "0.3", "--out", str(tmp_path / "a")]
    )
    assert noisy.checksum == again.checksum != clean.checksum  # seeded: reproducible
    same = [torch.equal(clean.episode(i)["action"], noisy.episode(i)["action"]) for i in range(4)]
    assert sorted(same) == [False, False, True, True]  # the random half is the same episodes
    parts = json.dumps(noisy.metadata)
    assert "expert:noise=0.3" in parts and "expert:noise" not in json.dumps(clean.metadata)
    capsys.readouterr()
    for bad in (["--expert-noise", "0.1"], [*mix, "--expert-noise", "-1"]):
        with pytest.raises(SystemExit):
            collect_recipe.main([*args, *bad, "--out", str(tmp_path / "bad")])
        assert "--expert-noise" in capsys.readouterr().err
    with pytest.raises(ValueError, match="expert:noise=SIGMA"):
        collect("FetchPush", "expert:noise=x", num_episodes=1, num_workers=0, progress=False)


def test_an_interrupted_mixture_keeps_its_finished_parts(tmp_path, monkeypatch):
    """Killed during the random part: the expert part's shards stay, and are reused."""
    import importlib

    collect_module = importlib.import_module("torchrl_gofar.data.collection")

    calls = {"shards": 0}
    real = collect_module._collect_shard

    def counting(*args, **kwargs):
        calls["shards"] += 1
        if args[1] == "random" and calls.get("fail"):
            raise KeyboardInterrupt  # the collection is stopped in the second part
        return real(*args, **kwargs)

    monkeypatch.setattr(collect_module, "_collect_shard", counting)
    kwargs = dict(num_episodes=4, shard_episodes=1, num_workers=0, progress=False)
    path = tmp_path / "mix"
    calls["fail"] = True
    with pytest.raises(KeyboardInterrupt):
        collect_composition("FetchPush", {"expert": 0.5, "random": 0.5}, path=path, **kwargs)
    assert len(list((tmp_path / ".mix.expert").glob("shard_*.pt"))) == 2
    calls.update(fail=False, shards=0)
    done = collect_composition("FetchPush", {"expert": 0.5, "random": 0.5}, path=path, **kwargs)
    assert calls["shards"] == 2  # only the random part's two shards were collected
    fresh = collect_composition(
        "FetchPush", {"expert": 0.5, "random": 0.5}, path=tmp_path / "fresh", **kwargs
    )
    assert done.checksum == fresh.checksum
    assert not (tmp_path / ".mix.expert").exists() and not (tmp_path / ".mix.random").exists()


def test_plan_transfer_recipe_runs_caches_and_reports(tmp_path):
    """The G.4 experiment end to end at toy size: planner, evaluations, table, plot, cache."""
    data = tmp_path / "push"
    collect("FetchPush", "expert", num_episodes=4, num_workers=0, progress=False, path=data)
    recipe = _load("plan_transfer")
    args = [
        "--dataset", str(data), "--scripted-reach", "0.1", "--seeds", "0",
        "--transfer-task", "FetchPush[action_scale=0.5]", "--planner-updates", "3",
        "--planner-batch", "16", "--episodes", "2", "--num-envs", "1", "--gif-episodes", "0",
        "--num-subgoals", "2", "--out", str(tmp_path / "out"), "--no-progress",
    ]  # fmt: skip
    summary = recipe.main(args)
    conditions = [r["condition"] for r in summary["results"]]
    assert conditions == [
        "low_narrow",
        "low",
        "hierarchical",
        "transfer_low",
        "transfer_hierarchical",
    ]
    out = tmp_path / "out"
    assert (out / "planners" / "planner_s0_k5.pt").exists()
    assert (out / "success_vs_distance.png").stat().st_size > 0
    table = (out / "table.md").read_text()
    assert table.count("\n") == 7  # header, rule, five conditions
    # a second run reads every evaluation from the cache and gives the same table
    first = {f.name: f.read_text() for f in (out / "evals").iterdir()}
    again = recipe.main(args)
    assert [r["summary"] for r in again["results"]] == [r["summary"] for r in summary["results"]]
    assert {f.name: f.read_text() for f in (out / "evals").iterdir()} == first
    with pytest.raises(SystemExit):
        recipe.main(
            ["--dataset", str(data), "--out", str(out)]
        )  # neither --low nor --scripted-reach
