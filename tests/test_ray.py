"""The Ray backends: sweeps and searches on Ray Tune, collection shards as Ray tasks.

A local Ray (127.0.0.1, 2 CPUs, no dashboard) starts once for the module; the
tests that need it skip cleanly where ``ray[tune]`` is not installed
(``pip install '.[ray]'``, which ``.ci/run`` does). Faults are injected with
the backends' test hooks: ``TORCHRL_GOFAR_RAY_KILL_ONCE=<marker>`` makes the
first worker to create the marker ``os._exit`` (a training trial right after
Tune registered its first checkpoint, a collection task before it starts), and
``TORCHRL_GOFAR_RAY_KILL_WIPES=1`` makes that trial delete its run directory
first (a node lost with its disk).
"""

from __future__ import annotations

import csv
import importlib.util
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from torchrl_gofar.data import EpisodicDataset, collect
from torchrl_gofar.training import train
from torchrl_gofar.training.trainer import CHECKPOINT
from torchrl_gofar.tune.trial import restore_run_dirs

ROOT = Path(__file__).resolve().parents[1]
RECIPES = ROOT / "recipes"
HAVE_RAY = importlib.util.find_spec("ray") is not None
needs_ray = pytest.mark.skipif(
    not HAVE_RAY, reason="ray[tune] is not installed: pip install '.[ray]'"
)
KILL, WIPES = "TORCHRL_GOFAR_RAY_KILL_ONCE", "TORCHRL_GOFAR_RAY_KILL_WIPES"


def _load(name: str):
    spec = importlib.util.spec_from_file_location(f"recipe_{name}", RECIPES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def tiny(cache: Path, updates: int = 24, every: int = 8) -> list[str]:
    """Hydra overrides of a run of a few seconds on the shared 500-transition dataset."""
    return [
        f"updates={updates}",
        "batch_size=16",
        "algorithm.hidden=[16]",
        "dataset.transitions=500",
        f"dataset.cache_dir={cache}",
        f"eval.every={every}",
        "eval.episodes=1",
        "eval.final_episodes=1",
        "eval.num_envs=1",
        f"checkpoint.every={every}",
        "log.every=4",
    ]


@pytest.fixture(scope="module")
def ray_cluster():
    if not HAVE_RAY:
        pytest.skip("ray[tune] is not installed: pip install '.[ray]'")
    import ray

    ray.init(
        address="local",
        num_cpus=2,
        include_dashboard=False,
        _node_ip_address="127.0.0.1",
        log_to_driver=False,
    )
    yield ray
    ray.shutdown()


@pytest.fixture(scope="module")
def sweep4(ray_cluster, cache, tmp_path_factory):
    """2 algorithms x 2 seeds on Ray Tune; one trial is killed once after its first checkpoint
    and loses its run directory."""
    storage = tmp_path_factory.mktemp("ray_sweep")
    marker = storage.parent / f"{storage.name}.killed"
    sweep = _load("sweep")
    args = ["--backend", "ray", "--algorithms", "gcsl", "wgcsl", "--seeds", "0", "1"]
    args += ["--storage", str(storage), "--", *tiny(cache)]
    os.environ[KILL], os.environ[WIPES] = str(marker), "1"
    try:
        rc = sweep.main(args)
    finally:
        del os.environ[KILL], os.environ[WIPES]
    return storage, marker, rc


# ---------------------------------------------------------------------------- no Ray needed


def test_on_evaluation_hook_sees_each_evaluation_after_its_checkpoint(cache, tmp_path):
    seen = []

    def hook(trainer, row):
        state = torch.load(trainer.run_dir / CHECKPOINT, weights_only=True)
        seen.append((row["update"], trainer.update_count, state["update"], row["episodes"]))

    run = tmp_path / "run"
    overrides = {
        "algorithm": {"name": "gcsl", "hidden": [16]},
        "updates": 9,
        "batch_size": 16,
        "dataset": {"transitions": 500, "cache_dir": str(cache)},
        "eval": {"every": 3, "episodes": 1, "final_episodes": 2, "num_envs": 1},
        "checkpoint": {"every": 3},
        "run_dir": str(run),
        "progress": False,
    }
    final = train(overrides, log=lambda *_: None, on_evaluation=hook)
    assert seen == [(3, 3, 3, 1), (6, 6, 6, 1)]  # not the final one: that is final.json
    assert final["updates"] == 9


def test_a_restarted_trial_keeps_the_newest_checkpoint(tmp_path):
    tune_ckpt = tmp_path / "tune"
    (tune_ckpt / "member0" / "checkpoints").mkdir(parents=True)
    torch.save({"update": 8}, tune_ckpt / "member0" / CHECKPOINT)
    (tune_ckpt / "member0" / "eval.csv").write_text("tune\n")
    (tune_ckpt / "sweep.json").write_text(json.dumps({"update": 8, "members": 1}))
    run = tmp_path / "run"
    assert restore_run_dirs([run], None) == "none"
    assert restore_run_dirs([run], tune_ckpt) == "tune"  # a lost run dir: Tune's copy
    assert (run / "eval.csv").read_text() == "tune\n"
    torch.save({"update": 16}, run / CHECKPOINT)  # the run went on past Tune's copy
    (run / "eval.csv").write_text("local\n")
    assert restore_run_dirs([run], tune_ckpt) == "local"
    assert (run / "eval.csv").read_text() == "local\n"
    torch.save({"update": 4}, run / CHECKPOINT)  # older than Tune's: Tune's wins
    assert restore_run_dirs([run], tune_ckpt) == "tune"
    assert torch.load(run / CHECKPOINT, weights_only=True)["update"] == 8


@pytest.mark.parametrize("recipe", ["sweep", "collect"])
def test_backend_ray_without_ray_is_one_clear_line(tmp_path, recipe):
    args = {
        "sweep": ["--backend", "ray", "--storage", str(tmp_path)],
        "collect": ["--backend", "ray", "--task", "FetchReach", "--episodes", "1"]
        + ["--out", str(tmp_path / "d")],
    }[recipe]
    code = (
        "import runpy, sys; sys.modules['ray'] = None; "  # import ray fails as if not installed
        f"sys.argv = ['{recipe}.py', *{args!r}]; "
        f"runpy.run_path({str(RECIPES / f'{recipe}.py')!r}, run_name='__main__')"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode != 0
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: the Ray backend needs"), done.stderr
    assert "pip install 'torchrl-gofar[ray]'" in lines[0]


@needs_ray
def test_search_space_parsing():
    from ray.tune.search.sample import Categorical, Float, Integer

    from torchrl_gofar.tune.search_space import parse_search_space

    space = parse_search_space(
        [
            "algorithm.lr_actor=loguniform:1e-4,1e-2",
            "batch_size=grid:16,32",
            "algorithm.hidden=choice:[16],[16,16]",
            "eval.every=randint:4,9",
            "algorithm.gamma=uniform:0.9,0.99",
        ]
    )
    assert space["batch_size"] == {"grid_search": [16, 32]}
    assert isinstance(space["algorithm.hidden"], Categorical)
    assert space["algorithm.hidden"].categories == [[16], [16, 16]]
    assert isinstance(space["algorithm.lr_actor"], Float)
    assert isinstance(space["eval.every"], Integer)
    assert 0.9 <= space["algorithm.gamma"].sample() < 0.99
    for bad, message in [
        ("lr=0.1", "KEY=KIND:VALUES"),
        ("seed=grid:1,2", "set by the sweep"),
        ("algorithm=grid:gcsl,am", "set by the sweep"),
        ("algorithm.lr_actor=loguniform:0,1", "0 < LOW < HIGH"),
        ("batch_size=uniform:1", "LOW,HIGH"),
    ]:
        with pytest.raises(ValueError, match=message):
            parse_search_space([bad])


def test_search_flags_need_the_ray_backend(capsys):
    sweep = _load("sweep")
    with pytest.raises(SystemExit):
        sweep.main(["--search", "batch_size=grid:16,32"])
    assert "--search need --backend ray" in capsys.readouterr().err


# ---------------------------------------------------------------------------- on Ray


def test_ray_sweep_finishes_and_report_reads_its_storage(sweep4):
    storage, _, rc = sweep4
    assert rc == 0
    finals = sorted(storage.glob("FetchReach/*/seed*/final.json"))
    assert [f.parent.relative_to(storage).as_posix() for f in finals] == [
        "FetchReach/gcsl/seed0",
        "FetchReach/gcsl/seed1",
        "FetchReach/wgcsl/seed0",
        "FetchReach/wgcsl/seed1",
    ]
    assert {json.loads(f.read_text())["updates"] for f in finals} == {24}
    trials = (storage / "tune" / "sweep" / "trials.csv").read_text().splitlines()
    assert len(trials) == 5 and all(",finished," in t for t in trials[1:])
    report = _load("report")
    out = storage / "report"
    assert report.main([str(storage), "--out", str(out), "--no-plots", "--no-paper"]) == 0
    table = (out / "results.md").read_text()
    assert "4 runs under" in table and "| FetchReach |" in table
    assert "GCSL" in table and "WGCSL" in table


def test_a_killed_trial_is_retried_and_equals_an_uninterrupted_run(sweep4, cache, tmp_path):
    storage, marker, rc = sweep4
    assert rc == 0 and marker.exists()  # one trial was killed, and the sweep still passed
    logs = {p: p.read_text() for p in storage.glob("FetchReach/*/seed*/stdout.log")}
    resumed = [p.parent for p, text in logs.items() if "resuming from the tune checkpoint" in text]
    assert len(resumed) == 1, logs  # its run dir was wiped: Tune's copy brought it back
    run = resumed[0]
    assert "resumed" in logs[run / "stdout.log"] and "at update 8" in logs[run / "stdout.log"]
    # the same run, uninterrupted, in this process
    algorithm, seed = run.parent.name, int(run.name.removeprefix("seed"))
    sweep = _load("sweep")
    config = sweep.base_configs(
        sweep.argparse.Namespace(
            tasks=["FetchReach"],
            algorithms=[algorithm],
            overrides=tiny(cache),
            gpus_per_trial=0,
        ),
        {},
        threads=1,
    )[("FetchReach", algorithm)]
    config.update(seed=seed, run_dir=str(tmp_path / "reference"))
    reference = train(config, log=lambda *_: None)
    killed = json.loads((run / "final.json").read_text())
    assert killed["metrics"] == reference["metrics"] and killed["updates"] == 24
    ours = torch.load(run / CHECKPOINT, weights_only=True)["algorithm"]
    theirs = torch.load(tmp_path / "reference" / CHECKPOINT, weights_only=True)["algorithm"]
    flat_ours, flat_theirs = _tensors(ours), _tensors(theirs)
    assert flat_ours.keys() == flat_theirs.keys() and flat_ours
    for key, value in flat_ours.items():
        assert torch.equal(value, flat_theirs[key]), key


def _tensors(state, prefix: str = "") -> dict[str, torch.Tensor]:
    out = {}
    if isinstance(state, torch.Tensor):
        out[prefix] = state
    elif isinstance(state, dict):
        for k, v in state.items():
            out.update(_tensors(v, f"{prefix}/{k}"))
    elif isinstance(state, list | tuple):
        for i, v in enumerate(state):
            out.update(_tensors(v, f"{prefix}/{i}"))
    return out


def test_an_interrupted_experiment_resumes_and_skips_finished_trials(ray_cluster, cache, tmp_path):
    storage = tmp_path / "interrupted"
    args = ["--backend", "ray", "--algorithms", "gcsl", "--seeds", "0", "1"]
    args += ["--storage", str(storage), "--max-concurrent", "1", "--", *tiny(cache)]
    address = ray_cluster.get_runtime_context().gcs_address
    log = open(tmp_path / "driver.log", "w")  # noqa: SIM115 (closed below)
    driver = subprocess.Popen(
        [sys.executable, str(RECIPES / "sweep.py"), "--address", address, *args],
        cwd=ROOT,
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    first, second = (storage / "FetchReach" / "gcsl" / f"seed{s}" for s in (0, 1))
    try:
        # generous: on a loaded 2-core machine (CI beside training runs) the first trial
        # took over 120 s; the check is that it finishes, not how fast
        deadline = time.monotonic() + 400
        # one trial at a time: the second starts once Tune has recorded the first as done
        while not (second / "stdout.log").exists():
            alive = time.monotonic() < deadline and driver.poll() is None
            assert alive, (tmp_path / "driver.log").read_text()[-3000:]
            time.sleep(0.2)
        driver.send_signal(signal.SIGINT)  # Ctrl+C: Tune saves the experiment and stops
        driver.wait(timeout=120)
    finally:
        if driver.poll() is None:
            driver.kill()
        log.close()
    assert (first / "final.json").exists() and not (second / "final.json").exists()
    sweep = _load("sweep")
    assert sweep.main(args) == 0  # the same command
    assert (second / "final.json").exists()
    assert (first / "stdout.log").read_text().count("$ Ray Tune trial") == 1  # skipped
    assert (second / "stdout.log").read_text().count("$ Ray Tune trial") == 2  # resumed


def test_ray_collection_equals_local_and_survives_a_killed_worker(
    ray_cluster, tmp_path, monkeypatch
):
    kwargs = dict(num_episodes=6, shard_episodes=2, seed=3, progress=False)
    local = collect("FetchReach", "random", num_workers=0, path=tmp_path / "local", **kwargs)
    marker = tmp_path / "killed"
    monkeypatch.setenv(KILL, str(marker))
    on_ray = collect("FetchReach", "random", backend="ray", path=tmp_path / "ray", **kwargs)
    assert marker.exists()  # a worker died before its shard; Ray ran the shard again
    assert EpisodicDataset.load(tmp_path / "ray").checksum == local.checksum
    assert on_ray.num_episodes == 6 and not (tmp_path / "ray.shards").exists()


def test_random_search_with_asha_stops_the_worst_trials_early(ray_cluster, cache, tmp_path):
    storage = tmp_path / "search"
    sweep = _load("sweep")
    args = ["--backend", "ray", "--algorithms", "gcsl", "--seeds", "0", "--storage", str(storage)]
    args += ["--search", "algorithm.lr_actor=loguniform:1e-5,3e-2", "--samples", "6", "--asha"]
    args += ["--", *tiny(cache, updates=40, every=10)]
    assert sweep.main(args) == 0
    with open(storage / "tune" / "sweep" / "trials.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 6 and len({r["algorithm.lr_actor"] for r in rows}) == 6
    stopped = [r for r in rows if r["status"].startswith("stopped")]
    finished = [r for r in rows if r["status"] == "finished"]
    assert stopped and finished and len(stopped) + len(finished) == 6
    for r in stopped:  # their recorded update counts are below the budget
        run = Path(r["run_dir"])
        assert int(r["update"]) < 40 and not (run / "final.json").exists()
        last = (run / "eval.csv").read_text().splitlines()[-1]
        assert int(last.split(",")[0]) == int(r["update"])
    # ASHA stops a trial at a rung only below what another trial scored there
    scores = {r["run_dir"]: _scores(Path(r["run_dir"])) for r in rows}
    for r in stopped:
        at = int(r["update"])
        better = [s[at] for d, s in scores.items() if d != r["run_dir"] and at in s]
        assert better and max(better) > scores[r["run_dir"]][at], (r, scores)
    table = (storage / "tune" / "sweep" / "best_configs.md").read_text()
    assert "algorithm.lr_actor" in table and table.count("\n| ") == 6  # one row per config


def _scores(run_dir: Path) -> dict[int, float]:
    """``update -> success_score`` from a run's eval.csv (what was reported to ASHA)."""
    from torchrl_gofar.tune.search_space import success_score

    with open(run_dir / "eval.csv") as f:
        return {int(r["update"]): success_score(r) for r in csv.DictReader(f)}


@pytest.mark.skipif(importlib.util.find_spec("optuna") is None, reason="optuna not installed")
def test_optuna_search(ray_cluster, cache, tmp_path):
    storage = tmp_path / "optuna"
    sweep = _load("sweep")
    args = ["--backend", "ray", "--algorithms", "gcsl", "--seeds", "0", "--storage", str(storage)]
    args += ["--search", "algorithm.lr_actor=loguniform:1e-4,1e-2", "--samples", "2"]
    args += ["--searcher", "optuna", "--", *tiny(cache, updates=8, every=4)]
    assert sweep.main(args) == 0
    rows = (storage / "tune" / "sweep" / "trials.csv").read_text().splitlines()
    assert len(rows) == 3 and all(",finished," in r for r in rows[1:])
    two_seeds = [*args[:6], "1", *args[6:]]  # two seeds are a grid: refused
    assert sweep.main(two_seeds) == 2


@needs_ray
def test_docstring_examples():
    import doctest

    from torchrl_gofar.tune import search_space

    result = doctest.testmod(
        search_space, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE
    )
    assert result.attempted > 0 and result.failed == 0
