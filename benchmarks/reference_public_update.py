"""A reference to beat: the public GoFAR code's training cadence, in plain PyTorch + numpy.

Written from the documented behaviour of github.com/JasonMa2016/GoFAR
(``rl_modules/gofar_agent.py``, ``base_agent.py``, ``her_modules/her.py``,
``mpi_utils/normalizer.py``, ``rl_modules/discriminator.py``; facts only,
no code copied), so that ``benchmarks/training_throughput.py`` can time this
library against the authors' update *as the authors run it*, side by side in
one process on the same data:

* episodes stored as float64 numpy arrays ``[E, T+1, dim]`` (``np.empty``
  default dtype), a batch drawn by numpy fancy indexing (episode and step
  uniform, ``initial_obs`` = step 0 of the episode, "future" relabelling with
  probability ``future_p``, 0 for GoFAR) and the reward recomputed in numpy;
* a running normaliser per sampled batch: observations and goals clipped at
  200, float32 sums updated and mean / std recomputed (``eps=0.01``), inputs
  normalised and clipped at 5 in numpy, then ``torch.tensor`` copies;
* three ``nn.Sequential`` 3x256 networks (actor with tanh, value, a Tanh
  discriminator) plus target copies of actor and value, torch-default init
  replaced by xavier-uniform for actor and value;
* per cycle: 20 discriminator steps (BCE of ``(g, g)`` vs ``(ag, g)`` + 0.01 x
  interpolated gradient penalty through ``autograd.grad(create_graph=True)``,
  Adam 5e-4), then 20 main updates (value loss
  ``(1-gamma) V(s0) + mean (r + gamma V_t(s') - V(s) + 1)^2``, actor loss
  ``mean(relu(y+1) (pi(s) - a)^2)``, separate Adam optimisers at 1e-3 and
  separate backward passes), then the polyak-0.95 soft update of both targets.

Left out: MPI (the public code all-reduces gradients and normaliser sums even
in one process; leaving it out makes this reference faster, never slower),
evaluation and logging. One "update" is one main update plus one
discriminator step, as in this library's GoFAR.

    python benchmarks/reference_public_update.py --dataset datasets/FetchPush-mix-300k
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn


class RunningNormalizer:
    """The public code's normaliser: float32 running sums, std floored at eps, output clipped."""

    def __init__(self, size: int, eps: float = 1e-2, clip: float = 5.0) -> None:
        self.eps, self.clip = eps, clip
        self.sum = np.zeros(size, np.float32)
        self.sumsq = np.zeros(size, np.float32)
        self.count = np.ones(1, np.float32)
        self.mean = np.zeros(size, np.float32)
        self.std = np.ones(size, np.float32)
        self._pending = [np.zeros(size, np.float32), np.zeros(size, np.float32), 0]

    def update(self, v: np.ndarray) -> None:
        v = v.reshape(-1, self.sum.shape[0])
        self._pending[0] += v.sum(0)
        self._pending[1] += np.square(v).sum(0)
        self._pending[2] += v.shape[0]

    def recompute(self) -> None:
        s, sq, n = self._pending
        self.sum += s
        self.sumsq += sq
        self.count += n
        self._pending = [np.zeros_like(s), np.zeros_like(sq), 0]
        self.mean = self.sum / self.count
        var = self.sumsq / self.count - np.square(self.sum / self.count)
        self.std = np.sqrt(np.maximum(np.square(self.eps), var))

    def normalize(self, v: np.ndarray) -> np.ndarray:
        return np.clip((v - self.mean) / self.std, -self.clip, self.clip)


def _mlp(inp: int, out: int, hidden: int, layers: int, act: type[nn.Module]) -> nn.Sequential:
    mods: list[nn.Module] = []
    for i in range(layers):
        mods += [nn.Linear(inp if i == 0 else hidden, hidden), act()]
    return nn.Sequential(*mods, nn.Linear(hidden, out))


def _xavier(module: nn.Module) -> None:
    for m in module.modules():
        if isinstance(m, nn.Linear):
            nn.init.xavier_uniform_(m.weight)
            nn.init.zeros_(m.bias)


class PublicGoFARReference:
    """GoFAR trained with the public code's cadence on numpy episode arrays.

    Args:
        episodes: ``{"obs": [E, T+1, o], "ag": [E, T+1, g], "g": [E, T, g],
            "actions": [E, T, a]}`` numpy arrays.
        reward_fn: numpy ``(achieved_goal, goal) -> reward [B]``.
    """

    def __init__(
        self,
        episodes: dict[str, np.ndarray],
        reward_fn,
        *,
        batch_size: int = 512,
        hidden: int = 256,
        layers: int = 3,
        gamma: float = 0.98,
        future_p: float = 0.0,
        cycle: int = 20,
        seed: int = 0,
    ) -> None:
        self.ep = {k: np.asarray(v, dtype=np.float64) for k, v in episodes.items()}
        self.reward_fn = reward_fn
        self.batch_size, self.gamma, self.future_p, self.cycle = batch_size, gamma, future_p, cycle
        self.rng = np.random.default_rng(seed)
        torch.manual_seed(seed)
        o, g, a = (self.ep[k].shape[-1] for k in ("obs", "g", "actions"))
        self.o_norm, self.g_norm = RunningNormalizer(o), RunningNormalizer(g)
        self.actor = nn.Sequential(_mlp(o + g, a, hidden, layers, nn.ReLU), nn.Tanh())
        self.value = _mlp(o + g, 1, hidden, layers, nn.ReLU)
        _xavier(self.actor)
        _xavier(self.value)
        self.actor_target = _copy(self.actor)
        self.value_target = _copy(self.value)
        self.disc = _mlp(2 * g, 1, hidden, layers, nn.Tanh)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=1e-3)
        self.value_opt = torch.optim.Adam(self.value.parameters(), lr=1e-3)
        self.disc_opt = torch.optim.Adam(self.disc.parameters(), lr=5e-4)

    # -- data -------------------------------------------------------------------
    def sample(self) -> dict[str, np.ndarray]:
        ep, n = self.ep, self.batch_size
        num_episodes, horizon = ep["actions"].shape[:2]
        e = self.rng.integers(0, num_episodes, n)
        t = self.rng.integers(0, horizon, n)
        tr = {
            "obs": ep["obs"][e, t].copy(),
            "obs_next": ep["obs"][e, t + 1].copy(),
            "ag": ep["ag"][e, t].copy(),
            "ag_next": ep["ag"][e, t + 1].copy(),
            "g": ep["g"][e, t].copy(),
            "actions": ep["actions"][e, t].copy(),
            "initial_obs": ep["obs"][e, 0].copy(),
        }
        her = np.where(self.rng.uniform(size=n) < self.future_p)
        future_t = (t + 1 + (self.rng.uniform(size=n) * (horizon - t)).astype(int))[her]
        tr["g"][her] = ep["ag"][e[her], future_t]
        tr["r"] = np.expand_dims(self.reward_fn(tr["ag_next"], tr["g"]), 1)
        for key in ("obs", "obs_next", "g", "initial_obs"):
            tr[key] = np.clip(tr[key], -200.0, 200.0)
        self.o_norm.update(tr["obs"])
        self.g_norm.update(tr["g"])
        self.o_norm.recompute()
        self.g_norm.recompute()
        return tr

    # -- updates ------------------------------------------------------------------
    def discriminator_step(self) -> None:
        tr = self.sample()
        ag, g = self.g_norm.normalize(tr["ag"]), self.g_norm.normalize(tr["g"])
        pos = torch.tensor(np.concatenate([g, g], 1), dtype=torch.float32)
        neg = torch.tensor(np.concatenate([ag, g], 1), dtype=torch.float32)
        d_pos, d_neg = self.disc(pos), self.disc(neg)
        bce = F.binary_cross_entropy_with_logits(d_pos, torch.ones_like(d_pos))
        bce = bce + F.binary_cross_entropy_with_logits(d_neg, torch.zeros_like(d_neg))
        alpha = torch.rand(pos.shape[0], 1).expand_as(pos)
        mix = (alpha * pos + (1 - alpha) * neg).requires_grad_(True)
        out = self.disc(mix)
        (grad,) = torch.autograd.grad(out, mix, torch.ones_like(out), create_graph=True)
        penalty = 0.01 * (grad.norm(2, dim=1) - 1).pow(2).mean()
        self.disc_opt.zero_grad()
        (bce + penalty).backward()
        self.disc_opt.step()
        self.o_norm.recompute()
        self.g_norm.recompute()

    def main_step(self) -> None:
        tr = self.sample()
        on, gn = self.o_norm.normalize, self.g_norm.normalize
        g = gn(tr["g"])
        x0 = torch.tensor(np.concatenate([on(tr["initial_obs"]), g], 1), dtype=torch.float32)
        x = torch.tensor(np.concatenate([on(tr["obs"]), g], 1), dtype=torch.float32)
        x1 = torch.tensor(np.concatenate([on(tr["obs_next"]), g], 1), dtype=torch.float32)
        actions = torch.tensor(tr["actions"], dtype=torch.float32)
        pair = torch.tensor(np.concatenate([gn(tr["ag"]), g], 1), dtype=torch.float32)
        with torch.no_grad():
            reward = self.disc(pair)  # the logit: log sigmoid - log(1 - sigmoid)
        v0, v = self.value(x0), self.value(x)
        with torch.no_grad():
            target = reward + self.gamma * self.value_target(x1)
        e = target - v
        value_loss = ((1 - self.gamma) * v0 + (e + 1).pow(2).mean()).mean()
        weight = torch.relu(e + 1).detach()
        actor_loss = (weight * (self.actor(x) - actions).pow(2)).mean()
        self.actor_opt.zero_grad()
        actor_loss.backward()
        self.actor_opt.step()
        self.value_opt.zero_grad()
        value_loss.backward()
        self.value_opt.step()

    def soft_update(self, polyak: float = 0.95) -> None:
        with torch.no_grad():
            for target, source in (
                (self.actor_target, self.actor),
                (self.value_target, self.value),
            ):
                for tp, p in zip(target.parameters(), source.parameters(), strict=True):
                    tp.copy_((1 - polyak) * p + polyak * tp)

    def run_cycle(self) -> int:
        """One public-code cycle; returns the number of updates it made (``cycle``)."""
        for _ in range(self.cycle):
            self.discriminator_step()
        for _ in range(self.cycle):
            self.main_step()
        self.soft_update()
        return self.cycle


def _copy(module: nn.Module) -> nn.Module:
    import copy

    out = copy.deepcopy(module)
    for p in out.parameters():
        p.requires_grad_(False)
    return out


def episodes_from_dataset(dataset) -> dict[str, np.ndarray]:
    """``EpisodicDataset`` -> the public buffer's ``[E, T+1, dim]`` arrays (equal-length episodes)."""
    lengths = dataset.episode_length
    horizon = int(lengths[0])
    if not bool((lengths == horizon).all()):
        raise ValueError("the public code's buffer needs episodes of one length")
    data = dataset.data
    num = int(lengths.numel())

    def steps(key):
        x = data.get(key).double().numpy()
        return x.reshape(num, horizon, -1)

    last = lambda key: data.get(("next", key)).double().numpy().reshape(num, horizon, -1)[:, -1:]  # noqa: E731
    return {
        "obs": np.concatenate([steps("observation"), last("observation")], 1),
        "ag": np.concatenate([steps("achieved_goal"), last("achieved_goal")], 1),
        "g": steps("desired_goal"),
        "actions": steps("action"),
    }


def numpy_reward(task):
    """The task's torch reward as a numpy function (what the public code recomputes per batch)."""

    def reward(ag: np.ndarray, g: np.ndarray) -> np.ndarray:
        return task.reward_fn(torch.from_numpy(ag), torch.from_numpy(g)).numpy()

    return reward


def main() -> None:
    from torchrl_gofar.data import EpisodicDataset
    from torchrl_gofar.envs import get_task

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", required=True)
    parser.add_argument("--cycles", type=int, default=5)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    dataset = EpisodicDataset.load(args.dataset, verify=False)
    ref = PublicGoFARReference(episodes_from_dataset(dataset), numpy_reward(get_task(dataset.task)))
    ref.run_cycle()  # warm-up
    start, updates = time.perf_counter(), 0
    for _ in range(args.cycles):
        updates += ref.run_cycle()
    print(f"reference: {updates / (time.perf_counter() - start):.2f} updates/s")


if __name__ == "__main__":
    main()
