"""The offline training loop behind ``recipes/train.py``: sample, relabel, update, evaluate, checkpoint.

A run directory holds everything about one (algorithm, task, dataset, seed):

* ``config.yaml``: the resolved configuration (every hyper-parameter);
* ``eval.csv``: one row per evaluation (``update, wall_time_s, episodes`` and
  the paper's three metrics with their std over episodes);
* ``final.json``: the final evaluation, dataset path / checksum and timing,
  written when the run finishes (its presence marks a finished run);
* ``checkpoints/last.pt``: networks, optimisers, RNG states, logger state;
* ``logs/``: the TorchRL logger's output (CSV by default).

Resuming (``resume=True``) loads ``checkpoints/last.pt`` and continues; the
result is identical to an uninterrupted run with the same seed because the
checkpoint holds every random state the loop consumes and evaluation runs on
a forked RNG (it never perturbs the training stream).

The run directory's own files (lock, ``config.yaml``, ``eval.csv``) are
handled in :mod:`~torchrl_gofar.training.run_dir`, checkpoints and the resume
checks in :mod:`~torchrl_gofar.training.checkpoints`; this module holds the
:class:`Trainer` (the loop, evaluation, logging) and :func:`train`.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import random
import time
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from torchrl_gofar._machine import machine_description
from torchrl_gofar.data import HindsightRelabel
from torchrl_gofar.envs.registry import get_task
from torchrl_gofar.evaluation import METRICS, evaluate
from torchrl_gofar.networks import normalizers_from_dataset
from torchrl_gofar.training.algorithms import OfflineAlgorithm, build_algorithm
from torchrl_gofar.training.checkpoints import (
    CHECKPOINT,
    _first_line,
    _rng_state,
    _set_rng_state,
    check_resumable,
    read_checkpoint,
    truncate_logger_csvs,
    write_checkpoint,
)
from torchrl_gofar.training.config import ConfigError, resolve_config
from torchrl_gofar.training.datasets import prepare_dataset
from torchrl_gofar.training.run_dir import (
    DIVERGED,
    EVAL_COLUMNS,
    RunDiverged,
    RunError,
    _atomic_write_text,
    _dump_yaml,
    append_eval_row,
    drop_leftovers,
    eval_csv,
    lock_run_dir,
    read_diverged,
    truncate_eval_csv,
    write_diverged,
)
from torchrl_gofar.training.run_dir import _load_yaml as _load_yaml  # re-export
from torchrl_gofar.training.update_step import UpdateStep

__all__ = ["EVAL_COLUMNS", "RunDiverged", "RunError", "Trainer", "train"]


def _int(value: Any) -> int:
    try:
        return int(value)
    except (TypeError, ValueError):
        return 0


def _check_logger_backend(backend: str) -> None:
    needs = {"tensorboard": "tensorboard", "wandb": "wandb"}.get(backend)
    if needs is not None:
        import importlib.util

        if importlib.util.find_spec(needs) is None:
            raise ConfigError(
                f"log.backend={backend} needs the {needs!r} package "
                f"(pip install {needs}, or pip install 'torchrl-gofar[loggers]'); "
                "log.backend=csv needs nothing."
            )


def _seed_everything(seed: int) -> None:
    torch.manual_seed(seed)
    np.random.seed(seed)  # noqa: NPY002
    random.seed(seed)


class Trainer:
    """One offline training run, from a resolved config.

    Most users call :func:`train`; the class exposes the pieces (``dataset``,
    ``algorithm``, ``replay_buffer``, :meth:`evaluate`, :meth:`save_checkpoint`)
    for scripts and benchmarks that need them.
    """

    def __init__(
        self,
        config: Mapping[str, Any] | None = None,
        *,
        log: Callable = print,
        build_stepper: bool = True,
        on_evaluation: Callable[[Trainer, dict[str, Any]], None] | None = None,
    ) -> None:
        self.cfg = resolve_config(config)
        if self.cfg["seeds"] is not None:
            raise ConfigError(
                "a Trainer is one run; train several seeds in one process with "
                "torchrl_gofar.training.train_stacked (recipes/train.py does for seeds=[...])."
            )
        #: how many runs share this process's update (train_stacked), for final.json
        self.stacked_with = 1
        self.log = log
        #: called as ``on_evaluation(trainer, row)`` after each evaluation during training
        #: (``row``: the ``eval.csv`` row), once that update's checkpoint, if due, is written;
        #: e.g. to report to a hyper-parameter search (torchrl_gofar.tune.sweep)
        self.on_evaluation = on_evaluation
        cfg = self.cfg
        self.run_dir = Path(cfg["run_dir"])
        _check_logger_backend(cfg["log"]["backend"])
        check_resumable(cfg, self.run_dir)
        if cfg["num_threads"] is not None:
            torch.set_num_threads(cfg["num_threads"])
        self.device = torch.device(cfg["device"])
        self.task = get_task(cfg["task"]["name"])
        # NaN / inf are refused by EpisodicDataset.load (every path of prepare_dataset)
        self.dataset = prepare_dataset(cfg, log=log)
        if cfg["batch_size"] > self.dataset.num_transitions:
            raise ConfigError(
                f"batch_size={cfg['batch_size']} exceeds the dataset's "
                f"{self.dataset.num_transitions} transitions."
            )
        _seed_everything(cfg["seed"])
        # GoFAR's public-code profile normalises goals with desired-goal statistics
        goal_stats = cfg["algorithm"].get("goal_statistics", "all")
        norms = normalizers_from_dataset(self.dataset, goals=goal_stats)
        # "running": the public HER / GoFAR code's normaliser, statistics from the
        # sampled, relabelled batches (from none); "dataset": fixed dataset statistics
        self._running_normalizers = None
        if cfg["algorithm"].get("normalizer", "dataset") == "running":
            norms = tuple(type(n)(n.dim, clip=n.clip, eps=n.eps) for n in norms)
            self._running_normalizers = dict(
                zip(("observation", "desired_goal"), norms, strict=True)
            )
        self.algorithm: OfflineAlgorithm = build_algorithm(
            cfg["algorithm"]["name"], self.task, norms, cfg["algorithm"]
        ).to(self.device)
        self.algorithm.set_lr_schedule(cfg["lr_schedule"], cfg["updates"])
        relabel = HindsightRelabel.from_dataset(
            self.dataset, device=self.device, **self.algorithm.relabel
        )
        self.relabel = relabel
        self.replay_buffer = self.dataset.to_replay_buffer(
            cfg["batch_size"], transforms=[relabel], device=self.device, packed=True
        )
        self.stepper = self._make_stepper() if build_stepper else None
        self.update_count = 0
        self.wall_time = 0.0
        self._checkpoint_update: int | None = None  # the update of the last checkpoint written
        self.logger = None
        self._logger_state = None
        self.eval_rows: list[dict[str, Any]] = []

    def _make_stepper(self) -> UpdateStep:
        """The training step: the method's TorchRL losses on the relabelling replay buffer."""
        cfg = self.cfg
        return UpdateStep.from_algorithm(
            self.algorithm,
            self.replay_buffer,
            precision=cfg["precision"],
            compile=cfg["compile"],
            running_normalizers=self._running_normalizers,
            loss_bound=cfg["divergence_bound"],
        )

    # ------------------------------------------------------------------ logging
    def _open_logger(self) -> None:
        backend = self.cfg["log"]["backend"]
        if backend == "none":
            return
        from torchrl.record.loggers import get_logger

        kwargs = {}
        if backend == "wandb":
            kwargs["wandb_kwargs"] = {"project": self.cfg["log"]["project"], "config": self.cfg}
        self.logger = get_logger(
            backend,
            logger_name=str(self.run_dir),
            experiment_name="logs",
            state_dict=self._logger_state,
            **kwargs,
        )

    # ------------------------------------------------------------------ checkpoints
    def save_checkpoint(self) -> Path:
        """Write ``checkpoints/last.pt``: networks, optimisers, RNG states, logger state."""
        self._check_weights()
        path = self.run_dir / CHECKPOINT
        state = {
            "update": self.update_count,
            "wall_time_s": self.wall_time,
            "algorithm": self.algorithm.training_state(),
            "rng": self._rng_state(),
            "eval_rows": len(self.eval_rows),
            "config": self.cfg,
        }
        if self.logger is not None and hasattr(self.logger, "state_dict"):
            try:
                state["logger"] = self.logger.state_dict()
            except NotImplementedError:
                pass
        write_checkpoint(path, state)
        self._checkpoint_update = self.update_count
        return path

    def load_checkpoint(self) -> bool:
        """Continue from ``checkpoints/last.pt`` if there is one; whether there was."""
        path = self.run_dir / CHECKPOINT
        if path.is_symlink() and not path.exists():  # a link to nothing: not "no checkpoint"
            raise RunError(
                f"{path} is a symbolic link to {os.readlink(path)!r}, which does not exist (an "
                "unmounted disk?); the run would start over from update 0. Restore the target, "
                "or delete the link to start over."
            )
        if not path.exists():
            return False
        state = read_checkpoint(path, self.device)
        try:
            self.algorithm.load_training_state(state["algorithm"])
            _set_rng_state(state["rng"])
            self.update_count = int(state["update"])
            self.wall_time = float(state["wall_time_s"])
            self._checkpoint_update = self.update_count
        except (KeyError, TypeError, ValueError, RuntimeError) as err:
            raise RunError(
                f"{path} is not a checkpoint of this run ({type(err).__name__}: "
                f"{_first_line(err)}); was the config changed? Delete it to start over."
            ) from None
        self._logger_state = state.get("logger")
        rows = truncate_eval_csv(eval_csv(self.run_dir), int(state["eval_rows"]))
        if rows is not None:
            self.eval_rows = rows
        truncate_logger_csvs(self.run_dir, self.update_count)
        return True

    def _rng_state(self) -> dict[str, Any]:
        return _rng_state()

    # ------------------------------------------------------------------ evaluation
    def evaluate(self, episodes: int) -> dict[str, float]:
        self._check_weights()
        e = self.cfg["eval"]
        # a forked RNG: evaluating never changes what training samples next
        with torch.random.fork_rng(devices=[]), torch.no_grad():
            result = evaluate(
                self.algorithm.policy,
                self.task.name,
                episodes=episodes,
                seed=e["seed"],
                gamma=self.cfg["algorithm"]["gamma"],
                num_envs=e["num_envs"],
                device=self.device,
                # the final evaluation (100 episodes) takes minutes: show it
                progress=self.cfg["progress"] and episodes >= 50,
            )
        summary = result.summary()
        row = {"update": self.update_count, "wall_time_s": round(self.wall_time, 3)}
        row["episodes"] = episodes
        for m in METRICS:
            row[m], row[f"{m}_std"] = summary[m], summary[f"{m}_std"]
        return row

    def _append_eval(self, row: Mapping[str, Any]) -> None:
        self.eval_rows.append(dict(row))
        append_eval_row(eval_csv(self.run_dir), row)

    def _log_scalars(self, prefix: str, values: Mapping[str, float]) -> None:
        if self.logger is None:
            return
        for k, v in values.items():
            self.logger.log_scalar(f"{prefix}/{k}", float(v), step=self.update_count)

    # ------------------------------------------------------------------ loop
    def run(self) -> dict[str, Any]:
        final = self.start()
        if final is not None:
            return final
        return self.run_started()

    def run_started(self) -> dict[str, Any]:
        """The loop and the final evaluation, after :meth:`start`."""
        try:
            if self.stepper is None:
                self.stepper = self._make_stepper()
            try:
                while self.update_count < self.cfg["updates"]:
                    t0 = time.perf_counter()
                    stats = self.stepper(self.update_count)
                    self.record(stats, time.perf_counter() - t0)
            finally:
                self.close()
            return self.finish()
        except BaseException:
            self._unlock()  # a failed run frees its directory at once, not at exit
            raise

    # The loop's pieces, also driven by train_stacked for K members in one process.
    def start(self) -> dict[str, Any] | None:
        """Resume if asked, write config.yaml, open the logger; ``final.json`` if already done."""
        cfg = self.cfg
        final_path = self.run_dir / "final.json"
        diverged = read_diverged(self.run_dir) if cfg["resume"] else None
        # a run asked to stop before the update it diverged at may still finish
        if diverged is not None and _int(diverged.get("update")) <= cfg["updates"]:
            raise RunDiverged(
                f"{self.run_dir} diverged at update {diverged.get('update')} "
                f"({diverged.get('reason')}; {DIVERGED}); resuming would replay the same "
                "batches into the same divergence. To train it again, delete the run "
                "directory (or choose another run_dir), with a config that should not diverge.",
                diverged,
            )
        resumed = cfg["resume"] and self.load_checkpoint()
        if resumed and final_path.exists():
            final = json.loads(final_path.read_text())
            if final["updates"] == cfg["updates"]:
                self.log(f"{self.run_dir} already finished ({cfg['updates']} updates).")
                return final
            final_path.unlink()  # extending a finished run
        if self.update_count > cfg["updates"]:
            raise RunError(
                f"the checkpoint in {self.run_dir} is at update {self.update_count}, past "
                f"updates={cfg['updates']}."
            )
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self._lock_handle = lock_run_dir(self.run_dir)  # released at exit (or by finish)
        (self.run_dir / DIVERGED).unlink(missing_ok=True)  # a fresh start or an extension
        if not resumed:
            if drop_leftovers(self.run_dir):
                self.log(f"{self.run_dir}: no checkpoint to resume from; starting over")
            self.eval_rows = []
        _dump_yaml(cfg, self.run_dir / "config.yaml")
        self._open_logger()
        if resumed:
            self.log(f"resumed {self.run_dir} at update {self.update_count}")
        self._last_eval: dict[str, Any] | None = None
        self._bar = tqdm(
            total=cfg["updates"],
            initial=self.update_count,
            disable=not cfg["progress"],
            desc=f"{cfg['algorithm']['name']} {self.task.name} seed {cfg['seed']}",
            unit="upd",
            dynamic_ncols=True,
        )
        self._window = (time.perf_counter(), 0)
        return None

    def _unlock(self) -> None:
        handle = getattr(self, "_lock_handle", None)
        if handle is not None:
            handle.close()
            self._lock_handle = None

    def reads_weights_after(self, update: int) -> bool:
        """Whether :meth:`record` of ``update`` evaluates or checkpoints (reads the weights)."""
        cfg = self.cfg
        every = (cfg["eval"]["every"], cfg["checkpoint"]["every"])
        return update < cfg["updates"] and any(update % e == 0 for e in every)

    def record(self, stats: Mapping[str, torch.Tensor], seconds: float) -> None:
        """Count one update that took ``seconds``; log, evaluate and checkpoint on schedule."""
        cfg = self.cfg
        e, ckpt_every, log_every = cfg["eval"], cfg["checkpoint"]["every"], cfg["log"]["every"]
        self.update_count += 1
        self.wall_time += seconds
        start, updates = self._window
        self._window = (start, updates + 1)
        self._bar.update(1)
        k = self.update_count
        if k % log_every == 0:
            elapsed = time.perf_counter() - start
            values = {key: float(v) for key, v in stats.items()}  # one sync per window
            self._check_losses(values)
            values["updates_per_s"] = (updates + 1) / max(elapsed, 1e-9)
            self._log_scalars("train", values)
            self._window = (time.perf_counter(), 0)
            if self._last_eval is None:
                self._bar.set_postfix(loss=_short(values))
        if k % e["every"] == 0 and k < cfg["updates"]:
            self._last_eval = self.evaluate(e["episodes"])
            self._append_eval(self._last_eval)
            self._log_scalars("eval", {m: self._last_eval[m] for m in METRICS})
            self._bar.set_postfix(success=f"{self._last_eval['success_rate']:.2f}")
        if k % ckpt_every == 0 and k < cfg["updates"]:
            self.save_checkpoint()
        if self.on_evaluation is not None and k % e["every"] == 0 and k < cfg["updates"]:
            self.on_evaluation(self, self._last_eval)

    def _check_losses(self, values: Mapping[str, float]) -> None:
        bound = self.cfg["divergence_bound"]
        bad = {
            k: v
            for k, v in values.items()
            if "loss" in k and not (math.isfinite(v) and (bound is None or abs(v) <= bound))
        }
        if bad:
            what = "non-finite" if bound is None else f"non-finite or beyond +-{bound:g}"
            self._diverged(f"{what} loss {bad}", bad)
        self._check_step_health()

    def _check_step_health(self) -> None:
        """The losses of *every* update so far (watched on the device by the step)."""
        problem = self.stepper.health() if self.stepper is not None else None
        if problem is not None:
            self._diverged(problem, {})

    def _check_weights(self) -> None:
        """Raise before a diverged network is evaluated, checkpointed or reported.

        Every update's losses (the step's device-side record) and every parameter:
        non-finite, or beyond ``divergence_bound``; every optimiser moment: non-finite
        (Adam's second moment is a squared gradient: a bound on it would say little).
        """
        self._check_step_health()
        bound = self.cfg["divergence_bound"]
        named = [(f"parameter {n}", p, bound) for n, p in self.algorithm.named_parameters()]
        for opt_name, opt in (
            ("optimizer", self.algorithm.optimizer),
            ("discriminator optimizer", self.algorithm.discriminator_optimizer),
        ):
            if opt is None:
                continue
            for i, state in enumerate(opt.state.values()):
                named += [
                    (f"{opt_name} {k} #{i}", v, None)
                    for k, v in state.items()
                    if isinstance(v, torch.Tensor) and v.is_floating_point() and v.ndim
                ]
        if not named:
            return
        # every check on the device, then one host read (not one device sync per tensor)
        checks = []
        for _, value, limit in named:
            value = value.detach()
            ok = torch.isfinite(value).all()
            if limit is not None:
                ok = ok & (value.abs().max() <= limit)
            checks.append(ok)
        for (name, _, limit), ok in zip(named, torch.stack(checks).tolist(), strict=True):
            if not ok:
                what = "not finite" if limit is None else f"not finite or beyond +-{limit:g}"
                self._diverged(f"{name} is {what}", {})

    def _diverged(self, reason: str, losses: Mapping[str, float]) -> None:
        """Write ``diverged.json`` and raise :class:`RunDiverged`; the last checkpoint stays."""
        record = {
            "task": self.task.name,
            "algorithm": self.cfg["algorithm"]["name"],
            "seed": self.cfg["seed"],
            "update": self.update_count,
            "target_updates": self.cfg["updates"],
            "reason": reason,
            "losses": dict(losses),
            # the update of the last good checkpoint (None: no checkpoint yet)
            "checkpoint_update": self._checkpoint_update,
            "wall_time_s": self.wall_time,
        }
        write_diverged(self.run_dir, record)
        raise RunDiverged(
            f"{self.run_dir}: {reason} at update {self.update_count}; the run stops here so "
            f"that no checkpoint or final.json holds NaN weights ({DIVERGED} records it; the "
            "last good checkpoint is kept). Lower the learning rates or check the data, and "
            "train it again in a new run directory.",
            record,
        )

    def close(self) -> None:
        self._bar.close()

    def finish(self) -> dict[str, Any]:
        """The final evaluation and ``final.json``."""
        cfg, e = self.cfg, self.cfg["eval"]
        final_path = self.run_dir / "final.json"
        last = self.eval_rows[-1] if self.eval_rows else None
        if last and last["update"] == self.update_count and last["episodes"] == e["final_episodes"]:
            final_eval = last  # finished before an interruption; do not evaluate twice
        else:
            final_eval = self.evaluate(e["final_episodes"])
            self._append_eval(final_eval)
            self._log_scalars("eval", {m: final_eval[m] for m in METRICS})
            self.save_checkpoint()
        final = {
            "task": self.task.name,
            "algorithm": cfg["algorithm"]["name"],
            "seed": cfg["seed"],
            "updates": self.update_count,
            "episodes": final_eval["episodes"],
            "wall_time_s": round(self.wall_time, 3),
            "dataset": {
                "path": str(self.dataset.path) if self.dataset.path else None,
                "sha256": self.dataset.checksum,
                "transitions": self.dataset.num_transitions,
                "episodes": self.dataset.num_episodes,
            },
            "metrics": {k: final_eval[k] for k in EVAL_COLUMNS[3:]},
            "machine": {
                **machine_description(),
                "torch_threads": torch.get_num_threads(),
                "torch": torch.__version__,
                "device": str(self.device),
            },
        }
        if self.stacked_with > 1:
            final["stacked_members"] = self.stacked_with
        _atomic_write_text(final_path, json.dumps(final, indent=2) + "\n")
        self._unlock()
        return final


def _short(values: Mapping[str, float]) -> str:
    losses = [v for k, v in values.items() if k.startswith("loss_")]
    return f"{sum(losses):.3g}" if losses else ""


def train(
    config: Mapping[str, Any] | None = None,
    *,
    log: Callable = print,
    on_evaluation: Callable[[Trainer, dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Train one run (see :mod:`torchrl_gofar.training.trainer`); returns ``final.json``'s content.

    Args:
        config: overrides of :data:`~torchrl_gofar.training.DEFAULT_CONFIG`
            (nested mapping); e.g. ``{"algorithm": {"name": "wgcsl"},
            "task": {"name": "FetchPush"}, "dataset": {"path": "datasets/FetchPush-mix-1M"}}``.
        log: where progress messages go.
        on_evaluation: called after each evaluation during training (see
            :attr:`Trainer.on_evaluation`); the final one is the returned ``final.json``.
    """
    return Trainer(config, log=log, on_evaluation=on_evaluation).run()


@contextlib.contextmanager
def load_trained(run_dir: str | Path) -> Iterator[Trainer]:
    """The :class:`Trainer` of a run in ``run_dir`` with its last checkpoint's weights.

    For diagnostics of trained runs (``benchmarks/critic_optimism.py``,
    ``policy_actions.py``, ...): the run's ``config.yaml`` rebuilds its dataset,
    task and networks, eager and in fp32 (one seed: a stacked run's per-seed
    directory loads as a single run), and ``checkpoints/last.pt`` fills them in;
    ``update_count`` is the checkpoint's. Nothing is written into ``run_dir``:
    the trainer works in a temporary directory, removed on exit.

    Raises:
        FileNotFoundError: ``run_dir`` has no ``config.yaml`` or no checkpoint.
    """
    import tempfile

    run_dir = Path(run_dir)
    config, checkpoint = run_dir / "config.yaml", run_dir / CHECKPOINT
    for path in (config, checkpoint):
        if not path.is_file():
            raise FileNotFoundError(
                f"{run_dir} has no {path.relative_to(run_dir)}: not a trained run"
            )
    cfg = _load_yaml(config)
    with tempfile.TemporaryDirectory() as tmp:
        cfg.update(run_dir=tmp, resume=False, progress=False, compile=False, seeds=None)
        cfg.update(precision="fp32", log={"backend": "none", "every": 100})
        trainer = Trainer(cfg, log=lambda *_: None)
        # the checkpoint reader's checks (damaged file, code objects), on the trainer's device
        state = read_checkpoint(checkpoint, trainer.device)
        trainer.algorithm.load_training_state(state["algorithm"])
        trainer.update_count = int(state["update"])
        yield trainer
