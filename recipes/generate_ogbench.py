"""Generate an OGBench dataset with OGBench's own scripted oracles.

    # 100K play transitions (100 episodes of 1000 steps) for cube-single,
    # plus the same data as an OGBench-format .npz
    python recipes/generate_ogbench.py --task OGBench-cube-single --transitions 100000 \\
        --out datasets/cube-play-100k --npz datasets/cube-play-100k.npz --seed 0

The same command reproduces the same dataset checksum (whatever --workers).
See docs/data.md, "Generating OGBench datasets".
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from torchrl_gofar.data import EpisodicDataset
from torchrl_gofar.data.ogbench_generate import (
    DATASET_TYPES,
    PLAY_EPISODE_LENGTH,
    generate_ogbench_dataset,
    play_stats,
)
from torchrl_gofar.envs.ogbench_tasks import OGBENCH_TASKS


def main(argv: list[str] | None = None) -> EpisodicDataset:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", required=True, choices=OGBENCH_TASKS)
    parser.add_argument("--transitions", required=True, type=int)
    parser.add_argument("--out", type=Path, default=None, help="EpisodicDataset directory")
    parser.add_argument("--npz", type=Path, default=None, help="also write an OGBench .npz")
    parser.add_argument("--no-npz-state", action="store_true", help="omit qpos/qvel/button_states")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--dataset-type", default="play", choices=DATASET_TYPES)
    parser.add_argument("--noise", type=float, default=None, help="default: 0.1 play, 0.2 noisy")
    parser.add_argument("--episode-length", type=int, default=PLAY_EPISODE_LENGTH)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--overwrite", action="store_true")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    if args.out is None and args.npz is None:
        parser.error("give --out and/or --npz")
    for out in (args.out, args.npz):
        if out is not None and out.exists() and not args.overwrite:
            sys.exit(f"{out} exists: pass --overwrite to replace it")
    ds = generate_ogbench_dataset(
        args.task,
        num_transitions=args.transitions,
        seed=args.seed,
        dataset_type=args.dataset_type,
        noise=args.noise,
        episode_length=args.episode_length,
        path=args.out,
        npz_path=args.npz,
        npz_state=not args.no_npz_state,
        num_workers=args.workers,
        overwrite=args.overwrite,
        progress=not args.no_progress,
    )
    seconds = ds.metadata["generation_seconds"]
    summary = {
        "task": args.task,
        "dataset_type": args.dataset_type,
        "transitions": len(ds),
        "episodes": ds.num_episodes,
        "seconds": seconds,
        "transitions_per_s": round(len(ds) / max(seconds, 1e-9)),
        "workers": ds.metadata["workers"],
        "checksum": ds.checksum or ds.compute_checksum(),
        "subtasks": ds.metadata["source"]["subtasks"],
        "discarded_episodes": ds.metadata["source"]["discarded_episodes"],
        "play_stats": play_stats(ds),
        "out": str(args.out) if args.out else None,
        "npz": str(args.npz) if args.npz else None,
    }
    print(json.dumps(summary, indent=2))
    return ds


if __name__ == "__main__":
    main()
