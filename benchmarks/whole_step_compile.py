"""Every method's whole update compiled as one graph: compile time and agreement with eager.

    python benchmarks/whole_step_compile.py --dataset datasets/FetchPush-mix-50k \
        > docs/results/whole_step_compile_2026-12-25.jsonl

For each method, two trainers with the same weights (3x64 networks, batch 128,
FetchPush data): one eager, one with ``compile=True`` (``UpdateStep`` compiles the
losses, their gradients, the Adam steps and the target lerp with
``torch.compile(fullgraph=True)``: any graph break raises). Both run 25 updates from
the same torch seed (the target lerp and the discriminator step included); one JSON
line per method: the first compiled call's seconds (compilation), the largest
absolute gap of any statistic over the 25 updates, and of any parameter at the end.
"""

import argparse
import json
import platform
import tempfile
import time

import torch

from torchrl_gofar.training import Trainer

METHODS = ["gofar", "gofar_paper", "gofar_her", "gofar_binary", "gofar_kl"]
METHODS += ["wgcsl", "gcsl", "am", "ddpg", "iql", "cql"]

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--dataset", required=True)
parser.add_argument("--methods", nargs="*", default=METHODS)
parser.add_argument("--updates", type=int, default=25)
args = parser.parse_args()
torch.set_num_threads(1)


def config(method: str, compile: bool) -> dict:
    return {
        "algorithm": {"name": method, "hidden": [64, 64]},
        "task": {"name": "FetchPush"},
        "batch_size": 128,
        "dataset": {"path": args.dataset, "verify": False},
        "compile": compile,
        "log": {"backend": "none"},
        "progress": False,
        "run_dir": tempfile.mkdtemp(),
    }


for method in args.methods:
    eager = Trainer(config(method, False), log=lambda *_: None)
    compiled = Trainer(config(method, True), log=lambda *_: None)
    compiled.algorithm.load_state_dict(eager.algorithm.state_dict())
    torch.manual_seed(3)
    h_eager = [eager.stepper(k) for k in range(args.updates)]
    torch.manual_seed(3)
    start = time.perf_counter()
    h_compiled = [compiled.stepper(0)]
    first = time.perf_counter() - start
    h_compiled += [compiled.stepper(k) for k in range(1, args.updates)]
    stat_gap = max(
        float((a[k] - b[k]).abs().max())
        for a, b in zip(h_eager, h_compiled, strict=True)
        for k in a
    )
    e_state, c_state = eager.algorithm.state_dict(), compiled.algorithm.state_dict()
    param_gap = max(
        float((v - c_state[k]).abs().max()) for k, v in e_state.items() if v.is_floating_point()
    )
    line = {"method": method, "fullgraph": True, "first_compiled_call_s": round(first, 1)}
    line |= {"max_stat_gap": stat_gap, "max_param_gap": param_gap, "updates": args.updates}
    line |= {"torch": torch.__version__, "cpu": platform.processor() or platform.machine()}
    print(json.dumps(line), flush=True)
