"""Record the golden traces of the default training step: ``python tests/golden/record.py``.

For every method and profile in :data:`CASES`, a :class:`~torchrl_gofar.training.Trainer`
on the test suite's tiny FetchReach dataset (10 random episodes, seed 0; the ``cache``
fixture of ``tests/conftest.py``) trains 25 updates of batch 64 from ``torch.manual_seed(123)``
with the default step; every update's statistics (losses and diagnostics) and the final
parameters are written to ``tests/golden/traces.pt``, with the dataset's checksum.
``tests/test_golden_traces.py`` trains the same configurations with today's step and
compares. Re-record only when a change is *meant* to change the numbers, and say so in
the commit.

The traces committed on 2026-12-24 were recorded with the trainer's step of that day
(the plain-tensor fast path for the methods it covered, the TensorDict losses for IQL and
CQL), before that step was replaced by :class:`~torchrl_gofar.training.UpdateStep`.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import torch

UPDATES = 25
BATCH = 64
SEED = 123
HERE = Path(__file__).resolve().parent

# (case name, algorithm, options): every method, every profile, the options that change
# the step's structure (discriminator schedule, target network, divergence, advantage form,
# goal chaining)
CASES = [
    ("gofar", "gofar", {}),
    ("gofar-cycle", "gofar", {"discriminator_schedule": "cycle"}),
    ("gofar-no-target", "gofar", {"delay_value": False}),
    ("gofar_paper", "gofar_paper", {}),
    ("gofar_binary", "gofar_binary", {}),
    ("gofar_her", "gofar_her", {}),
    ("gofar_kl", "gofar_kl", {}),
    ("gofar_kl-public", "gofar_kl", {"divergence": "kl_public"}),
    ("wgcsl", "wgcsl", {}),
    ("wgcsl-policy", "wgcsl", {"advantage": "policy"}),
    ("ddpg", "ddpg", {}),
    ("gcsl", "gcsl", {}),
    ("am", "am", {}),
    ("am-next-q", "am", {"chain_target": "next_q"}),
    ("am-no-chaining", "am", {"goal_chaining": False, "num_random_actions": 3}),
    ("iql", "iql", {}),
    ("cql", "cql", {}),
]


def config(cache: Path, run_dir: Path, algorithm: str, **options) -> dict:
    nets = {"hidden": [64, 64]}
    if algorithm.startswith("gofar") and algorithm != "gofar_binary":
        nets["discriminator_hidden"] = [64, 64]  # small: the traces stay ~1 MB
    return {
        "algorithm": {"name": algorithm, **nets, **options},
        "updates": UPDATES,
        "batch_size": BATCH,
        "dataset": {"transitions": 500, "cache_dir": str(cache)},
        "run_dir": str(run_dir),
        "log": {"backend": "none"},
        "progress": False,
    }


def make_cache(root: Path) -> Path:
    """The test suite's dataset (``tests/conftest.py::cache`` calls this), collected into ``root``."""
    from torchrl_gofar.data.collection import collect

    collect(
        "FetchReach",
        "random",
        num_episodes=10,
        seed=0,
        num_workers=0,
        progress=False,
        path=root / "FetchReach-random-500-seed0",
    )
    return root


def record(cache: Path, tmp: Path) -> dict:
    from torchrl_gofar.training import Trainer

    traces = {}
    for name, algorithm, options in CASES:
        torch.set_num_threads(1)
        trainer = Trainer(config(cache, tmp / name, algorithm, **options), log=lambda *_: None)
        history = train(trainer, UPDATES)
        traces[name] = {
            "stats": [{k: v.detach().clone() for k, v in s.items()} for s in history],
            "parameters": {
                k: v.detach().clone() for k, v in trainer.algorithm.state_dict().items()
            },
            "dataset_sha256": trainer.dataset.checksum,
        }
        print(f"{name}: {len(history)} updates, {len(history[-1])} statistics")
    return traces


def train(trainer, updates: int) -> list[dict[str, torch.Tensor]]:
    """``updates`` updates of ``trainer``'s step from ``torch.manual_seed(SEED)``."""
    torch.manual_seed(SEED)
    return [trainer.stepper(k) for k in range(updates)]


if __name__ == "__main__":
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        cache = make_cache(tmp / "cache")
        traces = record(cache, tmp / "runs")
    out = HERE / "traces.pt"
    torch.save(traces, out)
    print(f"wrote {out} ({out.stat().st_size / 1e6:.2f} MB)", file=sys.stderr)
