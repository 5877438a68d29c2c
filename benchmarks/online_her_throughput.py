"""Online DDPG+HER trainer: where a cycle's time goes, and env steps/s of its variants, interleaved.

    git archive 5523cbe torchrl_gofar | tar -x -C /tmp/her_before   # the trainer before issue 33
    OMP_NUM_THREADS=1 nice -n 10 python benchmarks/online_her_throughput.py \\
        --before-src /tmp/her_before --rounds 5 --cycles 10 \\
        > docs/results/online_her_throughput_2026-12-25.txt

Each variant runs in its own worker process (one torch thread) that builds the
trainer exactly as ``train_ddpg_her`` does (``loop._setup``), warms up (the
compiled variants compile there), then waits; the main process runs the
variants' rounds one after the other, interleaved (round 1 of every variant,
then round 2, ...), so every variant sees the same machine load; ``uptime``'s
load average is printed beside each round. A round is ``--cycles`` whole cycles
(collect one episode per env, store, normaliser update, the cycle's updates,
the soft target update) with the default networks (3 x 256), batch 256, 1M
buffer, on FetchPush; evaluation is left out (the same ``evaluate`` call in
every variant, 10 episodes per 5000 env steps).

"Same update cadence" is updates per env step: 40 updates (batch 256) and one
soft target update per 100 env steps (HER's 2 rollouts x 50 steps and 40
batches per cycle) in every variant; the ``x8`` variant steps 8 envs per policy
call and makes 160 updates per 400-step cycle with a soft target update after
every 40th (``target_update_every=40``), so per 100 env steps it makes what the
others make; only the interleaving differs (8 episodes, then 160 updates).

Inside each worker the stages are timed by wrapping the gymnasium envs'
``step``, the exploration policy, the buffer's ``extend`` / ``relabeled`` /
``sample`` and the normaliser's ``update``: the "where the time goes" table.
The ``before`` variant imports the package from ``--before-src`` (a copy of it
from before the change); without it that variant is skipped.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

TASK = "FetchPush"
#: label -> (source: "before" or "tree", keyword arguments of train_ddpg_her)
VARIANTS = {
    "before": ("before", {}),
    "torchrl+eager": ("tree", {"collector": "torchrl"}),
    "gym+eager": ("tree", {"collector": "gym"}),
    "gym+compile": ("tree", {"collector": "gym", "compile": True}),
    "gym+compile+bf16": ("tree", {"collector": "gym", "compile": True, "precision": "bf16"}),
    "gym+eager+bf16": ("tree", {"collector": "gym", "precision": "bf16"}),
    "x8+compile+bf16": (
        "tree",
        {
            "collector": "gym",
            "compile": True,
            "precision": "bf16",
            "num_envs": 8,
            "updates_per_cycle": 160,
            "target_update_every": 40,
        },
    ),
}
BUCKETS = ("sim", "policy", "collect_other", "write", "normaliser", "sample", "updates")


# --------------------------------------------------------------------------- worker


def _timed(fn, bucket, acc):
    def wrapper(*args, **kwargs):
        start = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            acc[bucket] += time.perf_counter() - start

    return wrapper


def worker(kwargs: dict, warmup: int) -> None:
    import torch

    torch.set_num_threads(1)
    import torchrl_gofar
    from torchrl_gofar.envs import get_task
    from torchrl_gofar.online import loop
    from torchrl_gofar.online.config import DDPGHERSettings, make_schedule

    task = get_task(TASK)
    settings = DDPGHERSettings(total_steps=10**9, eval_episodes=0, progress=False, **kwargs)
    schedule = make_schedule(task, settings)
    run = loop._setup(task, settings, schedule)
    loop._collect_round(run)  # the envs exist after the first rollout
    acc = dict.fromkeys(BUCKETS + ("collect", "update"), 0.0)
    collector = getattr(run, "collector", None)
    if collector is not None and hasattr(collector, "envs"):  # this tree's gymnasium collector
        gym_envs = collector.envs
        collector.act = _timed(collector.act, "policy", acc)
    else:  # env.rollout on a SerialEnv of GymWrappers (the trainer before, or collector=torchrl)
        env = run.env if hasattr(run, "env") else collector.env
        gym_envs = [e._env for e in env._envs]
        run.explore_policy.forward = _timed(run.explore_policy.forward, "policy", acc)
    for g in gym_envs:
        g.step = _timed(g.step, "sim", acc)
    run.buffer.extend = _timed(run.buffer.extend, "write", acc)
    run.buffer.relabeled = _timed(run.buffer.relabeled, "normaliser", acc)
    run.learner.normalizer.update = _timed(run.learner.normalizer.update, "normaliser", acc)
    run.buffer.sample = _timed(run.buffer.sample, "sample", acc)
    collect = _timed(loop._collect_round, "collect", acc)
    update = _timed(loop._update_phase, "update", acc)
    start = time.perf_counter()
    for _ in range(warmup):
        collect(run)
        update(run)
    ready = {"ready": True, "warmup_s": round(time.perf_counter() - start, 1)}
    ready["package"] = str(Path(torchrl_gofar.__file__).parent)
    print(json.dumps(ready), flush=True)
    for line in sys.stdin:
        if line.strip() == "quit":
            return
        cycles = int(line)
        for k in acc:
            acc[k] = 0.0
        steps0, updates0 = run.env_steps, run.updates
        start = time.perf_counter()
        for _ in range(cycles):
            collect(run)
            update(run)
        wall = time.perf_counter() - start
        out = dict(acc)
        out["collect_other"] = acc["collect"] - sum(
            acc[k] for k in ("sim", "policy", "write", "normaliser")
        )
        out["updates"] = acc["update"] - acc["sample"]
        out.update(
            wall=wall,
            env_steps=run.env_steps - steps0,
            n_updates=run.updates - updates0,
        )
        print(json.dumps(out), flush=True)


# --------------------------------------------------------------------------- main


def _load() -> str:
    return open("/proc/loadavg").read().split()[0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--before-src", type=Path, default=None)
    parser.add_argument("--variants", nargs="*", default=list(VARIANTS))
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--cycles", type=int, default=10, help="2-env cycles per round")
    parser.add_argument("--warmup", type=int, default=4, help="cycles before the rounds")
    parser.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker is not None:
        worker(json.loads(args.worker), args.warmup)
        return
    variants = [v for v in args.variants if v != "before" or args.before_src is not None]
    procs = {}
    for label in variants:
        source, kwargs = VARIANTS[label]
        env = dict(os.environ, OMP_NUM_THREADS="1")
        if source == "before":
            env["PYTHONPATH"] = str(args.before_src.resolve())
        cmd = [sys.executable, __file__, "--worker", json.dumps(kwargs)]
        cmd += ["--warmup", str(args.warmup)]
        procs[label] = subprocess.Popen(
            cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env
        )
    print(f"# {TASK}, 3x256 nets, batch 256, 1M buffer, 1 torch thread, {time.ctime()}")
    print(f"# host: {os.uname().nodename}, {os.cpu_count()} CPUs; load average before: {_load()}")
    for label, proc in procs.items():
        print(f"# {label}: {proc.stdout.readline().strip()}", flush=True)
    results: dict[str, list[dict]] = {label: [] for label in procs}
    print(
        "round variant load env_steps/s updates/s " + " ".join(f"{b}_ms/100steps" for b in BUCKETS)
    )
    for r in range(args.rounds):
        for label, proc in procs.items():
            source, kwargs = VARIANTS[label]
            steps_per_cycle = 50 * kwargs.get("num_envs", 2)
            cycles = max(1, args.cycles * 100 // steps_per_cycle)
            proc.stdin.write(f"{cycles}\n")
            proc.stdin.flush()
            res = json.loads(proc.stdout.readline())
            res["load"] = _load()
            results[label].append(res)
            per100 = {b: 1e3 * res[b] * 100 / res["env_steps"] for b in BUCKETS}
            print(
                f"{r} {label} {res['load']} {res['env_steps'] / res['wall']:.1f} "
                f"{res['n_updates'] / res['wall']:.1f} "
                + " ".join(f"{per100[b]:.1f}" for b in BUCKETS),
                flush=True,
            )
    for proc in procs.values():
        proc.stdin.write("quit\n")
        proc.stdin.flush()
        proc.wait()
    base = "before" if "before" in results else next(iter(results))
    print(f"\n# summary: median over rounds; ratio = median of per-round ratios to {base!r}")
    print("variant env_steps/s updates/s ratio(min-max) " + " ".join(BUCKETS))
    for label, rows in results.items():
        sps = [x["env_steps"] / x["wall"] for x in rows]
        ups = [x["n_updates"] / x["wall"] for x in rows]
        ratios = [s / (b["env_steps"] / b["wall"]) for s, b in zip(sps, results[base], strict=True)]
        share = {b: sum(x[b] for x in rows) / sum(x["wall"] for x in rows) for b in BUCKETS}
        print(
            f"{label} {statistics.median(sps):.1f} {statistics.median(ups):.1f} "
            f"{statistics.median(ratios):.2f}x({min(ratios):.2f}-{max(ratios):.2f}) "
            + " ".join(f"{100 * share[b]:.0f}%" for b in BUCKETS)
        )
    print(f"# load average after: {_load()}")


if __name__ == "__main__":
    main()
