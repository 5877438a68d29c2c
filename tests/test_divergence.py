"""A run that diverges (non-finite loss or weight) is a result, not a crash to retry.

It stops without a NaN checkpoint or ``final.json`` and writes ``diverged.json``;
resuming it reports the divergence instead of replaying the same batches into it;
in a stack of seeds it leaves the stack and the other members finish with the
weights they would have had alone; sweeps skip it; reports list it and count it
beside its cell.
"""

from __future__ import annotations

import json
import pickle
import sys
from pathlib import Path

import pytest
import torch

from torchrl_gofar.reports.report import build_report
from torchrl_gofar.reports.run_summaries import export_run_summaries
from torchrl_gofar.training import RunDiverged, train, train_stacked
from torchrl_gofar.training import stacked as stacked_module
from torchrl_gofar.training.trainer import CHECKPOINT

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "recipes"))
import sweep  # noqa: E402


def _config(cache: Path, run_dir: Path, updates: int = 20, **algo) -> dict:
    return {
        "algorithm": {"name": "gofar", "hidden": [32, 32], **algo},
        "updates": updates,
        "batch_size": 32,
        "num_threads": 1,
        "dataset": {"transitions": 500, "cache_dir": str(cache)},
        "eval": {"every": 10, "episodes": 2, "final_episodes": 2, "num_envs": 1},
        "checkpoint": {"every": 5},
        "log": {"every": 2, "backend": "none"},
        "run_dir": str(run_dir),
        "progress": False,
    }


def _quiet(*_):
    pass


def test_a_diverged_run_records_it_and_is_not_replayed(cache, tmp_path):
    run = tmp_path / "run"
    cfg = _config(cache, run)
    cfg["algorithm"].update(lr_actor=1e30, lr_critic=1e30)  # overflows in a few updates
    with pytest.raises(RunDiverged) as caught:
        train(cfg, log=_quiet)
    record = json.loads((run / "diverged.json").read_text())
    assert record == caught.value.record | {"losses": record["losses"]}  # nan as "nan" in JSON
    copy = pickle.loads(pickle.dumps(caught.value))  # it crosses processes (Ray, sweeps)
    assert str(copy) == str(caught.value) and copy.record.keys() == record.keys()
    assert record["target_updates"] == 20 and 0 < record["update"] <= 20
    assert record["reason"].startswith(("non-finite", "parameter", "loss"))
    assert not (run / "final.json").exists() and not (run / CHECKPOINT).exists()
    # resuming reports the divergence (the same batches would diverge again): no training
    before = {p.name: p.stat().st_mtime_ns for p in run.iterdir() if p.is_file()}
    with pytest.raises(RunDiverged, match="diverged at update"):
        train({**cfg, "resume": True}, log=_quiet)
    with pytest.raises(RunDiverged, match="diverged at update"):  # resume=false: the same
        train(cfg, log=_quiet)
    assert before == {p.name: p.stat().st_mtime_ns for p in run.iterdir() if p.is_file()}


def test_a_run_that_diverges_after_a_checkpoint_keeps_it_and_may_stop_before(cache, tmp_path):
    from torchrl_gofar.training import Trainer

    run = tmp_path / "run"
    cfg = _config(cache, run)
    t = Trainer(cfg, log=_quiet)
    t.start()
    with pytest.raises(RunDiverged):
        while True:
            if t.update_count == 7:
                with torch.no_grad():
                    next(t.algorithm.parameters()).fill_(float("nan"))
            t.record(t.stepper(t.update_count), 0.0)
    t.close()
    t._unlock()
    record = json.loads((run / "diverged.json").read_text())
    assert (record["update"], record["checkpoint_update"]) == (8, 5)
    state = torch.load(run / CHECKPOINT, weights_only=True)
    assert state["update"] == 5  # the last good checkpoint, finite
    assert all(v.isfinite().all() for v in state["algorithm"]["modules"].values())
    # asked to stop before the update it diverged at, it finishes from that checkpoint
    short = {**cfg, "updates": 5, "resume": True}
    assert train(short, log=_quiet)["updates"] == 5
    assert not (run / "diverged.json").exists()


def _poison_member(monkeypatch, member: int, at_update: int) -> None:
    """Make the stacked member with seed ``member`` turn its weights NaN at ``at_update``."""

    class PoisonedTrainer(stacked_module.Trainer):
        def __init__(self, config, **kwargs):
            super().__init__(config, **kwargs)
            if self.cfg["seed"] != member:
                return
            step, algorithm = self.stepper, self.algorithm
            update = step.update

            def poisoned(batch, k: int):
                if k == at_update:
                    with torch.no_grad():
                        for p in algorithm.parameters():
                            if p.is_floating_point():
                                p.fill_(float("nan"))
                return update(batch, k)

            step.update = poisoned

    monkeypatch.setattr(stacked_module, "Trainer", PoisonedTrainer)


def test_a_diverging_member_leaves_the_stack_and_the_others_finish_as_alone(
    cache, tmp_path, monkeypatch
):
    torch.set_num_threads(1)
    cfg = _config(cache, tmp_path / "stk" / "seed0")
    alone = {
        s: train({**cfg, "seed": s, "run_dir": str(tmp_path / "sep" / f"seed{s}")}, log=_quiet)
        for s in (0, 2)
    }
    _poison_member(monkeypatch, member=1, at_update=7)
    lines = []
    with pytest.raises(RunDiverged, match="1 of 3 stacked runs diverged") as caught:
        train_stacked(cfg, [0, 1, 2], log=lambda *a: lines.append(" ".join(map(str, a))))
    assert any("2 stacked member(s) go on" in line for line in lines)
    finals = caught.value.finals
    assert finals[1] is None and [finals[i]["seed"] for i in (0, 2)] == [0, 2]
    record = json.loads((tmp_path / "stk" / "seed1" / "diverged.json").read_text())
    assert record["seed"] == 1 and record["update"] == 8  # caught at the first log after 7
    assert record["checkpoint_update"] == 5
    assert not (tmp_path / "stk" / "seed1" / "final.json").exists()
    for s in (0, 2):
        sep = torch.load(tmp_path / "sep" / f"seed{s}" / CHECKPOINT, weights_only=True)
        stk = torch.load(tmp_path / "stk" / f"seed{s}" / CHECKPOINT, weights_only=True)
        for name, w in sep["algorithm"]["modules"].items():
            # lockstep members compute exactly what a separate run computes
            torch.testing.assert_close(stk["algorithm"]["modules"][name], w, rtol=0, atol=0)
        assert finals[s]["updates"] == alone[s]["updates"] == 20
    # run again: the finished members are done, the diverged one is reported, none trains
    with pytest.raises(RunDiverged, match="1 of 3"):
        train_stacked({**cfg, "resume": True}, [0, 1, 2], log=_quiet)


def _fake_run(
    root: Path, seed: int, *, success: float | None, diverged_at: int | None = None, algo="wgcsl"
):
    run = root / "FetchPush" / algo / f"seed{seed}"
    run.mkdir(parents=True)
    (run / "config.yaml").write_text(
        f"algorithm: {{name: {algo}}}\ntask: {{name: FetchPush}}\nseed: {seed}\nupdates: 100\n"
    )
    metrics = {"success_rate": success, "final_distance": 0.1, "discounted_return": 1.0}
    if success is not None:
        final = {"updates": 100, "metrics": {**metrics, **{f"{k}_std": 0 for k in metrics}}}
        (run / "final.json").write_text(json.dumps(final))
    if diverged_at is not None:
        record = {"seed": seed, "update": diverged_at, "target_updates": 100, "reason": "x"}
        (run / "diverged.json").write_text(json.dumps(record))
    return run


def test_reports_and_sweeps_treat_a_diverged_run_as_a_result(tmp_path):
    root = tmp_path / "runs"
    for seed, success in ((0, 0.5), (1, 0.7)):
        _fake_run(root, seed, success=success)
    bad = _fake_run(root, 2, success=None, diverged_at=40)
    result = build_report(root, tmp_path / "report", plots=False, quiet=True)
    cell = result.summary.cells[("FetchPush", "wgcsl")]["success_rate"]
    assert cell.n == 2 and cell.mean == pytest.approx(0.6)  # the diverged seed is left out
    assert result.summary.diverged == {("FetchPush", "wgcsl"): 1}
    assert "0.60 ± 0.14 (2) +1 diverged" in result.markdown
    assert "(2 finished, 0 unfinished, 1 diverged)" in result.markdown
    assert any("diverged" in w and "update 40/100" in w for w in result.warnings)
    assert not any("unfinished run" in w for w in result.warnings)
    # a method whose every run diverged keeps its column, with the count in place of a cell
    all_bad = tmp_path / "all_bad"
    for seed in (0, 1):
        _fake_run(all_bad, seed, success=None, diverged_at=10 + seed)
    _fake_run(all_bad, 0, success=0.5, algo="gcsl")
    lost = build_report(all_bad, tmp_path / "r2", plots=False, quiet=True)
    assert "wgcsl" in lost.summary.algorithms
    assert "| FetchPush | " in lost.markdown and "— +2 diverged" in lost.markdown
    # the sweep counts it as done (not retried) for the same or a larger budget only
    assert sweep.done(bad, ["updates=100"]) and not sweep.finished(bad, ["updates=100"])
    assert not sweep.done(bad, ["updates=30"])  # would stop before the divergence
    # its record travels with the committed summaries
    written = export_run_summaries(root, tmp_path / "summaries", finished_only=True)
    assert tmp_path / "summaries" / "FetchPush" / "wgcsl" / "seed2" / "diverged.json" in written


def test_a_diverged_ray_trial_is_a_result_not_an_error(tmp_path):
    from types import SimpleNamespace

    from torchrl_gofar.tune.results import trial_rows

    def result(name, error):
        config = {"task": "FetchPush", "algorithm": "gofar", "seeds": [0]}
        path = str(tmp_path / name)
        return SimpleNamespace(config=config, metrics={}, error=error, path=path)

    diverged = RuntimeError(
        "ray.exceptions.RayTaskError(RunDiverged): ... RunDiverged: runs/x: non-finite loss"
    )
    rows, errors = trial_rows(
        [result("a", diverged), result("b", RuntimeError("Killed"))],
        [],
        budget=10,
        storage=str(tmp_path),
        uri=False,
        per_trial=False,
    )
    assert [r["status"] for r in rows] == ["diverged", "error"]
    assert errors == [("b", "Killed")]


@pytest.mark.parametrize("algorithm", ["gcsl", "gofar"])
def test_a_run_diverging_without_nan_is_stopped_even_between_log_windows(
    cache, tmp_path, algorithm
):
    """Every learning rate 1e6: GCSL's weights grew to 6e6 with finite losses and GoFAR ran
    to the end (log and eval windows longer than the run); both trained to return 0.00 and
    wrote final.json. The losses of every update and the parameters are now bounded."""
    cfg = _config(cache, tmp_path / "run", updates=12, **{"lr_actor": 1e6})
    cfg["algorithm"]["name"] = algorithm
    if algorithm == "gofar":
        cfg["algorithm"].update(lr_critic=1e6, lr_discriminator=1e6)
    cfg.update(log={"every": 1000, "backend": "none"}, eval={**cfg["eval"], "every": 1000})
    cfg["checkpoint"] = {"every": 1000}
    with pytest.raises(RunDiverged, match=r"beyond \+-1e\+06") as caught:
        train(cfg, log=_quiet)
    record = json.loads((tmp_path / "run" / "diverged.json").read_text())
    assert record["update"] <= 12 and caught.value.record["reason"] == record["reason"]
    assert not (tmp_path / "run" / "final.json").exists()
    assert not (tmp_path / "run" / CHECKPOINT).exists()


def test_the_step_records_the_first_bad_update_without_a_host_sync(cache, tmp_path):
    from torchrl_gofar.training import Trainer

    t = Trainer(_config(cache, tmp_path / "run"), log=_quiet)
    step = t.stepper
    step.loss_bound = 10.0
    for k in range(3):
        step(k)
    assert step.health() is None or "at update" in step.health()
    step.reset_health()
    step.loss_bound = 1e-9  # every loss is "beyond" it from now on
    step(3)
    step(4)
    problem = step.health()
    assert (
        problem is not None and problem.endswith("(first at update 3)") and "loss_value" in problem
    )
