"""Quickstart: offline GoFAR on a 2-D point-mass goal-reaching task, on CPU.

This is the README's main job until the full recipes exist. It shows the
losses working together in a plain TorchRL-style loop:

1. collect an offline dataset with uniformly random actions (no expert data);
2. train the goal discriminator (reward R = log p(s; g) / d^O(s; g), C.1),
   the GoFAR value dual and the f-advantage-regression actor at the same time,
   as the public code does;
3. evaluate the deterministic actor against the random behaviour policy with
   the paper's three metrics.

The point mass is a toy stand-in for FetchReach (same 50-step episodes,
5 cm-style success radius scaled to the arena): position x in [-1, 1]^2,
action a in [-1, 1]^2, x' = clip(x + 0.1 a), success when ||x - g|| <= 0.1.

    python recipes/quickstart.py                 # defaults: ~90 s on 2 idle CPU cores

Measured with the defaults (seed 0): GoFAR success 0.893 +- 0.309, final
distance 0.064, discounted return 17.7 over 1000 evaluation episodes; the
random behaviour policy: 0.002, 1.086, 0.19. With ``--divergence chi2`` (the
exact conjugate) the same run reached only 0.313 (see docs/gofar_loss.md).
    python recipes/quickstart.py --updates 500   # a quicker look
"""

from __future__ import annotations

import argparse
import time

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.objectives import SoftUpdate
from tqdm import tqdm

from torchrl_gofar.objectives import (
    GoalDiscriminatorLoss,
    GoalDiscriminatorReward,
    GoFARLoss,
    make_goal_discriminator,
)

STEP, RADIUS, HORIZON = 0.1, 0.1, 50


def step(x: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
    return (x + STEP * a.clamp(-1, 1)).clamp(-1, 1)


def collect_random(episodes: int, generator: torch.Generator) -> TensorDict:
    """Random-action episodes, flattened to transitions with their episode's s0."""
    x0 = torch.rand(episodes, 2, generator=generator) * 2 - 1
    goal = torch.rand(episodes, 2, generator=generator) * 2 - 1
    actions = torch.rand(episodes, HORIZON, 2, generator=generator) * 2 - 1
    states = [x0]
    for t in range(HORIZON):  # a loop over time steps, vectorised over episodes
        states.append(step(states[-1], actions[:, t]))
    states = torch.stack(states, 1)  # [E, T + 1, 2]
    goal_t = goal[:, None].expand(-1, HORIZON, -1)
    false = torch.zeros(episodes, HORIZON, 1, dtype=torch.bool)
    data = TensorDict(
        {
            "observation": states[:, :-1],
            "achieved_goal": states[:, :-1],
            "desired_goal": goal_t,
            "action": actions,
            "next": {
                "observation": states[:, 1:],
                "achieved_goal": states[:, 1:],
                "desired_goal": goal_t,
                "done": false,
                "terminated": false,
            },
            "initial": {
                "observation": x0[:, None].expand(-1, HORIZON, -1),
                "desired_goal": goal_t,
            },
        },
        [episodes, HORIZON],
    )
    return data.reshape(-1)


class GoalMLP(nn.Module):
    """3 x 256 ReLU MLP over [observation, goal] (the paper's architecture)."""

    def __init__(self, out_dim: int, tanh: bool = False, width: int = 256):
        super().__init__()
        layers: list[nn.Module] = [nn.Linear(4, width), nn.ReLU()]
        layers += [nn.Linear(width, width), nn.ReLU(), nn.Linear(width, width), nn.ReLU()]
        layers.append(nn.Linear(width, out_dim))
        if tanh:
            layers.append(nn.Tanh())
        self.net = nn.Sequential(*layers)

    def forward(self, obs: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([obs, goal], -1))


@torch.no_grad()
def evaluate(policy, episodes: int, gamma: float, generator: torch.Generator) -> dict:
    """Discounted return sum_t gamma^t (r_t + 1), final distance, final success."""
    x = torch.rand(episodes, 2, generator=generator) * 2 - 1
    goal = torch.rand(episodes, 2, generator=generator) * 2 - 1
    ret = torch.zeros(episodes)
    for t in range(HORIZON):
        x = step(x, policy(x, goal))
        reward = -((x - goal).norm(dim=-1) > RADIUS).float()  # {-1, 0}, as Fetch
        ret += gamma**t * (reward + 1)
    dist = (x - goal).norm(dim=-1)
    success = (dist <= RADIUS).float()
    return {
        "discounted_return": (ret.mean().item(), ret.std().item()),
        "final_distance": (dist.mean().item(), dist.std().item()),
        "success_rate": (success.mean().item(), success.std().item()),
    }


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=2000, help="random episodes in the dataset")
    parser.add_argument("--updates", type=int, default=3000)
    parser.add_argument("--batch-size", type=int, default=512)
    parser.add_argument("--gamma", type=float, default=0.98)
    parser.add_argument("--eval-episodes", type=int, default=1000)
    parser.add_argument("--width", type=int, default=256)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--divergence", default="chi2_paper", help="any registered f-divergence")
    args = parser.parse_args(argv)
    if min(args.episodes, args.updates, args.batch_size, args.eval_episodes) <= 0:
        parser.error("--episodes, --updates, --batch-size and --eval-episodes must be positive")
    if not 0 < args.gamma < 1:
        parser.error("--gamma must lie in (0, 1)")

    torch.manual_seed(args.seed)
    gen = torch.Generator().manual_seed(args.seed)
    data = collect_random(args.episodes, gen)
    print(f"offline dataset: {data.numel()} random-action transitions")

    keys = ["observation", "desired_goal"]
    actor = TensorDictModule(GoalMLP(2, tanh=True, width=args.width), keys, ["action"])
    value = TensorDictModule(GoalMLP(1, width=args.width), keys, ["state_value"])
    discriminator = make_goal_discriminator(goal_dim=2)
    disc_loss = GoalDiscriminatorLoss(discriminator, gradient_penalty_coeff=0.01)
    reward = GoalDiscriminatorReward(discriminator)  # R(s_t; g) from the current achieved goal
    loss = GoFARLoss(actor, value, divergence=args.divergence, delay_value=True)
    loss.make_value_estimator(gamma=args.gamma)
    target_updater = SoftUpdate(loss, tau=0.05)
    optim = torch.optim.Adam(loss.parameters(), lr=5e-4)
    disc_optim = torch.optim.Adam(disc_loss.parameters(), lr=5e-4)

    start = time.perf_counter()
    bar = tqdm(range(args.updates), desc="GoFAR", unit="upd", mininterval=1.0)
    for it in bar:
        batch = data[torch.randint(data.numel(), (args.batch_size,), generator=gen)]
        d_out = disc_loss(batch)
        disc_optim.zero_grad()
        (d_out["loss_discriminator"] + d_out["loss_gradient_penalty"]).backward()
        disc_optim.step()

        out = loss(reward(batch))
        optim.zero_grad()
        (out["loss_value"] + out["loss_actor"]).backward()
        optim.step()
        target_updater.step()
        if it % 200 == 0:
            bar.set_postfix(
                v=f"{out['value_mean'].item():.2f}",
                w0=f"{out['weight_zero_fraction'].item():.2f}",
                acc=f"{d_out['accuracy_negative'].item():.2f}",
            )
    elapsed = time.perf_counter() - start

    def gofar_policy(x, g):
        return actor(TensorDict({"observation": x, "desired_goal": g}, x.shape[:1]))["action"]

    def random_policy(x, g):
        return torch.rand(x.shape, generator=gen) * 2 - 1

    results = {
        "GoFAR": evaluate(gofar_policy, args.eval_episodes, args.gamma, gen),
        "random (behaviour)": evaluate(random_policy, args.eval_episodes, args.gamma, gen),
    }
    print(
        f"\n{args.updates} updates of batch {args.batch_size} in {elapsed:.0f} s "
        f"({args.updates / elapsed:.1f} updates/s); {args.eval_episodes} evaluation episodes\n"
    )
    print(f"{'policy':<20} {'discounted return':>20} {'final distance':>18} {'success rate':>16}")
    for name, m in results.items():
        cells = [f"{m[k][0]:.3f} ± {m[k][1]:.3f}" for k in m]
        print(f"{name:<20} {cells[0]:>20} {cells[1]:>18} {cells[2]:>16}")
    return results


if __name__ == "__main__":
    main()
