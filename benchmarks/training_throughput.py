"""Updates/s of the training recipe's loop, with the time split by phase (not a test).

    python benchmarks/training_throughput.py                       # GoFAR, FetchReach, 1 and 2 threads
    python benchmarks/training_throughput.py --dataset datasets/FetchReach-random-1M --compile
    python benchmarks/training_throughput.py --algorithms gofar wgcsl gcsl am ddpg --threads 1

It builds exactly what ``recipes/train.py`` trains (``Trainer``: dataset,
``HindsightRelabel`` replay buffer, :func:`~torchrl_gofar.training.build_algorithm`
with the paper's 3x256 networks, batch 512) and times each phase of
``OfflineAlgorithm.update`` separately:

* ``sample``: replay-buffer sampling + relabel transform (+ ``initial`` states);
* ``disc fwd+bwd`` / ``disc optim``: the goal discriminator (GoFAR only), its
  BCE + gradient penalty, and its Adam step;
* ``main fwd``: reward from the discriminator + the method's loss forward;
  ``main bwd``: backward; ``main optim``: Adam step + the soft target update
  at its cadence (every 20 updates).

Everything runs on CPU tensors, so the wall clock of each phase is exact
(no asynchronous device queue to synchronise). ``--compile`` also times the
loop with the losses wrapped in ``torch.compile`` (after a warm-up that pays
the compilation) and reports a failure instead of a number if it does not
compile.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from collections import defaultdict

import torch

from torchrl_gofar.training import Trainer

PHASES = ("sample", "disc fwd+bwd", "disc optim", "main fwd", "main bwd", "main optim")


def timed_updates(trainer: Trainer, updates: int, warmup: int) -> dict[str, float]:
    """Mean seconds per update of each phase over ``updates`` updates after ``warmup``."""
    algo, rb = trainer.algorithm, trainer.replay_buffer
    totals: dict[str, list[float]] = defaultdict(list)
    for i in range(warmup + updates):
        t = [time.perf_counter()]
        batch = rb.sample()
        t.append(time.perf_counter())
        if algo.discriminator_loss is not None:
            out = algo.discriminator_loss(batch)
            loss = sum(v for k, v in out.items() if k.startswith("loss_"))
            algo.discriminator_optimizer.zero_grad(set_to_none=True)
            loss.backward()
            t.append(time.perf_counter())
            algo.discriminator_optimizer.step()
            t.append(time.perf_counter())
        else:
            t += [t[-1], t[-1]]
        total, _ = algo.main_losses(batch)
        t.append(time.perf_counter())
        algo.optimizer.zero_grad(set_to_none=True)
        total.backward()
        t.append(time.perf_counter())
        algo.optimizer.step()
        if algo.target_updater is not None and (i + 1) % algo.target_update_every == 0:
            algo.target_updater.step()
        t.append(time.perf_counter())
        if i >= warmup:
            for name, a, b in zip(PHASES, t[:-1], t[1:], strict=True):
                totals[name].append(b - a)
    return {name: statistics.fmean(v) for name, v in totals.items()}


def make_trainer(args, algorithm: str, run_dir: str) -> Trainer:
    dataset = {"path": args.dataset, "verify": False} if args.dataset else {}
    cfg = {
        "algorithm": {"name": algorithm},
        "task": {"name": args.task},
        "batch_size": args.batch_size,
        "dataset": dataset,
        "run_dir": run_dir,
        "log": {"backend": "none"},
        "progress": True,
    }
    return Trainer(cfg, log=print)


def compile_losses(trainer: Trainer) -> None:
    algo = trainer.algorithm
    algo.loss.forward = torch.compile(algo.loss.forward)
    if algo.discriminator_loss is not None:
        algo.discriminator_loss.forward = torch.compile(algo.discriminator_loss.forward)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algorithms", nargs="+", default=["gofar"])
    parser.add_argument("--task", default="FetchReach")
    parser.add_argument("--dataset", default=None, help="default: the recipe's cached dataset")
    parser.add_argument("--batch-size", type=int, default=512)
    parser.add_argument("--updates", type=int, default=200)
    parser.add_argument("--warmup", type=int, default=20)
    parser.add_argument("--threads", nargs="+", type=int, default=[1, 2])
    parser.add_argument("--compile", action="store_true", help="also time torch.compile'd losses")
    args = parser.parse_args()

    rows = []
    for algorithm in args.algorithms:
        for threads in args.threads:
            variants = ["eager", "compile"] if args.compile else ["eager"]
            for variant in variants:
                torch.set_num_threads(threads)
                with tempfile.TemporaryDirectory() as run_dir:
                    trainer = make_trainer(args, algorithm, run_dir)
                    note = ""
                    if variant == "compile":
                        compile_losses(trainer)
                        start = time.perf_counter()
                        try:
                            timed_updates(trainer, 1, 2)  # pays the compilation
                        except Exception as err:  # report, do not hide
                            print(f"{algorithm} compile failed: {type(err).__name__}: {err}")
                            rows.append((algorithm, threads, variant, None, {}, "failed"))
                            continue
                        note = f"compiled in {time.perf_counter() - start:.0f} s"
                    phases = timed_updates(trainer, args.updates, args.warmup)
                per_update = sum(phases.values())
                rows.append((algorithm, threads, variant, 1.0 / per_update, phases, note))
                print(f"{algorithm} threads={threads} {variant}: {1.0 / per_update:.1f} updates/s")

    print(f"\nbatch {args.batch_size}, {args.updates} timed updates after {args.warmup} warm-up, ")
    print(f"task {args.task}, torch {torch.__version__}\n")
    header = "| algorithm | threads | mode | updates/s | " + " | ".join(PHASES) + " | note |"
    print(header)
    print("|" + "---|" * (header.count("|") - 1))
    for algorithm, threads, variant, rate, phases, note in rows:
        if rate is None:
            print(
                f"| {algorithm} | {threads} | {variant} | — |" + " — |" * len(PHASES) + f" {note} |"
            )
            continue
        total = sum(phases.values())
        cells = " | ".join(
            f"{phases[p] * 1e3:.1f} ms ({phases[p] / total:.0%})" if phases[p] > 0 else "—"
            for p in PHASES
        )
        print(f"| {algorithm} | {threads} | {variant} | {rate:.1f} | {cells} | {note} |")


if __name__ == "__main__":
    main()
