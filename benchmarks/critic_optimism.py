"""How far a trained actor-critic's value of its own policy is from what the policy achieves.

Offline DDPG-style methods fail when the actor climbs the critic towards actions the
data never took and the critic over-rates them. For a finished DDPG or AM run this
loads ``checkpoints/last.pt`` and the run's dataset and reports

* ``Q(s0, pi(s0), g)`` averaged over the dataset's initial states with their own goals
  (what the critic expects the policy to collect), beside the value the policy
  realised in the run's final evaluation, ``final.json``'s discounted return minus
  ``sum_t gamma^t`` (the return counts ``r_t + 1`` per step; the critic learns ``r_t``);
* on dataset transitions with their own goals, how often ``Q(s, pi(s)) > Q(s, a)``
  (the actor prefers its action to the data's) and the mean ``||pi(s) - a||``::

    python benchmarks/critic_optimism.py runs/main/FetchPush/ddpg/seed0 --samples 20000

Not a test: a diagnostic of one checkpoint (one torch thread; about a minute).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch
import yaml

from torchrl_gofar.training import load_trained

ACTOR_CRITICS = ("ddpg", "am")


def _critic(loss):
    """The loss's critic module and its trained (functional) parameters."""
    for name in ("value_network", "qvalue_network"):
        if hasattr(loss, name):
            return getattr(loss, name), getattr(loss, f"{name}_params")
    raise TypeError(f"{type(loss).__name__} has no value_network / qvalue_network")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=Path, help="a finished ddpg / am run (config, checkpoint)")
    parser.add_argument("--samples", type=int, default=20000, help="dataset transitions to score")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(1)
    cfg = yaml.safe_load((args.run_dir / "config.yaml").read_text())
    algorithm = cfg["algorithm"]["name"]
    if algorithm not in ACTOR_CRITICS:
        parser.error(f"{args.run_dir} is a {algorithm} run; this is for {ACTOR_CRITICS}")
    final_path = args.run_dir / "final.json"
    if not final_path.is_file():
        parser.error(f"{args.run_dir} has no final.json: the run is not finished")
    final = json.loads(final_path.read_text())
    with load_trained(args.run_dir) as t:
        loss, data = t.algorithm.loss, t.dataset.data
        actor, actor_params = loss.actor_network, loss.actor_network_params
        critic, critic_params = _critic(loss)
        gamma, horizon = cfg["algorithm"]["gamma"], t.task.max_steps
        gen = torch.Generator().manual_seed(args.seed)

        def q_of(td, action):
            td = td.clone(False)
            td.set("action", action)
            with critic_params.to_module(critic):
                return critic(td).get(critic.out_keys[0]).squeeze(-1)

        def pi_of(td):
            with actor_params.to_module(actor):
                return actor(td.clone(False)).get("action")

        keys = ["observation", "desired_goal", "action"]
        with torch.no_grad():
            first = data.select(*keys)[data.get("step") == 0]
            q0 = q_of(first, pi_of(first))
            rows = torch.randint(0, data.shape[0], (args.samples,), generator=gen)
            batch = data.select(*keys)[rows]
            pi, a = pi_of(batch), batch.get("action")
            q_pi, q_a = q_of(batch, pi), q_of(batch, a)
    realised = final["metrics"]["discounted_return"] - sum(gamma**k for k in range(horizon))
    print(
        f"{args.run_dir} ({algorithm}, update {t.update_count}): "
        f"critic's value of its policy at the {len(first)} initial states {q0.mean():.2f}, "
        f"realised in the final evaluation {realised:.2f} "
        f"(success {final['metrics']['success_rate']:.2f}); on {args.samples} dataset transitions "
        f"Q(s, pi(s)) > Q(s, a) for {(q_pi > q_a).float().mean():.0%}, "
        f"mean Q(s, a) {q_a.mean():.2f}, mean Q(s, pi(s)) {q_pi.mean():.2f}, "
        f"mean ||pi(s) - a|| {(pi - a).norm(dim=-1).mean():.2f}"
    )


if __name__ == "__main__":
    main()
