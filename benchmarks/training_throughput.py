"""Training throughput against the public GoFAR code's cadence, side by side in one process (not a test).

    python benchmarks/training_throughput.py --dataset datasets/FetchPush-mix-300k
    python benchmarks/training_throughput.py --dataset ... --algorithms gofar wgcsl ddpg \
        --threads 1 0 --rounds 3 --compile --stacked 4 8

Every variant trains on the same dataset, at batch 512, with the networks the
recipe builds (``Trainer``, i.e. what ``recipes/train.py`` runs):

* ``reference``: :mod:`benchmarks.reference_public_update`, the public code's
  update cadence in plain PyTorch + numpy (GoFAR only);
* ``step``: :class:`~torchrl_gofar.training.UpdateStep` over the TorchRL losses,
  the one training step there is (what ``recipes/train.py`` runs);
* ``+bf16``: ``precision=bf16``; ``+compile``: ``compile=true``;
* ``user loop +compile`` (GoFAR): a TorchRL user's own loop over the same
  public pieces (replay buffer + ``HindsightRelabel``, the discriminator loss and
  reward, ``GoFARLoss``, Adam, ``SoftUpdate``), the whole update wrapped in one
  ``torch.compile`` as ``docs/gofar_loss.md`` writes it;
* ``stacked K``: K seeds in one process, in lockstep (member-updates/s).

The variants run in turn for ``--rounds`` rounds of ``--updates`` updates each
(alternating, odd rounds in reverse order, so a change in machine load hits
all of them and no variant always follows the same one), after a warm-up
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
        step = self.trainer.stepper
        for _ in range(n):
            step(self.step)
            self.step += 1
        return n

    def capture(self) -> MatmulRecorder:
        # a compiled step cannot run under the recorder's dispatch mode (fullgraph=True finds
        # no frame to compile): its matmuls are recorded from the same step run eagerly,
        # which calls the same matmuls (shapes, dtypes) on the same losses
        stepper = self.trainer.stepper
        compiled, stepper.compiled = stepper.compiled, False
        try:
            return super().capture()
        finally:
            stepper.compiled = compiled


class UserLoopVariant(Variant):
    """A user's loop over the trainer's own pieces, the whole update in one ``torch.compile``."""

    def __init__(self, name: str, cfg: dict) -> None:
        self.name = name
        trainer = Trainer(cfg, log=lambda *_: None)
        algo = trainer.algorithm
        buffer, loss, disc_loss, reward = (
            trainer.replay_buffer,
            algo.loss,
            algo.discriminator_loss,
            algo.reward,
        )
        optim, disc_optim, target = (
            algo.optimizer,
            algo.discriminator_optimizer,
            algo.target_updater,
        )
        _ = loss.in_keys, disc_loss.in_keys  # built before compiling

        def update(batch):
            d = disc_loss(batch)
            disc_optim.zero_grad()
            (d["loss_discriminator"] + d["loss_gradient_penalty"]).backward()
            disc_optim.step()
            with torch.no_grad():
                reward(batch)
            out = loss(batch)
            optim.zero_grad()
            (out["loss_value"] + out["loss_actor"]).backward()
            optim.step()
            return out["loss_value"].detach()

        self.update = torch.compile(update)
        self.buffer, self.target, self.every = buffer, target, algo.target_update_every
        self.step = 0

    def run(self, n: int) -> int:
        for _ in range(n):
            self.update(self.buffer.sample())
            self.step += 1
            if self.step % self.every == 0:
                self.target.step()
        return n


class StackedVariant(Variant):
    """K seeds in one process (``train_stacked``'s lockstep); ``run`` counts member-updates."""

    def __init__(self, name: str, cfg: dict, members: int) -> None:
        self.name = name
        self.members = [
            Trainer({**cfg, "seed": k, "run_dir": f"{cfg['run_dir']}/seed{k}"}, log=lambda *_: None)
            for k in range(members)
        ]
        self.step = 0

    def run(self, n: int) -> int:
        for _ in range(n):
            for m in self.members:
                m.stepper(self.step)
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
    specs = [("step", {}), ("step +bf16", {"precision": "bf16"})]
    if args.compile:
        specs += [
            ("step +compile", {"compile": True}),
            ("step +bf16 +compile", {"precision": "bf16", "compile": True}),
        ]
    for i, (name, over) in enumerate(specs):
        cfg = {**base, **over, "run_dir": f"{root}/{algorithm}-{i}"}
        out.append(TrainerVariant(f"{algorithm} {name}", cfg))
    if args.compile and algorithm == "gofar":
        cfg = {**base, "run_dir": f"{root}/{algorithm}-user"}
        out.append(UserLoopVariant(f"{algorithm} user loop +compile", cfg))
    stacked_specs = [("", {})] + [(" +bf16", {"precision": "bf16"})]
    if args.compile:
        stacked_specs += [(" +bf16 +compile", {"precision": "bf16", "compile": True})]
    for k in args.stacked:
        for label, over in stacked_specs:
            name = f"{algorithm} stacked {k}{label}"
            cfg = {**base, **over, "run_dir": f"{root}/{algorithm}-s{k}{label}"}
            out.append(StackedVariant(name, cfg, k))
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
                    # odd rounds in reverse: no variant always runs after the same one
                    for v in variants if r % 2 == 0 else variants[::-1]:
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
