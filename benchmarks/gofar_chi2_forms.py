"""Smoke-scale comparison of GoFAR's chi^2 forms on an offline dataset (see docs/gofar_loss.md).

    python benchmarks/gofar_chi2_forms.py --dataset datasets/FetchReach-random-1M --divergence chi2
    python benchmarks/gofar_chi2_forms.py --dataset datasets/FetchReach-random-1M --divergence chi2_paper

GoFAR as in the public code at smoke scale: discriminator reward of the current
achieved goal, no relabeling (the relabel transform with ratio 0 only adds the
episodes' initial states), target value network updated every 20 updates with
polyak 0.95, 3x256 networks with dataset normalisation, batch 512, Adam 5e-4.
This is a sanity check, not a result of record (the paper trains 400k updates).
"""

from __future__ import annotations

import argparse
import time

import torch
from torchrl.objectives import SoftUpdate

from torchrl_gofar.data import EpisodicDataset, HindsightRelabel
from torchrl_gofar.evaluation import evaluate
from torchrl_gofar.networks import make_actor, make_value, normalizers_from_dataset
from torchrl_gofar.objectives import (
    GoalDiscriminatorLoss,
    GoalDiscriminatorReward,
    GoFARLoss,
    make_goal_discriminator,
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", required=True)
    parser.add_argument("--divergence", default="chi2_paper")
    parser.add_argument("--updates", type=int, default=2000)
    parser.add_argument("--batch-size", type=int, default=512)
    parser.add_argument("--eval-episodes", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(args.seed)

    ds = EpisodicDataset.load(args.dataset)
    task = ds.task
    rb = ds.to_replay_buffer(args.batch_size)
    rb.append_transform(HindsightRelabel.from_dataset(ds, strategy="future", relabel_ratio=0.0))
    obs_norm, goal_norm = normalizers_from_dataset(ds)
    dims = (task.obs_dim, task.goal_dim)
    actor = make_actor(*dims, task.action_dim, obs_normalizer=obs_norm, goal_normalizer=goal_norm)
    value = make_value(*dims, obs_normalizer=obs_norm, goal_normalizer=goal_norm)
    discriminator = make_goal_discriminator(task.goal_dim)
    disc_loss = GoalDiscriminatorLoss(discriminator)
    reward = GoalDiscriminatorReward(discriminator)
    # the settings the documented table was measured with (the class's defaults until 2026-12-25)
    loss = GoFARLoss(
        actor, value, divergence=args.divergence, dual_scale=1.0, action_reduction="sum"
    )
    loss.make_value_estimator(gamma=0.98)
    target = SoftUpdate(loss, tau=0.05)
    optim = torch.optim.Adam(loss.parameters(), lr=5e-4)
    disc_optim = torch.optim.Adam(disc_loss.parameters(), lr=5e-4)

    start = time.perf_counter()
    for i in range(args.updates):
        batch = rb.sample()
        d = disc_loss(batch)
        disc_optim.zero_grad()
        (d["loss_discriminator"] + d["loss_gradient_penalty"]).backward()
        disc_optim.step()
        out = loss(reward(batch))
        optim.zero_grad()
        (out["loss_value"] + out["loss_actor"]).backward()
        optim.step()
        if i % 20 == 19:
            target.step()
        if i % 500 == 0 or i == args.updates - 1:
            stats = {k: round(float(v), 3) for k, v in out.items() if not k.startswith("loss")}
            print(i, stats, flush=True)
    elapsed = time.perf_counter() - start
    result = evaluate(actor, task.name, episodes=args.eval_episodes, seed=args.seed)
    print(f"{args.divergence}: {args.updates} updates in {elapsed:.0f} s; {result}")


if __name__ == "__main__":
    main()
