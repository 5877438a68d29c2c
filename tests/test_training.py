"""The training recipe's library: every algorithm trains, resume is exact, configs are checked."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
import yaml

from torchrl_gofar.data import DatasetError, DatasetTaskMismatchError, EpisodicDataset, collect
from torchrl_gofar.training import (
    ALGORITHMS,
    DEFAULT_CONFIG,
    ConfigError,
    RunError,
    Trainer,
    available_algorithms,
    resolve_config,
    train,
)
from torchrl_gofar.training.algorithms import resolve_params
from torchrl_gofar.training.defaults import CONFIG_DIR
from torchrl_gofar.training.trainer import CHECKPOINT, EVAL_COLUMNS

CONFIGS = CONFIG_DIR  # the one copy of every default (torchrl_gofar/configs)


def tiny(cache: Path, run_dir: Path, algorithm: str = "gofar", **over) -> dict:
    cfg = {
        "algorithm": {"name": algorithm, "hidden": [32, 32]},
        "updates": 6,
        "batch_size": 16,
        "num_threads": 1,
        "dataset": {"transitions": 500, "cache_dir": str(cache)},
        "eval": {"every": 3, "episodes": 2, "final_episodes": 2, "num_envs": 1},
        "checkpoint": {"every": 3},
        "log": {"every": 2},
        "run_dir": str(run_dir),
        "progress": False,
    }
    for key, value in over.items():
        if isinstance(value, dict):
            cfg.setdefault(key, {}).update(value)
        else:
            cfg[key] = value
    return cfg


@pytest.mark.parametrize("algorithm", available_algorithms())
def test_every_algorithm_trains_on_fetchreach(cache, tmp_path, algorithm):
    final = train(tiny(cache, tmp_path / algorithm, algorithm), log=lambda *_: None)
    run = tmp_path / algorithm
    assert final["updates"] == 6 and final["algorithm"] == algorithm
    assert set(final["metrics"]) == set(EVAL_COLUMNS[3:])
    assert 0.0 <= final["metrics"]["success_rate"] <= 1.0
    assert final["dataset"]["transitions"] == 500 and len(final["dataset"]["sha256"]) == 64
    rows = (run / "eval.csv").read_text().splitlines()
    assert rows[0] == ",".join(EVAL_COLUMNS)
    assert [int(r.split(",")[0]) for r in rows[1:]] == [3, 6]  # eval at 3, final at 6
    assert json.loads((run / "final.json").read_text()) == final
    saved = yaml.safe_load((run / "config.yaml").read_text())
    assert saved["algorithm"]["name"] == algorithm
    assert (run / CHECKPOINT).exists()
    scalars = run / "logs" / "scalars"
    assert (scalars / "train" / "updates_per_s.csv").exists()
    assert (scalars / "eval" / "success_rate.csv").exists()


def _params(run_dir: Path) -> dict[str, torch.Tensor]:
    state = torch.load(run_dir / CHECKPOINT, weights_only=False)
    return state["algorithm"]["modules"]


@pytest.mark.parametrize("algorithm", ["gofar", "am", "cql"])
def test_resume_is_identical_to_an_uninterrupted_run(cache, tmp_path, algorithm):
    quiet = {"log": lambda *_: None}
    full = train(tiny(cache, tmp_path / "full", algorithm, updates=12), **quiet)
    train(tiny(cache, tmp_path / "split", algorithm, updates=6), **quiet)
    resumed = train(tiny(cache, tmp_path / "split", algorithm, updates=12, resume=True), **quiet)
    a, b = _params(tmp_path / "full"), _params(tmp_path / "split")
    assert a.keys() == b.keys() and len(a) > 0
    for key in a:
        assert torch.equal(a[key], b[key]), key
    assert resumed["metrics"] == full["metrics"]
    # the resumed run's eval.csv continues the first part's rows (no duplicates)
    updates = [
        int(r.split(",")[0]) for r in (tmp_path / "split" / "eval.csv").read_text().split()[1:]
    ]
    assert updates == [3, 6, 9, 12]


def test_resume_from_a_mid_run_checkpoint(cache, tmp_path):
    """Simulate a crash: rows and logs written after the last checkpoint are redone."""
    run = tmp_path / "run"
    full = train(tiny(cache, tmp_path / "full", updates=9), log=lambda *_: None)
    trainer = Trainer(tiny(cache, run, updates=9), log=lambda *_: None)
    trainer.cfg["updates"] = 5  # stop early: checkpoint at 3, eval rows at 3 and 5
    trainer.run()
    (run / "final.json").unlink()
    state = torch.load(run / CHECKPOINT, weights_only=False)
    assert state["update"] == 5
    # roll the checkpoint back to update 3 as a crash between checkpoints would leave it
    train(tiny(cache, tmp_path / "ck3", updates=3), log=lambda *_: None)
    (run / CHECKPOINT).write_bytes((tmp_path / "ck3" / CHECKPOINT).read_bytes())
    resumed = train(tiny(cache, run, updates=9, resume=True), log=lambda *_: None)
    assert resumed["metrics"] == full["metrics"]
    updates = [int(r.split(",")[0]) for r in (run / "eval.csv").read_text().split()[1:]]
    assert updates == [3, 6, 9]


def test_finished_run_resumes_as_a_no_op_and_refuses_overwrite(cache, tmp_path):
    cfg = tiny(cache, tmp_path / "run")
    first = train(cfg, log=lambda *_: None)
    messages = []
    assert train(cfg, log=messages.append) == first  # the same finished run is reported
    assert "already finished" in messages[0]
    with pytest.raises(RunError, match="resume=true"):
        train({**cfg, "seed": 1}, log=lambda *_: None)  # another run in the same directory
    messages = []
    again = train({**cfg, "resume": True}, log=messages.append)
    assert again == first and "already finished" in messages[0]
    with pytest.raises(ConfigError, match="algorithm.lr_actor"):
        changed = tiny(cache, tmp_path / "run", resume=True)
        changed["algorithm"]["lr_actor"] = 1e-2
        train(changed, log=lambda *_: None)


def test_label_names_the_run_in_reports_and_may_change_on_resume(cache, tmp_path):
    from torchrl_gofar.reports.runs import find_runs

    cfg = tiny(cache, tmp_path / "runs" / "FetchReach" / "gofar" / "seed0", label="GoFAR (KL, x)")
    train(cfg, log=lambda *_: None)
    (run,) = find_runs(tmp_path / "runs")
    assert run.label == run.display == "GoFAR (KL, x)"
    messages = []
    train({**cfg, "label": "renamed", "resume": True}, log=messages.append)  # a name only
    assert "already finished" in messages[0]
    for bad in (3, "  ", ["a"]):
        with pytest.raises(ConfigError, match="label must be a non-empty string or null"):
            resolve_config({"label": bad})


def test_load_trained_gives_the_checkpoints_policy_and_writes_nothing(cache, tmp_path):
    from tensordict import TensorDict

    from torchrl_gofar.training import load_trained

    run = tmp_path / "run"
    cfg = tiny(cache, run)
    train(cfg, log=lambda *_: None)
    before = sorted(p.relative_to(run) for p in run.rglob("*"))
    saved = _params(run)
    with load_trained(run) as t:
        assert t.update_count == 6 and str(t.run_dir) != str(run)
        loaded = t.algorithm.state_dict()
        assert all(torch.equal(loaded[k], v) for k, v in saved.items())
        obs = torch.zeros(3, t.task.obs_dim)
        goal = torch.zeros(3, t.task.goal_dim)
        td = TensorDict({"observation": obs, "desired_goal": goal}, batch_size=[3])
        assert t.algorithm.policy(td).get("action").shape == (3, t.task.action_dim)
    assert sorted(p.relative_to(run) for p in run.rglob("*")) == before
    with pytest.raises(FileNotFoundError, match="checkpoints/last.pt"):
        (run / CHECKPOINT).unlink()
        with load_trained(run):
            pass


def test_dataset_of_another_task_is_refused(cache, tmp_path):
    push = tmp_path / "push"
    collect("FetchPush", "random", num_episodes=2, num_workers=0, progress=False, path=push)
    cfg = tiny(cache, tmp_path / "run", dataset={"path": str(push)})
    with pytest.raises(DatasetTaskMismatchError, match="FetchPush"):
        train(cfg, log=lambda *_: None)
    with pytest.raises(FileNotFoundError, match="recipes/collect.py"):
        train(tiny(cache, tmp_path / "r2", dataset={"path": str(tmp_path / "nope")}))


def test_self_collected_dataset_is_cached(cache, tmp_path):
    messages = []
    train(tiny(cache, tmp_path / "a", dataset={"transitions": 100}), log=messages.append)
    assert any("collecting" in m for m in messages)
    path = cache / "FetchReach-random-100-seed0"
    assert EpisodicDataset.load(path).num_transitions == 100
    messages.clear()
    train(tiny(cache, tmp_path / "b", dataset={"transitions": 100}), log=messages.append)
    assert not any("collecting" in m for m in messages)


@pytest.mark.parametrize(
    "override, match",
    [
        ({"algorithm": {"name": "nope"}}, "Unknown algorithm 'nope'; choose from"),
        ({"task": {"name": "FetchJump"}}, "Unknown task 'FetchJump'; choose from"),
        ({"updates": 0}, "updates must be an integer >= 1"),
        ({"batch_size": "big"}, "batch_size must be an integer"),
        ({"eval": {"every": -1}}, "eval.every must be an integer >= 1"),
        ({"algorithm": {"name": "gofar", "lr_actor": -1}}, "gofar.lr_actor must be a positive"),
        ({"algorithm": {"name": "gofar", "gamma": 1.5}}, r"gofar.gamma must lie in \(0, 1\)"),
        ({"algorithm": {"name": "wgcsl", "relabel_ratio": 2}}, "relabel_ratio must lie in"),
        (
            {"algorithm": {"name": "gcsl", "lr_critic": 1e-3}},
            r"Unknown gcsl option\(s\) \['lr_critic'\]",
        ),
        ({"algorithm": {"name": "gofar", "divergence": "nope"}}, "nope"),
        ({"learning_rate": 1}, "Unknown config key 'learning_rate'"),
        ({"eval": {"episode": 3}}, "Unknown config key 'eval.episode'"),
        ({"log": {"backend": "mlflow"}}, "log.backend must be one of"),
        ({"dataset": {"composition": "expert"}}, "dataset.composition must be one of"),
        ({"resume": "yes"}, "resume must be true or false"),
    ],
)
def test_config_errors_name_the_key(override, match):
    with pytest.raises((ConfigError, ValueError), match=match):
        cfg = resolve_config(override)
        if "divergence" in str(override):  # checked when the loss is built
            from torchrl_gofar.envs import get_task
            from torchrl_gofar.networks import InputNormalizer
            from torchrl_gofar.training import build_algorithm

            task = get_task("FetchReach")
            norms = (InputNormalizer(task.obs_dim), InputNormalizer(task.goal_dim))
            build_algorithm("gofar", task, norms, cfg["algorithm"])


def test_per_task_defaults_follow_the_paper():
    def algo(name, task, **kw):
        return resolve_config({"algorithm": {"name": name, **kw}, "task": {"name": task}})[
            "algorithm"
        ]

    assert algo("ddpg", "FetchReach")["relabel_ratio"] == 0.2  # tables 4-6
    assert algo("ddpg", "FetchPush")["relabel_ratio"] == 0.5
    assert algo("ddpg", "FetchReach", relabel_ratio=0.7)["relabel_ratio"] == 0.7  # explicit wins
    # AM chains on every task by default, as the public code; "paper" is G.1's per-task text
    for task in ("FetchReach", "FetchPush", "FetchPickAndPlace", "DClawTurn"):
        assert algo("am", task)["goal_chaining"] is True
    assert algo("am", "FetchReach", goal_chaining="paper")["goal_chaining"] is True
    for task in ("FetchPush", "FetchPickAndPlace", "FetchSlide"):
        assert algo("am", task, goal_chaining="paper")["goal_chaining"] is False
    assert algo("am", "FetchPush", goal_chaining=False)["goal_chaining"] is False
    assert algo("am", "DClawTurn")["relabel_ratio"] == 1.0
    cfg = resolve_config({"task": {"name": "FetchPush"}})
    assert cfg["dataset"]["composition"] == "mixture"  # G.3


@pytest.mark.parametrize(
    "path", sorted((CONFIGS / "algorithm").glob("*.yaml")), ids=lambda p: p.stem
)
def test_the_algorithm_yaml_is_the_library_default(path):
    """One source: ALGORITHMS reads the yaml Hydra composes; nothing else restates it."""
    data = yaml.safe_load(path.read_text())
    spec = ALGORITHMS[data.pop("name")]
    assert path.stem == spec.name
    assert dict(spec.defaults) == data
    # a null is the per-task / per-variant default: resolved for every task
    for task in ("FetchReach", "FetchPush", "DClawTurn"):
        resolved = resolve_params(spec.name, task, {})
        for key, value in data.items():
            if value is None and key in ("relabel_ratio", "goal_chaining"):
                per_variant = spec.name.startswith("gofar") and key == "relabel_ratio"
                assert per_variant or resolved[key] is not None, (spec.name, task, key)
    # the recipe's top-level defaults are config.yaml's
    top = yaml.safe_load((CONFIGS / "config.yaml").read_text())
    skip = ("algorithm", "task", "run_dir", "defaults", "hydra")
    assert {k: v for k, v in DEFAULT_CONFIG.items() if k not in skip} == {
        k: v for k, v in top.items() if k not in skip
    }
    # Hydra's run_dir interpolation and resolve_config's default name the same directory
    from omegaconf import OmegaConf

    interpolated = OmegaConf.create(
        {
            "task": {"name": "FetchPush"},
            "algorithm": {"name": "wgcsl"},
            "seed": 3,
            "run_dir": top["run_dir"],
        }
    )
    expected = resolve_config(
        {"task": {"name": "FetchPush"}, "algorithm": {"name": "wgcsl"}, "seed": 3}
    )["run_dir"]
    assert OmegaConf.to_container(interpolated, resolve=True)["run_dir"] == expected


def test_the_docs_defaults_table_is_generated_from_the_yaml():
    from torchrl_gofar.training.defaults import defaults_table

    page = (Path(__file__).resolve().parents[1] / "docs" / "recipes.md").read_text()
    start, end = "<!-- defaults-table:begin -->\n", "<!-- defaults-table:end -->"
    assert page[page.index(start) + len(start) : page.index(end)] == defaults_table()


def test_task_yaml_covers_every_task():
    from torchrl_gofar.envs import available_tasks, get_task

    names = {yaml.safe_load(p.read_text())["name"] for p in (CONFIGS / "task").glob("*.yaml")}
    # derived tasks (Fetch variants, goal-space planner views) are registered on demand
    derived = {"variant", "goal-space"}
    assert names == {n for n in available_tasks() if not derived & set(get_task(n).tags)}


def test_optional_logger_backend_missing_is_a_clear_error(cache, tmp_path):
    import importlib.util

    if importlib.util.find_spec("tensorboard") is not None:
        pytest.skip("tensorboard is installed here")
    cfg = tiny(cache, tmp_path / "run", log={"backend": "tensorboard"})
    with pytest.raises(ConfigError, match="pip install tensorboard"):
        train(cfg, log=lambda *_: None)
    assert not (tmp_path / "run").exists()  # refused before anything was written


def test_compiled_losses_train(cache, tmp_path):
    final = train(tiny(cache, tmp_path / "run", "gofar", compile=True), log=lambda *_: None)
    assert final["updates"] == 6 and 0.0 <= final["metrics"]["success_rate"] <= 1.0


def test_gofar_trainer_normalises_discriminator_inputs_with_desired_goal_statistics(
    cache, tmp_path
):
    trainer = Trainer(tiny(cache, tmp_path / "run"), log=lambda *_: None)
    desired = trainer.dataset.data["desired_goal"].reshape(-1, trainer.task.goal_dim)
    norm = trainer.algorithm.discriminator_loss.input_normalizer
    assert norm is trainer.algorithm.reward.input_normalizer
    torch.testing.assert_close(norm.mean, desired.mean(0))
    assert trainer.algorithm.loss.dual_scale == 2.0  # the public code's (y+1)^2


def test_lr_schedule_decays_every_optimiser(cache, tmp_path):
    import math

    cfg = tiny(cache, tmp_path / "run", lr_schedule="cosine", updates=8)
    trainer = Trainer(cfg, log=lambda *_: None)
    algo = trainer.algorithm
    base = [g["lr"] for o in algo._optimizers() for g in o.param_groups]
    batch = trainer.replay_buffer.sample()
    for step in (0, 2, 4, 8):
        trainer.stepper.update(batch.clone(), step)
        factor = (1 + math.cos(math.pi * step / 8)) / 2
        lrs = [g["lr"] for o in algo._optimizers() for g in o.param_groups]
        assert lrs == pytest.approx([b * factor for b in base]), step
    assert len(base) == 3  # actor, value and the discriminator
    with pytest.raises(ConfigError, match="lr_schedule"):
        resolve_config({"lr_schedule": "step"})


def test_lr_schedule_refuses_a_resume_that_changes_updates(cache, tmp_path):
    cfg = tiny(cache, tmp_path / "run", lr_schedule="linear", updates=3)
    train(cfg, log=lambda *_: None)
    with pytest.raises(ConfigError, match="lr schedule"):
        Trainer({**cfg, "updates": 6, "resume": True}, log=lambda *_: None)


def test_cycle_discriminator_schedule_in_the_training_loop(cache, tmp_path):
    """The public cadence: ``target_update_every`` discriminator steps before each cycle."""
    cfg = tiny(cache, tmp_path / "run", updates=6)
    cfg["algorithm"].update(discriminator_schedule="cycle", target_update_every=4)
    trainer = Trainer(cfg, log=lambda *_: None)
    trainer.run()
    opt = trainer.algorithm.discriminator_optimizer
    steps = {int(s["step"]) for s in opt.state_dict()["state"].values()}
    assert steps == {8}  # before updates 0 and 4


def test_resume_refuses_a_checkpoint_that_would_run_code(cache, tmp_path):
    """A pickle whose ``__reduce__`` calls a function is refused, and the function never runs."""
    run = tmp_path / "run"
    cfg = tiny(cache, run, updates=3)
    train(cfg, log=lambda *_: None)
    marker = tmp_path / "payload-ran"

    class Payload:
        def __reduce__(self):
            return (marker.touch, ())

    torch.save({"update": 1, "payload": Payload()}, run / CHECKPOINT)
    trainer = Trainer({**cfg, "updates": 4, "resume": True}, log=lambda *_: None)
    with pytest.raises(RunError, match="arbitrary code"):
        trainer.run()
    assert not marker.exists()


@pytest.mark.parametrize("damage", ["truncated", "random bytes", "not a checkpoint"])
def test_resume_from_a_damaged_checkpoint_is_one_clear_error(cache, tmp_path, damage):
    run = tmp_path / "run"
    cfg = tiny(cache, run, updates=3)
    train(cfg, log=lambda *_: None)
    ckpt = run / CHECKPOINT
    if damage == "truncated":
        ckpt.write_bytes(ckpt.read_bytes()[:300])
    elif damage == "random bytes":
        ckpt.write_bytes(torch.randint(0, 256, (5000,), dtype=torch.uint8).numpy().tobytes())
    else:
        torch.save({"update": 3}, ckpt)  # valid tensors-only file, wrong content
    message = "not a checkpoint of this run" if damage == "not a checkpoint" else "not a readable"
    with pytest.raises(RunError, match=message):
        Trainer({**cfg, "updates": 4, "resume": True}, log=lambda *_: None).run()


def test_nan_in_the_dataset_is_refused_before_training(cache, tmp_path):
    source = EpisodicDataset.load(cache / "FetchReach-random-500-seed0")
    data = source.data.clone()
    data["observation"][123, 4] = float("nan")
    EpisodicDataset(data, "FetchReach", allow_nonfinite=True).save(
        tmp_path / "nan-data", allow_nonfinite=True
    )
    cfg = tiny(cache, tmp_path / "run", dataset={"path": str(tmp_path / "nan-data")})
    with pytest.raises(DatasetError, match=r"'observation'.*row 123"):
        train(cfg, log=lambda *_: None)
    assert not (tmp_path / "run" / "final.json").exists()


def test_a_diverging_run_stops_instead_of_saving_nan_weights(cache, tmp_path):
    cfg = tiny(cache, tmp_path / "run")
    cfg["algorithm"]["lr_actor"] = 1e30  # the actor's weights overflow in a few updates
    cfg["algorithm"]["lr_critic"] = 1e30
    with pytest.raises(RunError, match="not finite|non-finite"):
        train(cfg, log=lambda *_: None)
    assert not (tmp_path / "run" / "final.json").exists()
    assert not (tmp_path / "run" / CHECKPOINT).exists()  # no NaN checkpoint was written


def test_a_second_process_cannot_train_the_same_run_dir(cache, tmp_path):
    cfg = tiny(cache, tmp_path / "run")
    first = Trainer(cfg, log=lambda *_: None)
    assert first.start() is None  # holds the run directory's lock
    second = Trainer({**cfg, "resume": True}, log=lambda *_: None)
    with pytest.raises(RunError, match="being trained by pid"):
        second.start()
    first.close()
    first.run_started()  # finishes and releases the lock
    assert Trainer({**cfg, "resume": True}, log=lambda *_: None).run()["updates"] == 6


def test_a_run_killed_before_its_first_checkpoint_does_not_repeat_its_evaluations(cache, tmp_path):
    run = tmp_path / "run"
    cfg = tiny(cache, run, checkpoint={"every": 100})  # no checkpoint before the end
    t = Trainer(cfg, log=lambda *_: None)
    t.start()
    for _ in range(4):  # an evaluation at 3, then "killed"
        t.record(t.stepper.update(t.stepper.sample(), t.update_count), 0.0)
    assert len((run / "eval.csv").read_text().splitlines()) == 2
    t._unlock()
    final = Trainer({**cfg, "resume": True}, log=lambda *_: None).run()
    updates = [int(r.split(",")[0]) for r in (run / "eval.csv").read_text().splitlines()[1:]]
    assert updates == [3, 6] and final["updates"] == 6


@pytest.mark.parametrize(
    ("override", "message"),
    [
        (
            {"algorithm": {"name": "gofar", "lr_actor": float("inf")}},
            "lr_actor must be a positive finite",
        ),
        ({"algorithm": {"name": "gofar", "gradient_penalty": -1.0}}, "gradient_penalty"),
        ({"algorithm": {"name": "gofar", "max_weight": 0}}, "max_weight"),
        ({"algorithm": {"name": "gofar", "dual_scale": float("nan")}}, "dual_scale"),
        (
            {"algorithm": {"name": "gofar", "delay_value": "yes"}},
            "delay_value must be true or false",
        ),
        ({"algorithm": {"name": "iql", "expectile": 1.5}}, "expectile"),
        ({"algorithm": {"name": "am", "num_random_actions": 0}}, "num_random_actions"),
        ({"algorithm": {"name": "ddpg", "action_l2": -0.1}}, "action_l2"),
        ({"device": "gpu"}, "device must be a torch device"),
        ({"algorithm": {"name": "gofar", "gamma": "abc"}}, "gofar.gamma must lie in"),
        ({"algorithm": {"name": "wgcsl", "tau": "x"}}, "wgcsl.tau must lie in"),
        ({"algorithm": {"name": "gofar", "target_update_every": 0.5}}, "target_update_every"),
        ({"dataset": {"verify": "maybe"}}, "dataset.verify must be true or false"),
        ({"device": "cuda"} if not torch.cuda.is_available() else {"device": "bogus"}, "device"),
    ],
)
def test_bad_hyper_parameters_are_refused_with_their_key(override, message):
    with pytest.raises(ConfigError, match=message):
        resolve_config(override)


def test_batch_larger_than_the_dataset_is_refused(cache, tmp_path):
    with pytest.raises(ConfigError, match="exceeds the dataset"):
        Trainer(tiny(cache, tmp_path / "run", batch_size=501), log=lambda *_: None)


def test_resume_truncates_the_logger_csvs_back_to_the_checkpoint(cache, tmp_path):
    run = tmp_path / "run"
    cfg = tiny(cache, run, log={"every": 1, "backend": "csv"})
    t = Trainer(cfg, log=lambda *_: None)
    t.start()
    for _ in range(5):  # checkpoint at 3, logged up to 5, then "killed"
        t.record(t.stepper.update(t.stepper.sample(), t.update_count), 0.0)
    t.logger = None
    t._unlock()
    Trainer({**cfg, "resume": True}, log=lambda *_: None).run()
    steps = [
        int(line.split(",")[0])
        for line in (run / "logs" / "scalars" / "train" / "loss_value.csv").read_text().splitlines()
    ]
    assert steps == [1, 2, 3, 4, 5, 6]


def test_a_full_disk_is_one_clear_error_and_keeps_the_previous_checkpoint(
    cache, tmp_path, monkeypatch
):
    import errno

    run = tmp_path / "run"
    train(tiny(cache, run), log=lambda *_: None)
    before = (run / CHECKPOINT).read_bytes()
    trainer = Trainer({**tiny(cache, run), "resume": True, "updates": 9}, log=lambda *_: None)

    def no_space(obj, f, *args, **kwargs):
        with open(f, "wb") as out:
            out.write(b"partial")
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(torch, "save", no_space)
    with pytest.raises(RunError, match="disk full"):
        trainer.run()
    assert (run / CHECKPOINT).read_bytes() == before  # untouched
    assert not list((run / "checkpoints").glob(".*.partial-*"))  # no partial file left


@pytest.mark.parametrize("algorithm", available_algorithms())
def test_every_loss_refuses_an_empty_batch_or_a_missing_reward(cache, tmp_path, algorithm):
    """Was: NaN losses on an empty batch; ``'NoneType' object has no attribute 'device'``."""
    trainer = Trainer(tiny(cache, tmp_path / "run", algorithm), log=lambda *_: None)
    trainer.start()
    try:
        batch = trainer.stepper.sample()
        loss = trainer.algorithm.loss
        assert all(torch.isfinite(v).all() for k, v in loss(batch.clone()).items() if "loss" in k)
        with pytest.raises(ValueError, match="the batch is empty"):
            loss(batch[:0])
        reads_reward = ("next", "reward") in [
            k if isinstance(k, tuple) else (k,) for k in loss.in_keys
        ]
        key = ("next", "reward") if reads_reward else ("action",)  # GCSL reads no reward
        without = batch.clone()
        del without[key]
        with pytest.raises(KeyError, match=r"lacks .*" + ", ".join(f"'{k}'" for k in key)):
            loss(without)
    finally:
        trainer.close()
