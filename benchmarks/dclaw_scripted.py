"""Success rate of the scripted D'ClawTurn expert (and of random actions) over many seeds.

    python benchmarks/dclaw_scripted.py --episodes 200
    python benchmarks/dclaw_scripted.py --episodes 200 --noise 0.1

Episode ``i`` resets with ``seed=i`` (random actions: ``action_space.seed(i)``).
Success is the final step's ``is_success`` (as the paper evaluates); "ever"
counts episodes that reach the goal at any step; distance is the final
absolute wrapped angle error (rad); return is ``sum_t 0.98^t (r_t + 1)``.
The envs of a batch run in lockstep so that the policy is called once per
step for the whole batch.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from torchrl_gofar.envs.dclaw import DClawTurnEnv, dclaw_scripted_policy


def evaluate(policy: str, episodes: int, *, noise: float = 0.0, batch: int = 50, gamma=0.98):
    """Run ``episodes`` episodes (seeds ``0..episodes-1``); return a dict of metrics."""
    final_success, ever, distance, returns = [], [], [], []
    gen = torch.Generator().manual_seed(0)
    for start in range(0, episodes, batch):
        seeds = list(range(start, min(start + batch, episodes)))
        envs = [DClawTurnEnv() for _ in seeds]
        obs = [env.reset(seed=s)[0] for env, s in zip(envs, seeds, strict=True)]
        for env, s in zip(envs, seeds, strict=True):
            env.action_space.seed(s)
        reached = np.zeros(len(seeds), dtype=bool)
        ret = np.zeros(len(seeds))
        for t in range(envs[0].max_episode_steps):
            if policy == "scripted":
                o = torch.from_numpy(np.stack([x["observation"] for x in obs]))
                g = torch.from_numpy(np.stack([x["desired_goal"] for x in obs]))
                actions = dclaw_scripted_policy(o, g, noise_std=noise, generator=gen).numpy()
            else:
                actions = [env.action_space.sample() for env in envs]
            infos = []
            for i, (env, a) in enumerate(zip(envs, actions, strict=True)):
                obs[i], r, _, _, info = env.step(a)
                ret[i] += gamma**t * (r + 1.0)
                infos.append(info)
            reached |= np.array([info["is_success"] for info in infos])
        final_success += [info["is_success"] for info in infos]
        distance += [info["angle_error"] for info in infos]
        ever += reached.tolist()
        returns += ret.tolist()
        for env in envs:
            env.close()
    return {
        "episodes": episodes,
        "success": float(np.mean(final_success)),
        "ever": float(np.mean(ever)),
        "distance": float(np.mean(distance)),
        "return": float(np.mean(returns)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--noise", type=float, default=0.0, help="scripted action noise std")
    parser.add_argument("--skip-random", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(1)
    policies = ["scripted"] + ([] if args.skip_random else ["random"])
    for policy in policies:
        t0 = time.perf_counter()
        m = evaluate(policy, args.episodes, noise=args.noise if policy == "scripted" else 0.0)
        label = f"{policy} (noise {args.noise})" if policy == "scripted" else policy
        print(
            f"{label:>22}: success {m['success']:.3f}  ever {m['ever']:.3f}  "
            f"final distance {m['distance']:.3f} rad  return {m['return']:.2f}  "
            f"({m['episodes']} seeds, {time.perf_counter() - t0:.1f} s)"
        )


if __name__ == "__main__":
    main()
