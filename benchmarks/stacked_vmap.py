"""K members' loss gradients: one vmapped ``StackedLoss`` call against K separate calls (not a test).

    python benchmarks/stacked_vmap.py --dataset datasets/FetchPush-mix-50k --precision bf16 --compile

What batching K seeds into one call could buy the stacked step (today K
``UpdateStep`` s run in lockstep, one call each). Both sides compute, for K
members of one method (the recipe's networks, seeds 0..K-1), every member's
``loss_*`` sum and its gradients with ``torch.autograd.grad``: ``separate`` as K
calls of the members' own losses, ``stacked`` as one call of
:class:`~torchrl_gofar.objectives.StackedLoss` over the members (``torch.vmap``
over their stacked parameters, one batch per member). No optimiser step, no
discriminator, no sampling: only the loss forward and backward that stacking
would batch. ``--compile`` compiles each side (one graph per member function,
one for the stacked one). Rounds alternate the two sides; member-gradients/s.
"""

import argparse
import os
import statistics
import tempfile
import time

import torch

from torchrl_gofar.objectives import StackedLoss
from torchrl_gofar.training import Trainer
from torchrl_gofar.training.update_step import autocast_context

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--dataset", required=True)
parser.add_argument("--algorithm", default="gofar")
parser.add_argument("--members", type=int, default=4)
parser.add_argument("--precision", default="bf16", choices=["fp32", "bf16"])
parser.add_argument("--compile", action="store_true")
parser.add_argument("--rounds", type=int, default=5)
parser.add_argument("--calls", type=int, default=10, help="per side per round")
args = parser.parse_args()
torch.set_num_threads(1)


def loss_gradients(loss, batch):
    with autocast_context(args.precision, "cpu"):
        out = loss(batch.copy())
    total = sum(v.sum() for k, v in out.items() if k.startswith("loss_"))
    params = [p for p in loss.parameters() if p.requires_grad]
    return torch.autograd.grad(total, params, allow_unused=True)


def main() -> None:
    root = tempfile.mkdtemp()
    base = {
        "algorithm": {"name": args.algorithm},
        "task": {"name": "FetchPush"},
        "batch_size": 512,
        "dataset": {"path": args.dataset, "verify": False},
        "log": {"backend": "none"},
        "progress": False,
        "precision": args.precision,
    }
    trainers = [
        Trainer({**base, "seed": k, "run_dir": f"{root}/{k}"}, log=lambda *_: None)
        for k in range(args.members)
    ]
    losses = [t.algorithm.loss for t in trainers]
    batches = [t.stepper.sample() for t in trainers]
    stacked = StackedLoss(losses, shared_batch=False)
    stacked_batch = torch.stack(batches)
    separate = [lambda b, loss=loss: loss_gradients(loss, b) for loss in losses]
    together = lambda b: loss_gradients(stacked, b)  # noqa: E731
    if args.compile:
        separate = [torch.compile(f, fullgraph=True) for f in separate]
        together = torch.compile(together, fullgraph=True)
    sides = {
        "separate": lambda: [f(b) for f, b in zip(separate, batches, strict=True)],
        "stacked (vmap)": lambda: together(stacked_batch),
    }
    rates: dict[str, list[float]] = {name: [] for name in sides}
    loads = []
    with torch._dynamo.config.patch(trace_autograd_ops=True):
        for name, run in sides.items():
            start = time.perf_counter()
            run()
            print(f"warm-up {name}: {time.perf_counter() - start:.1f} s", flush=True)
        for r in range(args.rounds):
            order = list(sides) if r % 2 == 0 else list(sides)[::-1]
            for name in order:
                loads.append(os.getloadavg()[0])
                start = time.perf_counter()
                for _ in range(args.calls):
                    sides[name]()
                rates[name].append(args.calls * args.members / (time.perf_counter() - start))
    print(
        f"\n{args.algorithm}, {args.members} members, {args.precision}"
        f"{' compiled' if args.compile else ' eager'}, batch 512, FetchPush shapes, 1 thread, "
        f"{args.rounds} rounds x {args.calls} calls, load avg {min(loads):.2f}-{max(loads):.2f}\n"
    )
    print("| side | member-gradients/s, median (range) |")
    print("|---|---|")
    for name, x in rates.items():
        print(f"| {name} | {statistics.median(x):.2f} ({min(x):.2f}-{max(x):.2f}) |")
    ratio = statistics.median(rates["stacked (vmap)"]) / statistics.median(rates["separate"])
    print(f"\nstacked / separate: {ratio:.2f}x")


if __name__ == "__main__":
    main()
