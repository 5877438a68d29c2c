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
"""

from __future__ import annotations

import sys

import hydra
from omegaconf import DictConfig, OmegaConf

from torchrl_gofar.data import DatasetError
from torchrl_gofar.training import ConfigError, RunError, display_name, train, train_stacked


def format_final(final: dict) -> str:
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


@hydra.main(config_path="pkg://torchrl_gofar.configs", config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> dict:
    config = OmegaConf.to_container(cfg, resolve=True)
    try:
        if config.get("seeds"):
            finals = train_stacked(config)  # one run directory per seed
        else:
            finals = [train(config)]
    except (ConfigError, RunError, DatasetError, FileNotFoundError) as err:
        # a config / data problem, not a bug: one clear line, no traceback
        sys.exit(f"error: {err}")
    for final in finals:
        print(format_final(final))
    return finals[0] if len(finals) == 1 else finals


if __name__ == "__main__":
    main()
