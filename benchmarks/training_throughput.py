"""Training throughput against the public GoFAR code's cadence, side by side in one process (not a test).

    python benchmarks/training_throughput.py --dataset datasets/FetchPush-mix-300k
    python benchmarks/training_throughput.py --dataset ... --algorithms gofar wgcsl ddpg \
        --threads 1 0 --rounds 3 --compile --stacked 4 8

Every variant trains on the same dataset, at batch 512, with the networks the
recipe builds (``Trainer``, i.e. what ``recipes/train.py`` runs):

* ``reference``: :mod:`benchmarks.reference_public_update`, the public code's
  update cadence in plain PyTorch + numpy (GoFAR only);
* ``library``: the TensorDict path (``fast_path=false``), TorchRL losses;
* ``fast``: the plain-tensor fast path (``torchrl_gofar.training.fast``);
* ``+bf16``: ``precision=bf16``; ``+compile``: ``compile=true``;
* ``stacked K``: K seeds in one process (member-updates/s).

The variants run in turn for ``--rounds`` rounds of ``--updates`` updates each
(alternating, so a change in machine load hits all of them), after a warm-up
that also pays any compilation. The table gives the median rate, the ratio to
the reference's median of the same run, the 1-minute load average seen during
the run, and the fraction of the FLOP bound: the time the update's own
matmuls take when replayed alone (same shapes and dtype, captured from one
update through the dispatcher) divided by the update's measured time.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch
from torch.utils._python_dispatch import TorchDispatchMode

sys.path.insert(0, str(Path(__file__).resolve().parent))
from reference_public_update import (  # noqa: E402
    PublicGoFARReference,
    episodes_from_dataset,
    numpy_reward,
)

from torchrl_gofar.training import Trainer  # noqa: E402
from torchrl_gofar.training.fast import make_stacked_step  # noqa: E402

aten = torch.ops.aten
_MATMULS = {
    aten.mm.default: lambda a: (a[0], a[1]),
    aten.addmm.default: lambda a: (a[1], a[2]),
    aten.bmm.default: lambda a: (a[0], a[1]),
    aten.baddbmm.default: lambda a: (a[1], a[2]),
}


class MatmulRecorder(TorchDispatchMode):
    """Records ``(batch, m, k, n, dtype)`` of every matmul dispatched inside the block."""

    def __init__(self) -> None:
        super().__init__()
        self.calls: list[tuple[int, int, int, int, torch.dtype]] = []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        pick = _MATMULS.get(func)
        if pick is not None:
            a, b = pick(args)
            batch = a.shape[0] if a.ndim == 3 else 1
            self.calls.append((batch, a.shape[-2], a.shape[-1], b.shape[-1], a.dtype))
        return func(*args, **(kwargs or {}))

    def flops(self) -> float:
        return float(sum(2 * bt * m * k * n for bt, m, k, n, _ in self.calls))


def replay_seconds(calls, repeats: int = 5) -> float:
    """Seconds the recorded matmuls take alone (min over repeats): the attainable bound."""
    tensors = []
    for bt, m, k, n, dtype in calls:
        shape_a, shape_b = ((bt, m, k), (bt, k, n)) if bt > 1 else ((m, k), (k, n))
        tensors.append((torch.randn(shape_a).to(dtype), torch.randn(shape_b).to(dtype)))
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        for a, b in tensors:
            torch.matmul(a, b)
        best = min(best, time.perf_counter() - start)
    return best


class Variant:
    """One way to train; ``run(n)`` makes about ``n`` updates and returns how many it made."""

    name: str

    def run(self, n: int) -> int:
        raise NotImplementedError

    def capture(self) -> MatmulRecorder:
        rec = MatmulRecorder()
        with rec:
            made = self.run(1)
        rec.per_update = made
        return rec


class ReferenceVariant(Variant):
    def __init__(self, dataset, task) -> None:
        self.name = "reference (public cadence)"
        self.ref = PublicGoFARReference(episodes_from_dataset(dataset), numpy_reward(task))

    def run(self, n: int) -> int:
        made = 0
        while made < n:
            made += self.ref.run_cycle()
        return made


class TrainerVariant(Variant):
    def __init__(self, name: str, cfg: dict) -> None:
        self.name = name
        self.trainer = Trainer(cfg, log=lambda *_: None)
        self.step = 0

    def run(self, n: int) -> int:
        t, algo = self.trainer.stepper, self.trainer.algorithm
        for _ in range(n):
            for _ in range(algo.discriminator_due(self.step)):
                t.discriminator_step(t.sample())
            t.update(t.sample(), self.step)
            self.step += 1
        return n


class StackedVariant(Variant):
    """K seeds in one process; ``run`` counts member-updates (K per stacked update)."""

    def __init__(self, name: str, cfg: dict, members: int) -> None:
        self.name = name
        self.members = []
        for k in range(members):
            t = Trainer(
                {**cfg, "seed": k, "run_dir": f"{cfg['run_dir']}/seed{k}"},
                log=lambda *_: None,
                build_stepper=False,
            )
            t.generator = torch.Generator().manual_seed(k)
            self.members.append(t)
        first = self.members[0]
        self.stepper, why = make_stacked_step(
            [m.algorithm for m in self.members],
            first.dataset,
            [m.relabel for m in self.members],
            cfg["batch_size"],
            [m.generator for m in self.members],
            precision=cfg.get("precision", "fp32"),
            compile=cfg.get("compile", False),
        )
        if self.stepper is None:
            raise RuntimeError(why)
        self.step = 0

    def run(self, n: int) -> int:
        t, algo = self.stepper, self.members[0].algorithm
        for _ in range(n):
            for _ in range(algo.discriminator_due(self.step)):
                t.discriminator_step(t.sample())
            t.update(t.sample(), self.step)
            self.step += 1
        return n * len(self.members)


def make_variants(args, algorithm: str, root: str) -> list[Variant]:
    base = {
        "algorithm": {"name": algorithm},
        "task": {"name": args.task},
        "batch_size": args.batch_size,
        "dataset": {"path": args.dataset, "verify": False},
        "log": {"backend": "none"},
        "progress": False,
        "num_threads": None,
        "device": args.device,
    }
    out: list[Variant] = []
    specs = [
        ("library", {"fast_path": False}),
        ("library +bf16", {"fast_path": False, "precision": "bf16"}),
    ]
    specs += [
        ("fast", {"fast_path": True}),
        ("fast +bf16", {"fast_path": True, "precision": "bf16"}),
    ]
    if args.compile:
        specs += [
            ("fast +compile", {"fast_path": True, "compile": True}),
            ("fast +bf16 +compile", {"fast_path": True, "precision": "bf16", "compile": True}),
        ]
    for i, (name, over) in enumerate(specs):
        cfg = {**base, **over, "run_dir": f"{root}/{algorithm}-{i}"}
        try:
            out.append(TrainerVariant(f"{algorithm} {name}", cfg))
        except Exception as err:  # a method without a fast path: say so, keep going
            print(f"skip {algorithm} {name}: {type(err).__name__}: {err}")
    stacked_specs = [("", {})] + [(" +bf16", {"precision": "bf16"})]
    if args.compile:
        stacked_specs += [(" +bf16 +compile", {"precision": "bf16", "compile": True})]
    for k in args.stacked:
        for label, over in stacked_specs:
            name = f"{algorithm} stacked {k}{label}"
            cfg = {**base, **over, "fast_path": True, "run_dir": f"{root}/{algorithm}-s{k}{label}"}
            try:
                out.append(StackedVariant(name, cfg, k))
            except Exception as err:
                print(f"skip {name}: {type(err).__name__}: {err}")
    if algorithm.startswith("gofar"):
        dataset = out[0].trainer.dataset
        out.insert(0, ReferenceVariant(dataset, out[0].trainer.task))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", required=True, help="an EpisodicDataset directory")
    parser.add_argument("--task", default="FetchPush")
    parser.add_argument("--algorithms", nargs="+", default=["gofar"])
    parser.add_argument("--batch-size", type=int, default=512)
    parser.add_argument("--updates", type=int, default=60, help="per variant per round")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--threads", nargs="+", type=int, default=[1], help="0: all cores")
    parser.add_argument("--compile", action="store_true", help="add the compiled variants")
    parser.add_argument(
        "--device",
        default="cpu",
        help="cuda: the library's variants on the GPU "
        "(the reference stays on this machine's CPU, as the public code runs)",
    )
    parser.add_argument("--stacked", nargs="*", type=int, default=[], help="K seeds per process")
    parser.add_argument(
        "--only",
        nargs="*",
        default=None,
        help="keep only variants whose name contains one of these strings",
    )
    args = parser.parse_args()

    rows = []
    with tempfile.TemporaryDirectory() as root:
        for algorithm in args.algorithms:
            variants = make_variants(args, algorithm, root)
            if args.only:
                keep = [
                    v
                    for v in variants
                    if isinstance(v, ReferenceVariant) or any(o in v.name for o in args.only)
                ]
                variants = keep
            for threads in args.threads:
                torch.set_num_threads(threads or os.cpu_count())
                for v in variants:  # warm-up (and compilation)
                    start = time.perf_counter()
                    v.run(max(20, args.updates // 3))
                    print(f"warm-up {v.name}: {time.perf_counter() - start:.1f} s", flush=True)
                rates: dict[str, list[float]] = {v.name: [] for v in variants}
                loads = []
                for r in range(args.rounds):
                    for v in variants:
                        loads.append(os.getloadavg()[0])
                        start = time.perf_counter()
                        made = v.run(args.updates)
                        if args.device.startswith("cuda"):
                            torch.cuda.synchronize()  # the queued work is part of the time
                        rates[v.name].append(made / (time.perf_counter() - start))
                        print(
                            f"round {r} threads {threads or os.cpu_count()} {v.name}: "
                            f"{rates[v.name][-1]:.2f} updates/s",
                            flush=True,
                        )
                bounds = {}
                for v in variants:
                    rec = v.capture()
                    per = rec.per_update
                    bounds[v.name] = (rec.flops() / per, replay_seconds(rec.calls) / per)
                ref = next(
                    (
                        statistics.median(rates[v.name])
                        for v in variants
                        if isinstance(v, ReferenceVariant)
                    ),
                    None,
                )
                for v in variants:
                    med = statistics.median(rates[v.name])
                    flops, bound_s = bounds[v.name]
                    rows.append(
                        {
                            "variant": v.name,
                            "threads": threads or os.cpu_count(),
                            "rate": med,
                            "low": min(rates[v.name]),
                            "high": max(rates[v.name]),
                            "ratio": med / ref if ref else None,
                            "gflop": flops / 1e9,
                            "bound": bound_s * med,
                            "load": (min(loads), max(loads)),
                        }
                    )

    print(
        f"\n{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"torch {torch.__version__}; batch {args.batch_size}, task {args.task}, "
        f"{args.rounds} rounds x {args.updates} updates per variant\n"
    )
    print(
        "| variant | threads | (member-)updates/s (median, range) | vs reference | GFLOP/update "
        "| of FLOP bound | load avg (1 min) |"
    )
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        ratio = f"{r['ratio']:.2f}x" if r["ratio"] is not None else "—"
        print(
            f"| {r['variant']} | {r['threads']} | {r['rate']:.2f} ({r['low']:.2f}-{r['high']:.2f}) "
            f"| {ratio} | {r['gflop']:.3f} | {r['bound']:.0%} | {r['load'][0]:.2f}-{r['load'][1]:.2f} |"
        )


if __name__ == "__main__":
    main()
