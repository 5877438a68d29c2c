"""Collect an offline dataset (random, scripted expert, or an expert/random mixture).

The paper's recipes (appendix G.3):

    # FetchReach / D'ClawTurn: 1M random transitions
    python recipes/collect.py --task FetchReach --transitions 1000000 --out datasets/FetchReach-random-1M

    # Push / PickAndPlace: 10% expert + 90% random, sources not labeled
    python recipes/collect.py --task FetchPush --transitions 1000000 \\
        --mixture expert=0.1 random=0.9 --out datasets/FetchPush-mix-1M

    # the same with Gaussian action noise (std 0.2) on the scripted expert's part; the
    # random part is the same episodes as above (same seed, same part index)
    python recipes/collect.py --task FetchPickAndPlace --transitions 1000000 \\
        --mixture expert=0.1 random=0.9 --expert-noise 0.2 --out datasets/FetchPickAndPlace-mixnoise02-1M

The same command reproduces the same dataset checksum (whatever --workers,
and with ``--backend ray``: shards as Ray tasks on a cluster, ``--address``);
an interrupted run resumes from its finished shards (``<out>.shards``).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
from pathlib import Path

from torchrl_gofar.data import DatasetError, EpisodicDataset
from torchrl_gofar.envs import available_tasks, get_task
from torchrl_gofar.training.datasets import collect_composition


def _parse_mixture(items: list[str]) -> list[tuple[str, float]]:
    parts = []
    for item in items:
        name, _, frac = item.partition("=")
        if name not in ("random", "expert") or not frac:
            raise SystemExit(f"bad --mixture entry {item!r}: use expert=0.1 random=0.9")
        parts.append((name, float(frac)))
    if abs(sum(f for _, f in parts) - 1.0) > 1e-9:
        raise SystemExit("--mixture fractions must sum to 1")
    return parts


def _policy_problem(path: str, err: BaseException) -> str:
    """Why a ``--policy`` file cannot be used, in our words (never torch.load's text)."""
    text = str(err)
    if re.search(r"Unsupported global|GLOBAL|__reduce|not an allowed", text):
        return (
            "it holds objects other than tensors and plain data, so it was refused: loading "
            "it could run code"
        )
    if isinstance(err, ValueError) and "is not a readable" in text:
        return "it is truncated or damaged"
    if isinstance(err, ValueError):  # the checkpoint reader's own one-line reasons
        reason = text.splitlines()[0].removeprefix(path).lstrip(": ").rstrip(".")[:200]
        return f"it {reason}" if reason.startswith("is ") else reason
    return f"its networks do not match its config ({type(err).__name__})"


def _checked_policy(path: str):
    """A :class:`HERPolicyFactory` for ``path``, once the checkpoint has loaded here: a bad
    file is one line now instead of a traceback in every collection worker."""
    from torchrl_gofar.online import HERPolicyFactory, load_her_policy

    try:
        load_her_policy(path)
    except (
        ValueError,
        KeyError,
        TypeError,
        RuntimeError,
        OSError,
        AttributeError,
        EOFError,
        IndexError,
    ) as err:
        sys.exit(
            f"error: --policy {path} is not a usable checkpoint of recipes/train_her_expert.py "
            f"({_policy_problem(path, err)})."
        )
    return HERPolicyFactory(path)


def _out_problem(out: Path) -> str | None:
    """Why ``--out`` cannot be written, said of the path given (before anything is collected)."""
    ancestor = out.absolute().parent
    while not ancestor.exists():
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        return f"cannot write --out {out}: {ancestor} is not a directory"
    if not os.access(ancestor, os.W_OK | os.X_OK):
        return f"cannot write --out {out}: {ancestor} is not writable"
    return None


def _in_work_dirs(out: Path, filename: object) -> bool:
    """Whether ``filename`` lies in the work directories kept beside ``--out`` while collecting
    (``OUT.shards``, and ``.OUT.<part>`` for a mixture's parts)."""
    name = (
        Path(os.fspath(filename)).absolute() if isinstance(filename, (str, os.PathLike)) else None
    )
    out = out.absolute()
    return name is not None and any(
        part.name.startswith((f"{out.name}.shards", f".{out.name}."))
        for part in (name, *name.parents)
        if part.parent == out.parent
    )


def main(argv: list[str] | None = None) -> EpisodicDataset:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", required=True, help=f"one of {', '.join(available_tasks())}")
    parser.add_argument(
        "--policy",
        default="random",
        help="random, expert (the task's scripted expert) or a checkpoint of "
        "recipes/train_her_expert.py (a .pt path)",
    )
    parser.add_argument(
        "--mixture",
        nargs="+",
        default=None,
        help="e.g. expert=0.1 random=0.9 (expert = --policy when it is a checkpoint)",
    )
    parser.add_argument(
        "--expert-noise",
        type=float,
        default=0.0,
        metavar="SIGMA",
        help="Gaussian action noise (std) on the scripted expert, e.g. for a mixture whose "
        "expert part varies like a trained agent's; recorded in the dataset's metadata",
    )
    size = parser.add_mutually_exclusive_group(required=True)
    size.add_argument("--transitions", type=int)
    size.add_argument("--episodes", type=int)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=None, help="default: all CPU cores")
    parser.add_argument("--shard-episodes", type=int, default=50)
    parser.add_argument("--out", required=True, type=Path)
    parser.add_argument("--overwrite", action="store_true")
    parser.add_argument(
        "--backend",
        choices=["local", "ray"],
        default="local",
        help="local: --workers processes; ray: one Ray task per shard (docs/distributed.md)",
    )
    parser.add_argument("--address", default=None, help="Ray cluster: auto, ray://HOST:10001, ...")
    args = parser.parse_args(argv)
    if args.backend == "ray":
        from torchrl_gofar._ray import RayNotInstalledError, init_ray

        try:
            init_ray(args.address)
        except RayNotInstalledError as err:
            sys.exit(f"error: {err}")
    for flag, value, low in (
        ("--transitions", args.transitions, 1),
        ("--episodes", args.episodes, 1),
        ("--shard-episodes", args.shard_episodes, 1),
        ("--workers", args.workers, 0),
    ):
        if value is not None and value < low:
            parser.error(f"{flag} must be >= {low}, got {value}")
    try:
        task = get_task(args.task)
    except ValueError as err:  # lists the registered tasks
        parser.error(str(err))
    policy = args.policy
    if args.expert_noise < 0:
        parser.error(f"--expert-noise must be >= 0, got {args.expert_noise}")
    uses_expert = policy == "expert" or (args.mixture and policy == "random")
    if args.expert_noise and not uses_expert:
        parser.error("--expert-noise is for the scripted expert (--policy expert or --mixture)")
    expert = f"expert:noise={args.expert_noise:g}" if args.expert_noise else "expert"
    if policy == "expert":
        policy = expert
    if policy not in ("random", expert):
        if not Path(policy).is_file():
            sys.exit(f"--policy must be random, expert or an existing checkpoint, got {policy!r}")
        policy = _checked_policy(policy)
    episodes = args.episodes or -(-args.transitions // task.max_steps)
    if args.out.exists() and not args.overwrite:
        sys.exit(f"{args.out} exists: pass --overwrite to replace it")
    if (problem := _out_problem(args.out)) is not None:
        sys.exit(f"error: {problem}")
    mixture = dict(_parse_mixture(args.mixture)) if args.mixture else {"random": 1.0}
    if not args.mixture and policy != "random":
        mixture = {"policy": 1.0}
    # same seeds and mixing as the training recipe's self-collected datasets
    try:
        collect_composition(
            task.name,
            mixture,
            num_episodes=episodes,
            path=args.out,
            seed=args.seed,
            num_workers=args.workers,
            shard_episodes=args.shard_episodes,
            overwrite=args.overwrite,
            backend=args.backend,
            policies={
                "policy": policy,
                # a checkpoint or a noisy script for the mixture's expert part (else its name)
                **({"expert": policy} if not isinstance(policy, str) else {}),
                **({"expert": expert} if isinstance(policy, str) and args.expert_noise else {}),
            },
        )
    except OSError as err:  # said of --out, not of the work directories beside it
        if err.strerror is None or not _in_work_dirs(args.out, err.filename):
            raise
        raise OSError(err.errno, f"cannot write --out {args.out}: {err.strerror}") from None
    ds = EpisodicDataset.load(args.out, task=task.name)
    print(
        json.dumps({"path": str(args.out), "checksum": ds.checksum, **ds.episode_stats()}, indent=2)
    )
    return ds


if __name__ == "__main__":
    try:
        main()
    except (DatasetError, OSError) as err:
        sys.exit(f"error: {err}")  # one line: what went wrong and what to do
