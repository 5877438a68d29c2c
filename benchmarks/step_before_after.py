"""Before/after of issue 31 in one process: the deleted fast path vs ``UpdateStep`` (not a test).

    python benchmarks/step_before_after.py --dataset datasets/FetchPush-mix-50k --compile --stacked

The "before" side is the plain-tensor fast path as it was at commit 95e9283
(``torchrl_gofar/training/fast*.py``, deleted by issue 31), extracted from git
into a temporary package (``legacy_fast``) and run on today's losses and
trainer, which it drives through their weights; the "after" side is today's
``Trainer.stepper`` (``UpdateStep``). Variants alternate (odd rounds in reverse order) for ``--rounds`` rounds of 30
updates after a 25-update warm-up that pays compilation (both compiled graphs: with and
without the target lerp); the table gives the median
(member-)updates/s and the range, with the load average seen.
"""

import argparse
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

HERE = Path(__file__).resolve().parent
LEGACY = ("fast", "fast_actor_critic", "fast_members", "fast_networks", "fast_sampler")


def extract_legacy(commit: str) -> Path:
    """The deleted fast path of ``commit`` as a package ``legacy_fast`` in a temp dir."""
    root = Path(tempfile.mkdtemp()) / "legacy_fast"
    root.mkdir()
    (root / "__init__.py").write_text("")
    for name in LEGACY:
        text = subprocess.run(
            ["git", "show", f"{commit}:torchrl_gofar/training/{name}.py"],
            cwd=HERE.parent,
            check=True,
            capture_output=True,
            text=True,
        ).stdout
        text = text.replace("torchrl_gofar.training.fast", "legacy_fast.fast")
        # OfflineAlgorithm's schedule method became public with UpdateStep
        text = text.replace("a._apply_lr_schedule(", "a.apply_lr_schedule(")
        (root / f"{name}.py").write_text(text)
    return root.parent


parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--dataset", required=True)
parser.add_argument("--algorithm", default="gofar")
parser.add_argument("--legacy-commit", default="95e9283")
parser.add_argument("--compile", action="store_true")
parser.add_argument("--stacked", action="store_true")
parser.add_argument("--rounds", type=int, default=3)
args = parser.parse_args()
sys.path.insert(0, str(extract_legacy(args.legacy_commit)))
sys.path.insert(0, str(HERE))
from legacy_fast.fast import make_fast_step, make_stacked_step  # noqa: E402
from training_throughput import UserLoopVariant  # noqa: E402

from torchrl_gofar.training import Trainer  # noqa: E402

torch.set_num_threads(1)
ALG = args.algorithm
DATA = args.dataset
base = {
    "algorithm": {"name": ALG},
    "task": {"name": "FetchPush"},
    "batch_size": 512,
    "dataset": {"path": DATA, "verify": False},
    "log": {"backend": "none"},
    "progress": False,
}
ROOT = tempfile.mkdtemp()
BASE = {
    "algorithm": {"name": ALG},
    "task": {"name": "FetchPush"},
    "batch_size": 512,
    "dataset": {"path": DATA, "verify": False},
    "log": {"backend": "none"},
    "progress": False,
}


def quiet(*_):
    pass


class After:
    """Today's step: the trainer's ``UpdateStep``."""

    def __init__(self, name: str, **over) -> None:
        self.name, self.k = name, 0
        self.trainer = Trainer({**BASE, **over, "run_dir": f"{ROOT}/{name}"}, log=quiet)

    def run(self, n: int) -> int:
        for _ in range(n):
            self.trainer.stepper(self.k)
            self.k += 1
        return n


class Before:
    """The deleted fast path, on a trainer's weights (as the trainer drove it)."""

    def __init__(self, name: str, precision: str = "fp32", compile: bool = False) -> None:
        self.name, self.k = name, 0
        t = Trainer({**BASE, "run_dir": f"{ROOT}/{name}"}, log=quiet)
        self.algorithm = t.algorithm
        self.step, why = make_fast_step(
            t.algorithm, t.dataset, t.relabel, 512, precision=precision, compile=compile
        )
        if self.step is None:
            raise RuntimeError(why)

    def run(self, n: int) -> int:
        cycle = self.algorithm.discriminator_cycle
        for _ in range(n):
            if cycle and self.k % cycle == 0:
                for _ in range(cycle):
                    self.step.discriminator_step(self.step.sample())
            self.step.update(self.step.sample(), self.k)
            self.k += 1
        return n


class BeforeStacked:
    """The deleted batched stacking of K seeds (member-updates)."""

    def __init__(self, name: str, members: int, precision: str, compile: bool) -> None:
        self.name, self.k, self.members = name, 0, members
        trainers = [
            Trainer(
                {**BASE, "seed": k, "run_dir": f"{ROOT}/{name}/seed{k}", "precision": precision},
                log=quiet,
                build_stepper=False,
            )
            for k in range(members)
        ]
        generators = [torch.Generator().manual_seed(k) for k in range(members)]
        self.step, why = make_stacked_step(
            [t.algorithm for t in trainers],
            trainers[0].dataset,
            [t.relabel for t in trainers],
            512,
            generators,
            precision=precision,
            compile=compile,
        )
        if self.step is None:
            raise RuntimeError(why)

    def run(self, n: int) -> int:
        for _ in range(n):
            self.step.update(self.step.sample(), self.k)
            self.k += 1
        return n * self.members


class AfterStacked:
    """Today's ``train_stacked``: K trainers in lockstep (member-updates)."""

    def __init__(self, name: str, members: int, **over) -> None:
        self.name, self.k = name, 0
        self.trainers = [
            Trainer({**BASE, **over, "seed": k, "run_dir": f"{ROOT}/{name}/seed{k}"}, log=quiet)
            for k in range(members)
        ]

    def run(self, n: int) -> int:
        for _ in range(n):
            for t in self.trainers:
                t.stepper(self.k)
            self.k += 1
        return n * len(self.trainers)


def main() -> None:
    variants = [
        Before("before: fast (eager fp32)"),
        After("after: UpdateStep (eager fp32)"),
        Before("before: fast +bf16", precision="bf16"),
        After("after: UpdateStep +bf16", precision="bf16"),
    ]
    if args.compile:
        variants += [
            Before("before: fast +compile", compile=True),
            After("after: UpdateStep +compile", compile=True),
            Before("before: fast +bf16 +compile", precision="bf16", compile=True),
            After("after: UpdateStep +bf16 +compile", precision="bf16", compile=True),
        ]
        if ALG == "gofar":
            cfg = {**BASE, "run_dir": f"{ROOT}/user"}
            variants.append(UserLoopVariant("after: user loop +compile (public pieces)", cfg))
    if args.stacked:
        variants += [
            BeforeStacked("before: stacked 4 +bf16 +compile", 4, "bf16", True),
            AfterStacked(
                "after: stacked 4 (lockstep) +bf16 +compile", 4, precision="bf16", compile=True
            ),
        ]
    for v in variants:
        start = time.perf_counter()
        # 25 updates: past the first target lerp (update 19), whose compiled graph is its own
        v.run(25)
        print(f"warm-up {v.name}: {time.perf_counter() - start:.1f} s", flush=True)
    rates: dict[str, list[float]] = {v.name: [] for v in variants}
    loads = []
    for r in range(args.rounds):
        # odd rounds in reverse: "before" does not always run first
        for v in variants if r % 2 == 0 else variants[::-1]:
            loads.append(os.getloadavg()[0])
            start = time.perf_counter()
            made = v.run(30)
            rates[v.name].append(made / (time.perf_counter() - start))
        print("round", r, {k: round(x[-1], 2) for k, x in rates.items()}, flush=True)
    print(
        f"\n{platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch "
        f"{torch.__version__}, 1 thread, {ALG}, FetchPush shapes ({DATA}), batch 512, {args.rounds} rounds "
        f"x 30 updates interleaved, load avg {min(loads):.2f}-{max(loads):.2f}\n"
    )
    print("| variant | (member-)updates/s, median (range) |")
    print("|---|---|")
    for v in variants:
        x = rates[v.name]
        print(f"| {v.name} | {statistics.median(x):.2f} ({min(x):.2f}-{max(x):.2f}) |")


if __name__ == "__main__":
    main()
