"""Train a DDPG+HER expert online and report its success (see docs/online_her.md).

    # FetchSlide / HandReach have no scripted expert: train one
    python recipes/train_her_expert.py --task FetchSlide --minutes 60 --out experts/FetchSlide.pt

    # or a fixed budget of env steps (5000 steps = one HER "epoch" of 50 cycles)
    python recipes/train_her_expert.py --task FetchReach --steps 5000 --out experts/FetchReach.pt

    # a long run in chunks: the training state is saved every 50k env steps and at the
    # end of each call; the same command continues it (until --steps in all)
    python recipes/train_her_expert.py --task FetchPush --steps 2000000 --minutes 60 \
        --state-every 50000 --resume --out runs/her_experts/FetchPush/expert.pt

    # without the training state (a fresh machine), warm-start from a saved checkpoint:
    # its networks and normaliser, an empty buffer, fresh Adam, counters from 0
    python recipes/train_her_expert.py --task FetchPush --steps 2000000 --minutes 60 \
        --init-from docs/results/her_expert_FetchPush_2026-12-25/expert.pt \
        --state-every 50000 --resume --out runs/her_experts/FetchPush/expert.pt

The updates are compiled and run in bf16 by default (``--no-compile``,
``--precision fp32`` for the eager float32 step); the exploration episodes
are stepped directly on the gymnasium envs where the task allows it
(``--collector``). See docs/online_her.md for what each costs.

The checkpoint (``--out``) is rewritten at every evaluation and at the end; the
one with the best evaluation success so far is kept next to it as
``<stem>.best.pt``. At the end both are evaluated on ``--final-episodes``
fresh episodes (deterministic actor, seeds disjoint from the periodic
evaluations) and the results are printed (one JSON line each as well).
Load an expert with ``torchrl_gofar.online.load_her_policy(path)`` or
collect data with it via ``HERPolicyFactory(path)``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

from torchrl_gofar.envs import available_tasks, get_task
from torchrl_gofar.envs.fetch_variants import fetch_variant
from torchrl_gofar.evaluation import evaluate
from torchrl_gofar.online import load_her_checkpoint, load_her_policy, train_ddpg_her


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", required=True, help=f"one of {', '.join(available_tasks())}")
    parser.add_argument("--out", required=True, type=Path, help="checkpoint path (.pt)")
    parser.add_argument("--minutes", type=float, default=None, help="wall-clock budget")
    parser.add_argument(
        "--goal-radius",
        type=float,
        nargs="+",
        default=None,
        metavar="R",
        help="R_MAX or R_MIN R_MAX (m): goals from that ring around the object's initial "
        "position (Fetch object tasks; the narrow low-level controller of appendix G.4)",
    )
    parser.add_argument("--action-scale", type=float, default=None, help="Fetch variant")
    parser.add_argument("--object-friction", type=float, default=None, help="Fetch variant")
    budget = parser.add_mutually_exclusive_group()
    budget.add_argument("--steps", type=int, default=None, help="env steps")
    budget.add_argument("--epochs", type=int, default=None, help="epochs of 50 cycles")
    parser.add_argument("--num-envs", type=int, default=2)
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--updates-per-cycle", type=int, default=40)
    parser.add_argument(
        "--target-update-every",
        type=int,
        default=None,
        help="updates between soft target updates (default: once per cycle, HER's)",
    )
    parser.add_argument("--buffer-size", type=int, default=1_000_000)
    parser.add_argument("--relabel-ratio", type=float, default=0.8)
    parser.add_argument("--gamma", type=float, default=0.98)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--tau", type=float, default=0.05, help="1 - polyak")
    parser.add_argument("--noise", type=float, default=0.2)
    parser.add_argument("--random-eps", type=float, default=0.3)
    parser.add_argument("--action-l2", type=float, default=1.0)
    parser.add_argument("--hidden", type=int, nargs="+", default=[256, 256, 256])
    parser.add_argument("--eval-every", type=int, default=5000, help="env steps")
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--final-episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument(
        "--compile",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="compile each update whole (a minute of compilation at the start)",
    )
    parser.add_argument("--precision", choices=("fp32", "bf16"), default="bf16")
    parser.add_argument("--collector", choices=("auto", "gym", "torchrl"), default="auto")
    parser.add_argument(
        "--state-every",
        type=int,
        default=None,
        help="save the resumable training state (<stem>.state.pt) every this many env steps",
    )
    parser.add_argument(
        "--resume", action="store_true", help="continue from <stem>.state.pt if it exists"
    )
    parser.add_argument(
        "--init-from",
        type=Path,
        default=None,
        metavar="CKPT",
        help="start from this checkpoint's actor, critic and normaliser (targets copied, "
        "buffer empty, Adam fresh): e.g. continue a committed expert on a fresh machine",
    )
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    task = get_task(args.task)  # clear error listing the tasks
    variant = {
        "goal_radius": args.goal_radius and tuple(args.goal_radius),
        "action_scale": args.action_scale,
        "object_friction": args.object_friction,
    }
    if any(v is not None for v in variant.values()):
        if args.goal_radius is not None and len(args.goal_radius) not in (1, 2):
            parser.error("--goal-radius takes R_MAX or R_MIN R_MAX")
        if variant["goal_radius"] is not None and len(variant["goal_radius"]) == 1:
            variant["goal_radius"] = variant["goal_radius"][0]
        try:
            task = fetch_variant(task.name, **variant)
        except ValueError as err:
            parser.error(str(err))
    if args.minutes is None and args.steps is None and args.epochs is None:
        parser.error("give --minutes, --steps or --epochs")
    torch.set_num_threads(args.threads)

    start = time.perf_counter()
    _, history = train_ddpg_her(
        task.name,
        total_steps=args.steps,
        epochs=args.epochs,
        max_minutes=args.minutes,
        num_envs=args.num_envs,
        batch_size=args.batch_size,
        updates_per_cycle=args.updates_per_cycle,
        target_update_every=args.target_update_every,
        buffer_size=args.buffer_size,
        relabel_ratio=args.relabel_ratio,
        gamma=args.gamma,
        lr=args.lr,
        tau=args.tau,
        noise=args.noise,
        random_eps=args.random_eps,
        action_l2=args.action_l2,
        hidden=tuple(args.hidden),
        eval_every=args.eval_every,
        eval_episodes=args.eval_episodes,
        seed=args.seed,
        checkpoint_path=args.out,
        progress=not args.no_progress,
        compile=args.compile,
        precision=args.precision,
        collector=args.collector,
        resume=args.resume,
        state_every=args.state_every,
        init_from=args.init_from,
    )
    train_s = time.perf_counter() - start
    print(
        f"trained {task.name}: {history['env_steps'][-1]} env steps, "
        f"{history['updates'][-1]} updates ({history['wall_s'][-1] / 60:.1f} min in all; "
        f"this call {train_s / 60:.1f} min)"
    )
    for step, success in zip(history["env_steps"], history["success_rate"], strict=True):
        print(f"  eval at {step:>8d} steps: success {success:.2f}")

    results = {}
    best = args.out.with_name(f"{args.out.stem}.best{args.out.suffix}")
    final_seed = args.seed + 2_000_003  # disjoint from the periodic evaluations' seeds
    for name, path in (("final", args.out), ("best", best)):
        if not path.exists():
            continue
        res = evaluate(
            load_her_policy(path), task.name, episodes=args.final_episodes, seed=final_seed
        )
        summary = res.summary()
        results[name] = summary
        print(
            f"{name} checkpoint {path} (at {load_her_checkpoint(path)['extra']['env_steps']} steps): {res}"
        )
        saved = load_her_checkpoint(path)["extra"]  # when this checkpoint was taken
        record = {
            "task": task.name,
            "checkpoint": str(path),
            "env_steps": saved["env_steps"],
            "updates": saved["updates"],
            "train_minutes": round(train_s / 60, 2),
            "episodes": args.final_episodes,
            "seed": final_seed,
            **{k: round(v, 4) for k, v in summary.items() if k != "episodes"},
        }
        print(json.dumps(record))
    return results


if __name__ == "__main__":
    main()
