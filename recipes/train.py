"""Train one offline goal-conditioned RL run: algorithm x task x dataset x seed.

    python recipes/train.py                                  # GoFAR on FetchReach, self-collected data
    python recipes/train.py algorithm=wgcsl task=FetchPush dataset.path=datasets/FetchPush-mix-1M seed=1
    python recipes/train.py run_dir=runs/my_run resume=true  # continue from the last checkpoint
    python recipes/train.py task=FetchPush seeds=[0,1,2,3]   # 4 seeds stacked in one process
    python recipes/train.py --multirun algorithm=gofar,gcsl seed=0,1,2   # Hydra multirun (sequential)
    python recipes/train.py --cfg job                        # print the resolved Hydra config

Configs: ``torchrl_gofar/configs/`` (``config.yaml`` + ``algorithm/*.yaml`` +
``task/*.yaml``, shipped with the package: the library reads its defaults from
the same files), each default with its source (paper table 3 / G.1-G.3, or
the public code). The run directory (``run_dir``, default
``runs/<task>/<algorithm>/seed<seed>``) receives ``config.yaml``, ``eval.csv``,
``final.json``, ``checkpoints/last.pt`` and the TorchRL logger's files; see
``docs/recipes.md``. For many runs in parallel use ``recipes/sweep.py``; for
tables and plots ``recipes/report.py``.

Order of work, so that a mistake costs little and a live run is never touched:
the composed config is checked against ``torchrl_gofar/training/schema.py``
first (torch is not imported yet: a bad value is one line within a second or
two); then the training modules are imported and the whole config is resolved;
then the run directory's lock is taken, and only its holder writes there. Hydra
itself writes nothing into ``run_dir``: its ``.hydra/`` copy of the config and
``train.log`` are written by this script once the run holds the lock and its
config has been accepted for the directory.
"""

from __future__ import annotations

import logging
import shutil
import sys
from pathlib import Path
from typing import Any

import hydra
from omegaconf import DictConfig, OmegaConf

from torchrl_gofar.training.schema import ConfigError, check_recipe_config

#: what this script may leave in a run directory it created for a run that then failed
_OWN_FILES = {".lock", ".hydra", "train.log"}


def format_final(final: dict) -> str:
    from torchrl_gofar.training import display_name  # loaded by now: training has run

    m = final["metrics"]
    lines = [
        f"{display_name(final['algorithm'])} on {final['task']} (seed {final['seed']}, "
        f"{final['updates']} updates, {final['wall_time_s']:.0f} s of training, "
        f"{final['episodes']} evaluation episodes):",
        f"  success rate       {m['success_rate']:.3f} ± {m['success_rate_std']:.3f}",
        f"  final distance     {m['final_distance']:.4f} ± {m['final_distance_std']:.4f}",
        f"  discounted return  {m['discounted_return']:.2f} ± {m['discounted_return_std']:.2f}",
    ]
    return "\n".join(lines)


def _hydra_files(cfg: DictConfig) -> dict[str, str]:
    """Hydra's ``.hydra/`` files (``config.yaml``, ``hydra.yaml``, ``overrides.yaml``) as text;
    none when the config was composed outside ``@hydra.main`` (tests, Python callers)."""
    from hydra.core.hydra_config import HydraConfig

    if not HydraConfig.initialized():
        return {}
    hydra_cfg = HydraConfig.get()
    return {
        "config.yaml": OmegaConf.to_yaml(cfg),
        "hydra.yaml": OmegaConf.to_yaml(OmegaConf.create({"hydra": hydra_cfg})),
        "overrides.yaml": OmegaConf.to_yaml(hydra_cfg.overrides.task),
    }


class _RunFiles:
    """What the recipe writes into a run directory, called once the run holds its lock."""

    def __init__(self, files: dict[str, str], log_to: Path) -> None:
        self.files, self.log_to = files, log_to
        self.handler: logging.Handler | None = None

    def __call__(self, run_dir: Path) -> None:
        from torchrl_gofar.training.run_dir import write_run_file

        for name, text in self.files.items():
            write_run_file(run_dir, f".hydra/{name}", text)
        if self.files and run_dir == self.log_to and self.handler is None:
            # Hydra's job log, in the run directory as before, opened by the lock holder
            self.handler = logging.FileHandler(run_dir / "train.log")
            fmt = "[%(asctime)s][%(name)s][%(levelname)s] - %(message)s"
            self.handler.setFormatter(logging.Formatter(fmt))
            logging.getLogger().addHandler(self.handler)

    def close(self) -> None:
        if self.handler is not None:
            logging.getLogger().removeHandler(self.handler)
            self.handler.close()


def _member_dirs(config: dict[str, Any]) -> list[Path]:
    from torchrl_gofar.training.stacked import member_run_dirs

    run_dir, seeds = str(config["run_dir"]), config.get("seeds")
    dirs = member_run_dirs(run_dir, config["seed"], list(seeds)) if seeds else [run_dir]
    return [Path(d) for d in dirs]


def _forget_created(created: list[Path]) -> None:
    # a run that failed before writing anything leaves no directory behind (nor the parents
    # this script created for it)
    for d in created:
        if d.is_dir() and {p.name for p in d.iterdir()} <= _OWN_FILES:
            shutil.rmtree(d, ignore_errors=True)
    for d in sorted(created, key=lambda p: len(p.parts), reverse=True):
        if d.is_dir() and not any(d.iterdir()):
            d.rmdir()


def _train(config: dict[str, Any], files: dict[str, str]) -> list[dict]:
    """Check the whole config, lock the run directories, then train.

    The training modules are imported here, after the light config check: a bad
    value never waits for torch, TorchRL and the simulators.
    """
    from torchrl_gofar.data import DatasetError
    from torchrl_gofar.training import RunError, resolve_config, train, train_stacked
    from torchrl_gofar.training.run_dir import hold_run_dir, release_run_dir

    dirs: list[Path] = []
    created: list[Path] = []
    writer: _RunFiles | None = None
    try:
        resolve_config(config)  # the rest of the checks (device, divergence, task) first
        dirs = _member_dirs(config)
        created = [p for d in dirs for p in (d, *d.parents) if not p.exists()]
        writer = _RunFiles(files, dirs[0])
        for d in dirs:
            try:
                d.mkdir(parents=True, exist_ok=True)
            except OSError as err:
                raise RunError(f"cannot create run_dir {str(d)!r} ({err.strerror}).") from None
            hold_run_dir(d, on_claim=writer)  # refused here if another process trains it
        if config.get("seeds"):
            return train_stacked(config)  # one run directory per seed
        return [train(config)]
    except (ConfigError, RunError, DatasetError, FileNotFoundError) as err:
        # a config / data problem, not a bug: one clear line, no traceback
        release_run_dir(dirs)
        _forget_created(created)
        sys.exit(f"error: {err}")
    finally:
        release_run_dir(dirs)
        if writer is not None:
            writer.close()


@hydra.main(config_path="pkg://torchrl_gofar.configs", config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> dict:
    config = OmegaConf.to_container(cfg, resolve=True)
    try:
        check_recipe_config(config)  # types, ranges, paths: before any heavy import
    except ConfigError as err:
        sys.exit(f"error: {err}")
    finals = _train(config, _hydra_files(cfg))
    for final in finals:
        print(format_final(final))
    return finals[0] if len(finals) == 1 else finals


def _drop_removed_overrides(argv: list[str]) -> list[str]:
    """``fast_path=...`` (removed with the plain-tensor fast path) is dropped with one line."""
    kept = []
    for arg in argv:
        if arg.lstrip("+~").split("=", 1)[0] == "fast_path":
            print(
                f"note: {arg} is ignored: the plain-tensor fast path is gone; every method "
                "trains with one step, torchrl_gofar.training.UpdateStep over the TorchRL "
                "losses (the same numbers: tests/test_golden_traces.py), so there is nothing "
                "to choose.",
                file=sys.stderr,
            )
            continue
        kept.append(arg)
    return kept


if __name__ == "__main__":
    sys.argv = _drop_removed_overrides(sys.argv)
    main()
