"""Measure the FetchSlide expert's strike: command -> release speed and direction, decel.

    python benchmarks/fetchslide_calibration.py                       # 16 seeds per command
    python benchmarks/fetchslide_calibration.py --seeds 64 --seed0 400  # the table's data
    python benchmarks/fetchslide_calibration.py --commands 0.5 1.0

For each command, ``FetchSlideExpert(fixed_command=c)`` strikes the puck once.
Episodes run 85 steps so that the puck comes to rest. Episode ``i`` resets
with ``seed=seed0 + i``. The strike is the first step at which the puck goes
from rest to faster than 0.03 m/s. Its *release velocity* is the velocity whose
pyramidal-friction slide (``stop_displacement``) matches the puck's measured
rest displacement. The table lists the release speed (the module's
``SPEED_TABLE`` column) and how far the release direction is off the planned
strike direction.

The deceleration is fitted from the same slides. The pyramidal law says
``|vx + vy|`` and ``|vx - vy|`` each fall by ``decel * dt`` per step while
they exceed 0.1 m/s, so the fit is the median of those per-step drops.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from torchrl_gofar.data.experts.fetch_slide import DT, FetchSlideExpert, release_velocity
from torchrl_gofar.envs.gym_robotics import RAW_FACTORIES

COMMANDS = (0.2, 0.3, 0.35, 0.4, 0.45, 0.5, 0.6, 0.65, 0.7, 0.75, 0.8, 0.85, 0.9, 0.95, 1.0)


def rollout(policy: FetchSlideExpert, envs: list, seeds: list[int], steps: int) -> np.ndarray:
    """Observations ``[len(seeds), steps + 1, 25]`` and goals of lockstep episodes."""
    obs = [env.reset(seed=s)[0] for env, s in zip(envs, seeds, strict=False)]
    goals = torch.from_numpy(np.stack([o["desired_goal"] for o in obs])).float()
    trajectory = [np.stack([o["observation"] for o in obs])]
    for _ in range(steps):
        o = torch.from_numpy(trajectory[-1]).float()
        action = policy.act(o, goals).clamp(-1, 1).numpy()
        obs = [env.step(a)[0] for env, a in zip(envs, action, strict=False)]
        trajectory.append(np.stack([x["observation"] for x in obs]))
    return np.stack(trajectory, 1), goals


def strike_outcome(policy: FetchSlideExpert, traj: np.ndarray, goal: torch.Tensor):
    """``(release speed, direction error in degrees, per-step |u|,|w| drops)`` or None."""
    v = (traj[:, 14:16] + traj[:, 20:22]) / DT
    speed = np.linalg.norm(v, axis=1)
    hits = np.flatnonzero((speed[1:] > 0.03) & (speed[:-1] <= 0.03))
    if not len(hits):
        return None
    t = hits[0] + 1
    rest = t + 1
    while rest < len(traj) - 1 and speed[rest] > 0.003:
        rest += 1
    plan = policy.plan(torch.from_numpy(traj[t - 1 : t]).float(), goal[None])
    n = plan["direction"][0].numpy()
    release = release_velocity(torch.from_numpy(traj[rest, 3:5] - traj[t - 1, 3:5])).numpy()
    error = np.degrees(np.arctan2(release[1], release[0]) - np.arctan2(n[1], n[0]))
    error = (error + 180) % 360 - 180
    uw = np.abs(np.stack([v[:, 0] + v[:, 1], v[:, 0] - v[:, 1]], 1))[t + 2 : rest]
    drops = (uw[:-1] - uw[1:])[(uw[:-1] > 0.1) & (uw[1:] > 0.1)]
    return float(np.linalg.norm(release)), float(error), drops


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--commands", nargs="+", type=float, default=list(COMMANDS))
    parser.add_argument("--seeds", type=int, default=16)
    parser.add_argument("--seed0", type=int, default=400)
    parser.add_argument("--steps", type=int, default=85)
    args = parser.parse_args()
    torch.set_num_threads(1)
    envs = [RAW_FACTORIES["FetchSlide"]() for _ in range(min(args.seeds, 16))]
    seeds = list(range(args.seed0, args.seed0 + args.seeds))
    print(f"{args.seeds} strikes per command, seeds {seeds[0]}-{seeds[-1]}\n")
    print("| command | strikes | release speed (m/s) | direction error (deg) |")
    print("|---:|---:|---:|---:|")
    all_drops = []
    for command in args.commands:
        policy = FetchSlideExpert(fixed_command=command)
        speeds, errors = [], []
        for i in range(0, len(seeds), len(envs)):
            batch = seeds[i : i + len(envs)]
            trajs, goals = rollout(policy, envs[: len(batch)], batch, args.steps)
            for traj, goal in zip(trajs, goals, strict=True):
                out = strike_outcome(policy, traj, goal)
                if out is not None:
                    speeds.append(out[0])
                    errors.append(out[1])
                    all_drops.append(out[2])
        s, e = np.array(speeds), np.array(errors)
        if not len(s):
            print(f"| {command:.2f} | 0 | - | - |", flush=True)
            continue
        print(
            f"| {command:.2f} | {len(s)} | {s.mean():.3f} ± {s.std():.3f} "
            f"| {e.mean():.2f} ± {e.std():.2f} |",
            flush=True,
        )
    drops = np.concatenate(all_drops) if all_drops else np.zeros(0)
    if len(drops):
        print(f"\ndeceleration: {np.median(drops) / DT:.3f} m/s^2 (median of {len(drops)} drops)")
    for env in envs:
        env.close()


if __name__ == "__main__":
    main()
