"""Zero-shot plan transfer (appendix G.4): a GoFAR planner over narrow-goal low-level controllers.

    # 1. low-level controllers: online DDPG+HER on goals within 0.1 m of the object
    python recipes/train_her_expert.py --task FetchPush --goal-radius 0.1 --minutes 40 \
        --seed 0 --out runs/planning/low_push_s0.pt                 # and seeds 1, 2
    # (for the transfer: the same on another embodiment, e.g. --action-scale 0.5)
    # 2. planners (GoFAR (Binary) on the mixture's achieved goals) + evaluation + figures
    python recipes/plan_transfer.py --dataset datasets/FetchPush-mix-1M \
        --low runs/planning/low_push_s0.pt runs/planning/low_push_s1.pt runs/planning/low_push_s2.pt \
        --out runs/planning/transfer
    # or a scripted stand-in low level (the push expert, acting only on goals within 0.1 m)
    python recipes/plan_transfer.py --dataset datasets/FetchPush-mix-1M --scripted-reach 0.1 \
        --seeds 0 1 2 --max-step 0.08 --advance reached --max-hold 40 --out runs/planning/scripted

Planner ``i`` (seed ``i``) runs over low-level controller ``i``; every
controller, alone and under its planner, is scored on the same ``--episodes``
episodes of the task's full goal distribution (and, as a check of the
controller itself, on its narrow training distribution). ``--transfer-low``
controllers of a different embodiment (``--transfer-task``, e.g.
``'FetchPush[action_scale=0.5]'``) run under the *same* planners, which never
saw that robot. Everything is cached under ``--out`` (planners, one JSON per
evaluated condition and seed), so an interrupted run continues; the table
(``table.md``), ``results.json``, the success-vs-distance plot and a GIF of
planned episodes (subgoals drawn as red spheres) are rewritten at the end.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import torch
from tensordict.nn import TensorDictModuleBase

from torchrl_gofar.envs import get_task, make_env

CONDITIONS = {
    "low_narrow": "low-level alone, narrow goals (its training distribution)",
    "low": "low-level alone, full goal distribution",
    "hierarchical": "GoFAR planner + low-level, full goal distribution",
    "transfer_low": "transfer low-level alone, full goal distribution",
    "transfer_hierarchical": "same planner + transfer low-level, full goal distribution",
}
#: a closer, steeper view of the table than Fetch's default camera (for the GIF)
CLOSE_CAMERA = {"distance": 1.1, "azimuth": 150.0, "elevation": -50.0, "lookat": [1.3, 0.75, 0.42]}
DISTANCE_BINS = (0.0, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.45)


def _parse(argv):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="FetchPush", help="the task of the dataset and evaluation")
    p.add_argument("--dataset", required=True, type=Path, help="offline data for the planner")
    p.add_argument("--low", nargs="+", default=[], type=Path, help="low-level checkpoints")
    p.add_argument("--transfer-low", nargs="*", default=[], type=Path)
    p.add_argument(
        "--scripted-reach",
        type=float,
        default=None,
        metavar="R",
        help="instead of checkpoints: the scripted push expert limited to goals within R m of "
        "the object (a stand-in low level; --seeds are then the planners' seeds)",
    )
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--transfer-task", default=None, help="e.g. 'FetchPush[action_scale=0.5]'")
    p.add_argument("--narrow-radius", type=float, default=0.1, help="the low level's goal radius")
    p.add_argument("--k", type=int, default=5, help="steps per planner subgoal")
    p.add_argument("--num-subgoals", type=int, default=8)
    p.add_argument("--replan-every", type=int, default=None, help="off: the paper")
    p.add_argument(
        "--max-step", type=float, default=None, help="cap subgoal spacing (m); off: the paper"
    )
    p.add_argument(
        "--advance",
        choices=("time", "reached"),
        default="time",
        help="next subgoal every --k steps (the paper) or once the current one is reached",
    )
    p.add_argument("--max-hold", type=int, default=None, help="with --advance reached")
    p.add_argument(
        "--planner-dir", type=Path, default=None, help="planner cache (default OUT/planners)"
    )
    p.add_argument("--planner-updates", type=int, default=10_000)
    p.add_argument("--planner-batch", type=int, default=512)
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--eval-seed", type=int, default=50_000)
    p.add_argument("--num-envs", type=int, default=2)
    p.add_argument("--gif-episodes", type=int, default=3, help="0: no GIF")
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    for path in [args.dataset, *args.low, *args.transfer_low]:
        if not path.exists():
            p.error(f"{path} does not exist")
    if bool(args.low) == (args.scripted_reach is not None):
        p.error("give either --low checkpoints or --scripted-reach")
    if args.transfer_low and not args.transfer_task:
        p.error("--transfer-low needs --transfer-task (the embodiment it was trained on)")
    if args.transfer_low and len(args.transfer_low) > len(args.low):
        p.error("give at most as many --transfer-low as --low controllers (one planner each)")
    if min(args.k, args.num_subgoals, args.episodes, args.planner_updates) < 1:
        p.error("--k, --num-subgoals, --episodes and --planner-updates must be positive")
    return args


class ReachLimited(TensorDictModuleBase):
    """The scripted push expert, acting only on goals within ``reach`` of the object.

    A stand-in for a narrow-goal controller whose reach is known exactly: it
    pushes like :class:`~torchrl_gofar.data.FetchPushExpert` when the goal is
    close, and holds still otherwise.
    """

    in_keys = ["observation", "achieved_goal", "desired_goal"]
    out_keys = ["action"]

    def __init__(self, reach: float) -> None:
        super().__init__()
        from torchrl_gofar.data import FetchPushExpert

        self.reach = reach
        self.expert = FetchPushExpert()

    def forward(self, td):
        td = self.expert(td)
        gap = torch.linalg.norm(td["desired_goal"] - td["achieved_goal"], dim=-1, keepdim=True)
        td["action"] = torch.where(gap > self.reach, torch.zeros_like(td["action"]), td["action"])
        return td


def initial_distances(task_name: str, episodes: int, seed: int, num_envs: int) -> torch.Tensor:
    """The goal's distance from the object at the start of each of ``evaluate``'s episodes.

    ``evaluate`` seeds round ``r`` with ``seed + r`` and resets; the same resets
    here reproduce its episodes' initial states.
    """
    task = get_task(task_name)
    env = make_env(task, num_envs=min(num_envs, episodes))
    copies = max(1, env.batch_size.numel())
    out = []
    try:
        for r in range(math.ceil(episodes / copies)):
            env.set_seed(seed + r)
            td = env.reset().reshape(-1)
            out.append(task.distance_fn(td["achieved_goal"], td["desired_goal"]))
    finally:
        env.close()
    return torch.cat(out)[:episodes]


def _planner(args, seed: int, dataset, log):
    from torchrl_gofar.planning import GoalPlanner, train_planner

    path = (args.planner_dir or args.out / "planners") / f"planner_s{seed}_k{args.k}.pt"
    if path.exists():
        planner = GoalPlanner.load(path)
        if (planner.k, planner.config.get("updates")) == (args.k, args.planner_updates):
            log(f"planner seed {seed}: {path} (cached)")
            return planner
        log(f"planner seed {seed}: {path} has other settings; retraining")
    start = time.perf_counter()
    planner, history = train_planner(
        dataset,
        k=args.k,
        updates=args.planner_updates,
        batch_size=args.planner_batch,
        seed=seed,
        num_subgoals=args.num_subgoals,
        progress=not args.no_progress,
        log=log,
    )
    history["train_seconds"] = round(time.perf_counter() - start, 1)
    planner.save(path)
    (path.with_suffix(".json")).write_text(json.dumps(history, indent=1))
    return planner


def _evaluate(args, condition: str, seed: int, policy_fn, task_name: str, log, **env_kwargs):
    from torchrl_gofar.evaluation import evaluate

    path = args.out / "evals" / f"{condition}_s{seed}.json"
    if path.exists():
        return json.loads(path.read_text())
    start = time.perf_counter()
    res = evaluate(
        policy_fn(),
        task_name,
        episodes=args.episodes,
        seed=args.eval_seed,
        num_envs=args.num_envs,
        progress=not args.no_progress,
        **env_kwargs,
    )
    record = {
        "condition": condition,
        "seed": seed,
        "task": task_name,
        "env_kwargs": {k: list(v) if isinstance(v, tuple) else v for k, v in env_kwargs.items()},
        "summary": res.summary(),
        "success": res.success.float().tolist(),
        "final_distance": res.final_distance.tolist(),
        "seconds": round(time.perf_counter() - start, 1),
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(record))
    s = record["summary"]
    log(
        f"{condition} seed {seed}: success {s['success_rate']:.2f}, final distance {s['final_distance']:.3f}"
    )
    return record


def _mean_std(values):
    t = torch.tensor(values, dtype=torch.float64)
    return float(t.mean()), float(t.std(unbiased=True)) if len(values) > 1 else 0.0


def _table(records, start_dist, narrow: float) -> str:
    lines = [
        f"| condition | seeds | success | final distance (m) | success, goals > {narrow:g} m "
        f"from the object | success, goals <= {narrow:g} m |",
        "|---|---|---|---|---|---|",
    ]
    for condition, text in CONDITIONS.items():
        rows = [r for r in records if r["condition"] == condition]
        if not rows:
            continue
        succ = [r["summary"]["success_rate"] for r in rows]
        dist = [r["summary"]["final_distance"] for r in rows]
        far, near = [], []
        for r in rows:
            d0 = start_dist.get(r["task"])
            ok = torch.tensor(r["success"])
            if d0 is None or condition == "low_narrow":
                far.append(float("nan"))
                near.append(float("nan"))
                continue
            far.append(float(ok[d0 > narrow].mean()))
            near.append(float(ok[d0 <= narrow].mean()))

        def cell(v):
            m, s = _mean_std(v)
            return "n/a" if math.isnan(m) else f"{m:.2f} ± {s:.2f}"

        lines.append(
            f"| {text} | {len(rows)} | {cell(succ)} | {cell(dist)} | {cell(far)} | {cell(near)} |"
        )
    return "\n".join(lines)


def _plot(records, start_dist, path: Path, narrow: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4))
    edges = torch.tensor(DISTANCE_BINS)
    mids = ((edges[1:] + edges[:-1]) / 2).tolist()
    for condition in ("low", "hierarchical", "transfer_low", "transfer_hierarchical"):
        rows = [r for r in records if r["condition"] == condition]
        if not rows:
            continue
        per_seed = []
        for r in rows:
            d0, ok = start_dist[r["task"]], torch.tensor(r["success"])
            which = torch.bucketize(d0, edges[1:-1])
            per_seed.append(
                [
                    float(ok[which == b].mean()) if (which == b).any() else math.nan
                    for b in range(len(mids))
                ]
            )
        t = torch.tensor(per_seed)
        mean = t.nanmean(0)
        std = torch.nan_to_num(t, nan=0.0).std(0) if len(rows) > 1 else torch.zeros_like(mean)
        style = "--" if condition.startswith("transfer") else "-"
        ax.plot(mids, mean, style, marker="o", label=f"{CONDITIONS[condition]} ({len(rows)} seeds)")
        ax.fill_between(mids, (mean - std).clamp(0, 1), (mean + std).clamp(0, 1), alpha=0.15)
    ax.axvline(narrow, color="grey", lw=0.8, ls=":")
    ax.text(narrow, 1.02, " low level's goal radius", fontsize=7, color="grey")
    ax.set_xlabel("initial object-goal distance (m)")
    ax.set_ylabel("success rate")
    ax.set_ylim(0, 1.05)
    ax.legend(fontsize=7, loc="center right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _subgoal_markers(td):
    import numpy as np

    subgoals = td.get(("hierarchy", "subgoals"), None)
    if subgoals is None:
        return []
    current = td.get("subgoal")
    marks = []
    for g in subgoals.reshape(-1, subgoals.shape[-1]):
        active = bool(torch.allclose(g, current.reshape(-1)))
        marks.append(
            {
                "pos": np.asarray(g, dtype=np.float64),
                "size": np.full(3, 0.018 if active else 0.012),
                # yellow: Fetch draws its own goal as a red sphere
                "rgba": np.array([1.0, 0.85, 0.0, 0.95 if active else 0.5]),
            }
        )
    return marks


def main(argv=None) -> dict:
    args = _parse(argv)
    torch.set_num_threads(args.threads)
    from torchrl_gofar.data import EpisodicDataset
    from torchrl_gofar.envs.fetch_variants import fetch_variant
    from torchrl_gofar.online import load_her_policy
    from torchrl_gofar.planning import HierarchicalPolicy

    args.out.mkdir(parents=True, exist_ok=True)

    def log(msg):
        print(msg, flush=True)

    task = get_task(args.task)
    narrow = fetch_variant(task.name, goal_radius=args.narrow_radius).name
    transfer = get_task(args.transfer_task).name if args.transfer_task else None
    dataset = EpisodicDataset.load(args.dataset)
    records = []

    def low_level(ckpt):
        if args.scripted_reach is not None:
            return lambda: ReachLimited(args.scripted_reach)
        return lambda: load_her_policy(ckpt)

    def hierarchical(planner, ckpt):
        return lambda: HierarchicalPolicy(
            planner,
            low_level(ckpt)(),
            num_subgoals=args.num_subgoals,
            steps_per_subgoal=args.k,
            replan_every=args.replan_every,
            max_step=args.max_step,
            advance=args.advance,
            max_hold=args.max_hold,
        )

    planners = {}
    lows = args.low if args.low else [None] * len(args.seeds)
    seeds = list(range(len(lows))) if args.low else list(args.seeds)
    transfer_lows = list(args.transfer_low)
    if args.scripted_reach is not None and transfer:
        transfer_lows = [None] * len(seeds)  # the same scripted controller on the other robot
    for seed, ckpt in zip(seeds, lows, strict=True):
        planners[seed] = planner = _planner(args, seed, dataset, log)
        low = low_level(ckpt)
        records.append(_evaluate(args, "low_narrow", seed, low, narrow, log))
        records.append(_evaluate(args, "low", seed, low, task.name, log))
        records.append(
            _evaluate(args, "hierarchical", seed, hierarchical(planner, ckpt), task.name, log)
        )
    for seed, ckpt in zip(seeds, transfer_lows, strict=False):
        records.append(_evaluate(args, "transfer_low", seed, low_level(ckpt), transfer, log))
        hier = hierarchical(planners[seed], ckpt)
        records.append(_evaluate(args, "transfer_hierarchical", seed, hier, transfer, log))

    start_dist = {
        name: initial_distances(name, args.episodes, args.eval_seed, args.num_envs)
        for name in {task.name, *([transfer] if transfer else [])}
    }
    table = _table(records, start_dist, args.narrow_radius)
    (args.out / "table.md").write_text(table + "\n")
    _plot(records, start_dist, args.out / "success_vs_distance.png", args.narrow_radius)
    gif = None
    if args.gif_episodes:
        from torchrl_gofar.envs.render import render_episodes, rendering_available

        if rendering_available():
            gif = render_episodes(
                hierarchical(planners[seeds[0]], lows[0])(),
                task.name,
                args.out / "planned_episodes.gif",
                episodes=args.gif_episodes,
                seed=args.eval_seed,
                markers=_subgoal_markers,
                fps=12,
                width=360,
                height=360,
                env_kwargs={"default_camera_config": CLOSE_CAMERA},
            )
        else:
            log("no OpenGL backend for MuJoCo: no GIF (see torchrl_gofar.envs.render)")
    summary = {
        "command": " ".join(["python", "recipes/plan_transfer.py", *(argv or sys.argv[1:])]),
        "dataset": str(args.dataset),
        "dataset_checksum": dataset.checksum,
        "low": [str(p) for p in args.low] or f"scripted push expert, reach {args.scripted_reach} m",
        "transfer_low": [str(p) for p in args.transfer_low],
        "transfer_task": transfer,
        "k": args.k,
        "num_subgoals": args.num_subgoals,
        "replan_every": args.replan_every,
        "max_step": args.max_step,
        "advance": args.advance,
        "max_hold": args.max_hold,
        "planner_updates": args.planner_updates,
        "episodes": args.episodes,
        "eval_seed": args.eval_seed,
        "results": [{k: r[k] for k in ("condition", "seed", "task", "summary")} for r in records],
        "gif": str(gif) if gif else None,
    }
    (args.out / "results.json").write_text(json.dumps(summary, indent=1))
    print(table)
    return summary


if __name__ == "__main__":
    main()
