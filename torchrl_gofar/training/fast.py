"""The trainer's fast update path: the same update as ``OfflineAlgorithm.update``, on plain tensors.

``OfflineAlgorithm.update`` runs the TorchRL losses on TensorDicts; on a
2-core CPU a fifth of a GoFAR update is TensorDict / TorchRL glue
(``benchmarks/training_throughput.py``). This module runs the *same*
parameters, optimisers, target updater and loss math
(:func:`~torchrl_gofar.objectives.gofar.gofar_dual_objective` and its
siblings, which ``GoFARLoss`` itself calls) on plain tensors:

* :class:`PackedSampler` draws a batch with one gather from a packed
  ``[N, C]`` table of the columns the update reads, and relabels it with
  :meth:`HindsightRelabel.draw` (the transform's own random draws, in the
  same order), so for a given RNG state it returns the batch the replay
  buffer would;
* the networks run as chains of ``F.linear`` over their own ``nn.Linear``
  weights (no copy: the optimiser steps the same tensors), with forwards
  merged where the math allows (``V(s)`` and ``V(s0)`` in one call; positive,
  negative and interpolated discriminator pairs in one call);
* the discriminator's gradient penalty differentiates the MLP by hand (the
  chain rule as ordinary ops), so the whole loss is first-order, and
  ``torch.compile`` can fuse it;
* no host synchronisation: statistics come back as detached tensors.

:func:`make_fast_step` returns ``None`` with the reason when a method or a
custom network is not covered; the trainer then uses the TensorDict path.
The equivalence is a test (``tests/test_fast_path.py``): N updates through
either path give the same parameters to float tolerance.

``precision="bf16"`` runs the network calls under ``torch.autocast`` in
bfloat16 (weights, optimiser state and the loss arithmetic stay float32).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from torchrl_gofar.data import HindsightRelabel
from torchrl_gofar.networks import GoalConditionedMLP, InputNormalizer

__all__ = [
    "FastBatch",
    "FastGoFARStep",
    "PRECISIONS",
    "PackedSampler",
    "autocast_context",
    "make_fast_step",
    "make_stacked_step",
]

PRECISIONS = ("fp32", "bf16")


def autocast_context(
    precision: str, device: torch.device, *, cache: bool = True
) -> contextlib.AbstractContextManager:
    """``torch.autocast`` to bfloat16 for ``precision="bf16"``; a no-op for ``"fp32"``.

    ``cache=False`` when an optimiser steps inside the context: autocast's
    cache of bfloat16 weight copies would otherwise serve the weights of
    before the step to every later forward in the context.
    """
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}.")
    if precision == "fp32":
        return contextlib.nullcontext()
    return torch.autocast(device_type=device.type, dtype=torch.bfloat16, cache_enabled=cache)


class Unsupported(Exception):
    """The fast path does not cover this method or network; the reason is the message."""


# --------------------------------------------------------------------------- batches


class FastBatch(NamedTuple):
    """A relabelled batch as plain tensors (``[B, dim]``; flags ``[B, 1]`` float)."""

    observation: Tensor
    achieved_goal: Tensor
    goal: Tensor  # the (relabelled) desired goal of s, s' and s0
    action: Tensor
    next_observation: Tensor
    next_achieved_goal: Tensor
    not_terminated: Tensor
    initial_observation: Tensor
    reward: Tensor  # the task reward of (next achieved goal, goal)


class PackedSampler:
    """Uniform transition sampling + hindsight relabelling with one gather per batch.

    Args:
        dataset: the :class:`~torchrl_gofar.data.EpisodicDataset`.
        relabel: the :class:`~torchrl_gofar.data.HindsightRelabel` the replay
            buffer uses (its draws, episode index and goal column are reused).
        batch_size: transitions per batch.
        device: where the packed table lives (and batches are made).

    ``sample()`` consumes the global torch RNG exactly as
    ``dataset.to_replay_buffer(batch_size, transforms=[relabel]).sample()``
    (one ``randint`` for the rows, then the transform's two uniforms), so a
    run can switch between the paths without changing its batches.
    """

    def __init__(
        self,
        dataset,
        relabel: HindsightRelabel,
        batch_size: int,
        device: torch.device | str = "cpu",
        *,
        generator: torch.Generator | None = None,
    ) -> None:
        self.device = torch.device(device)
        self.generator = generator
        self.batch_size = int(batch_size)
        self.relabel = relabel
        data = dataset.data
        self.num_rows = int(dataset.num_transitions)
        self.reward_fn = relabel.reward_fn
        self.success_fn = relabel.success_fn
        columns = [
            ("observation", data.get("observation")),
            ("achieved_goal", data.get("achieved_goal")),
            ("goal", data.get("desired_goal")),
            ("action", data.get("action")),
            ("next_observation", data.get(("next", "observation"))),
            ("next_achieved_goal", data.get(("next", "achieved_goal"))),
            ("not_terminated", ~data.get(("next", "terminated")).reshape(-1, 1).bool()),
        ]
        self._slices: dict[str, slice] = {}
        start = 0
        for name, column in columns:
            width = column.reshape(self.num_rows, -1).shape[1]
            self._slices[name] = slice(start, start + width)
            start += width
        # one contiguous float32 table: a batch is one index_select
        self.table = torch.cat(
            [c.reshape(self.num_rows, -1).to(self.device, torch.float32) for _, c in columns], 1
        )
        self.episode = data.get("episode").to(self.device, torch.int64)
        self.step = data.get("step").to(self.device, torch.int64)

    def share(self, relabel: HindsightRelabel, generator: torch.Generator | None) -> PackedSampler:
        """A sampler over the same packed table with another relabel transform and RNG stream."""
        import copy

        other = copy.copy(self)  # the table and index columns are shared, not copied
        other.relabel, other.generator = relabel, generator
        return other

    def sample(self) -> FastBatch:
        index = torch.randint(
            0, self.num_rows, (self.batch_size,), device=self.device, generator=self.generator
        )
        rows = self.table.index_select(0, index)
        part = {name: rows[:, s] for name, s in self._slices.items()}
        episode, step = self.episode[index], self.step[index]
        relabel = self.relabel
        row, source, _ = relabel.draw(episode, step)
        keep = (source == 0).unsqueeze(-1)  # "current": the stored goal is kept
        new_goal = relabel.next_achieved_goal[row].to(torch.float32)
        goal = torch.where(keep, part["goal"], new_goal)
        next_ag = part["next_achieved_goal"]
        reward = self.reward_fn(next_ag, goal).unsqueeze(-1).to(torch.float32)
        not_terminated = part["not_terminated"]
        if relabel.terminate_on_success:
            not_terminated = (~self.success_fn(next_ag, goal)).unsqueeze(-1).to(torch.float32)
        return FastBatch(
            observation=part["observation"],
            achieved_goal=part["achieved_goal"],
            goal=goal,
            action=part["action"],
            next_observation=part["next_observation"],
            next_achieved_goal=next_ag,
            not_terminated=not_terminated,
            initial_observation=relabel.initial_observation[episode].to(torch.float32),
            reward=reward,
        )


# --------------------------------------------------------------------------- networks

_ACTIVATIONS: dict[type, Callable[[Tensor], Tensor]] = {nn.ReLU: torch.relu, nn.Tanh: torch.tanh}


def _linear(x: Tensor, w: Tensor, b: Tensor | None) -> Tensor:
    """``x W^T + b``; with stacked weights ``[K, out, in]`` and inputs ``[K, B, in]``, per member."""
    if w.ndim == 2:
        return F.linear(x, w, b)
    if b is None:
        return torch.bmm(x, w.transpose(1, 2))
    return torch.baddbmm(b.unsqueeze(1), x, w.transpose(1, 2))


class _Chain:
    """An MLP ``Linear -> act -> ... -> Linear`` as its layers, evaluated with plain matmuls.

    ``layers`` are the modules' own parameters (or, for a target copy, the
    target tensors), so an optimiser step on the module is seen here. Weights
    may carry a leading member dim ``K`` (stacked seeds); inputs are then
    ``[K, B, in]``. Rows are always dim ``-2``.
    """

    def __init__(self, layers: list[tuple[Tensor, Tensor | None]], activation: type) -> None:
        self.layers = layers
        self.activation = activation
        self.act = _ACTIVATIONS[activation]

    @classmethod
    def from_module(cls, mlp: nn.Module) -> _Chain:
        mods = [m for m in mlp.modules() if not list(m.children())]
        linears = [m for m in mods if isinstance(m, nn.Linear)]
        acts = [type(m) for m in mods if not isinstance(m, nn.Linear)]
        if not linears or set(acts) - set(_ACTIVATIONS) or len(set(acts)) > 1:
            raise Unsupported(f"not a Linear/ReLU or Linear/Tanh MLP: {mlp}")
        expected = [nn.Linear] + [acts[0] if acts else nn.ReLU, nn.Linear] * (len(linears) - 1)
        if [type(m) for m in mods] != expected:
            raise Unsupported(f"not an alternating Linear/activation MLP: {mlp}")
        return cls([(m.weight, m.bias) for m in linears], acts[0] if acts else nn.ReLU)

    def with_weights(self, tensors: list[tuple[Tensor, Tensor | None]]) -> _Chain:
        return _Chain(tensors, self.activation)

    def __call__(self, x: Tensor) -> Tensor:
        for w, b in self.layers[:-1]:
            x = self.act(_linear(x, w, b))
        w, b = self.layers[-1]
        return _linear(x, w, b)

    def with_input_grad(self, x: Tensor, grad_rows: slice) -> tuple[Tensor, Tensor]:
        """``(out, d sum(out[rows]) / d x[rows])`` for a scalar-output MLP (rows: dim -2).

        The input gradient is the chain rule written as ordinary ops
        (``W_L^T`` back through each layer's activation derivative), so it
        is differentiable in the weights by plain first-order autograd: the
        gradient penalty needs no double backward and compiles.
        """
        derivatives = []
        for w, b in self.layers[:-1]:
            z = _linear(x, w, b)
            x = self.act(z)
            rows = x[..., grad_rows, :]
            if self.activation is nn.Tanh:
                derivatives.append(1 - rows * rows)
            else:
                derivatives.append((z[..., grad_rows, :] > 0).to(rows.dtype))
        w, b = self.layers[-1]
        out = _linear(x, w, b)
        if w.shape[-2] != 1:
            raise Unsupported("the input gradient is written for a scalar-output network")
        n = grad_rows.stop - grad_rows.start
        grad = w.expand(*w.shape[:-2], n, w.shape[-1]).to(x.dtype)
        for (w_in, _), deriv in zip(reversed(self.layers[:-1]), reversed(derivatives), strict=True):
            grad = (grad * deriv) @ w_in.to(grad.dtype)
        return out, grad


def _normalizer(module: nn.Module | None) -> Callable[[Tensor], Tensor]:
    if module is None:
        return lambda x: x
    if not isinstance(module, InputNormalizer):
        raise Unsupported(f"normaliser {type(module).__name__} is not an InputNormalizer")
    return module  # its forward is already plain tensor math on its buffers


class _GoalNet:
    """A :class:`~torchrl_gofar.networks.GoalConditionedMLP` as plain tensor calls."""

    def __init__(self, net: nn.Module) -> None:
        if not isinstance(net, GoalConditionedMLP):
            raise Unsupported(f"network {type(net).__name__} is not a GoalConditionedMLP")
        if net.extra_scale != 1.0:
            raise Unsupported("extra inputs are not used by the covered methods")
        self.net = net
        self.chain = _Chain.from_module(net.mlp)
        self.obs_norm = _normalizer(net.obs_normalizer)
        self.goal_norm = _normalizer(net.goal_normalizer)

    def inputs(self, observation: Tensor, goal: Tensor) -> Tensor:
        return torch.cat([self.obs_norm(observation), self.goal_norm(goal)], -1)

    def output(self, out: Tensor) -> Tensor:
        if self.net.tanh_output:
            out = self.net.out_scale * torch.tanh(out)
        return out

    def __call__(self, observation: Tensor, goal: Tensor, chain: _Chain | None = None) -> Tensor:
        return self.output((chain or self.chain)(self.inputs(observation, goal)))


def _target_tensors(chain: _Chain, module: nn.Module, target_params) -> list[tuple]:
    """The target copies of ``chain``'s weights in a TorchRL target-params TensorDict."""
    names = {id(p): n for n, p in module.named_parameters()}
    layers = []
    for w, b in chain.layers:
        pair = []
        for t in (w, b):
            # TorchRL keys a TensorDictModule's parameters under "module"
            key = None if t is None else ("module", *names[id(t)].split("."))
            pair.append(None if key is None else target_params.get(key))
        layers.append(tuple(pair))
    return layers


def _tensordict_module(module) -> nn.Module:
    inner = getattr(module, "module", None)
    if inner is None:
        raise Unsupported(f"{type(module).__name__} is not a TensorDictModule")
    return inner


def _rows(x: Tensor, start: int, stop: int | None = None) -> Tensor:
    return x[..., start:stop, :]


# --------------------------------------------------------------------------- GoFAR


class FastGoFARStep:
    """GoFAR's update (every variant with a deterministic actor) on plain tensors.

    Built by :func:`make_fast_step` for one run, or by
    :func:`make_stacked_step` for K runs trained in one process: then each
    network's weights are stacked ``[K, ...]`` (one batched matmul per layer
    for all members), every member has its own batches (its own RNG stream),
    its own loss and its own Adam state (Adam is elementwise, so one fused
    Adam over the stacked tensors is K independent Adams), and
    :meth:`sync_to_members` writes the weights and optimiser states back into
    the members' own modules and optimisers for evaluation and checkpoints.

    ``sample`` / ``discriminator_step`` / ``update`` mirror the
    :class:`~torchrl_gofar.training.OfflineAlgorithm` methods the trainer calls.
    """

    def __init__(
        self,
        algorithms: list,
        samplers: list[PackedSampler],
        *,
        precision: str = "fp32",
        compile: bool = False,
        generators: list[torch.Generator | None] | None = None,
    ) -> None:
        from torchrl_gofar.objectives import (
            GoalDiscriminatorLoss,
            GoalDiscriminatorReward,
            GoFARLoss,
        )

        if len(algorithms) != len(samplers) or not algorithms:
            raise ValueError("one sampler per algorithm")
        self.algorithms = list(algorithms)
        self.samplers = list(samplers)
        self.members = len(algorithms) if len(algorithms) > 1 else None
        self.generators = list(generators) if generators else [None] * len(algorithms)
        self.precision = precision
        self.device = samplers[0].device
        algorithm = self.algorithm = algorithms[0]
        loss = self.loss = algorithm.loss
        for a in algorithms:
            if not isinstance(a.loss, GoFARLoss):
                raise Unsupported(f"{type(a.loss).__name__} is not a GoFARLoss")
        if loss.actor_loss_type != "mse":
            raise Unsupported("probabilistic actors (actor_loss='nll') use the TensorDict path")
        self.actor = _GoalNet(_tensordict_module(loss.actor_network))
        value_module = _tensordict_module(loss.value_network)
        self.value = _GoalNet(value_module)
        self.target_value = (
            self.value.chain.with_weights(
                _target_tensors(self.value.chain, value_module, loss.target_value_network_params)
            )
            if loss.delay_value
            else None
        )
        # the estimator's float32 gamma, so r + gamma (1 - term) V(s') rounds as TD(0) does
        self.gamma = loss.value_estimator.gamma.detach().to(self.device, torch.float32)
        self.disc = None
        disc_loss = algorithm.discriminator_loss
        if disc_loss is not None:
            if not isinstance(disc_loss, GoalDiscriminatorLoss) or disc_loss.reduction != "mean":
                raise Unsupported("only a GoalDiscriminatorLoss with reduction='mean' is covered")
            reward = algorithm.reward
            if not isinstance(reward, GoalDiscriminatorReward) or reward.clip is not None:
                raise Unsupported("only an unclipped GoalDiscriminatorReward is covered")
            if reward.discriminator is not disc_loss.discriminator_network:
                raise Unsupported("the reward does not read the trained discriminator")
            keys = (disc_loss.tensor_keys.achieved_goal, disc_loss.tensor_keys.desired_goal)
            if tuple(disc_loss.discriminator_network.in_keys) != keys:
                raise Unsupported("the discriminator reads other keys than (achieved, desired)")
            self.disc = _Chain.from_module(_tensordict_module(disc_loss.discriminator_network))
            self.disc_norm = _normalizer(disc_loss.input_normalizer)
            self.reward_norm = _normalizer(reward.input_normalizer)
            self.gp_coeff = disc_loss.gradient_penalty_coeff
            self.gp_target = disc_loss.gradient_penalty_target
            self.use_gp = disc_loss._use_gradient_penalty
        elif algorithm.reward is not None:
            raise Unsupported("a reward module without a discriminator loss")
        self.optimizer = algorithm.optimizer
        self.discriminator_optimizer = algorithm.discriminator_optimizer
        if self.members is not None:
            self._stack()
        self._disc_losses = self._discriminator_losses
        self._main = self._main_losses
        self._clone_stats = False
        if compile:
            # on a GPU, "reduce-overhead" replays each compiled forward / backward as a CUDA
            # graph (one launch); its outputs live in the graph's buffers, so the stats are
            # cloned before the next replay overwrites them. NOT yet run on a GPU.
            mode = "reduce-overhead" if self.device.type == "cuda" else None
            self._clone_stats = mode is not None
            self._disc_losses = torch.compile(self._discriminator_losses, dynamic=False, mode=mode)
            self._main = torch.compile(self._main_losses, dynamic=False, mode=mode)
        self._last_disc: list[dict[str, Tensor]] | None = None

    # -- stacked members ------------------------------------------------------------
    def _member_chains(self, algorithm) -> dict[str, list[tuple]]:
        loss = algorithm.loss
        value_module = _tensordict_module(loss.value_network)
        value_chain = _Chain.from_module(value_module.mlp)
        chains = {
            "actor": _Chain.from_module(_tensordict_module(loss.actor_network).mlp).layers,
            "value": value_chain.layers,
        }
        if loss.delay_value:
            chains["target_value"] = _target_tensors(
                value_chain, value_module, loss.target_value_network_params
            )
        if algorithm.discriminator_loss is not None:
            net = algorithm.discriminator_loss.discriminator_network
            chains["disc"] = _Chain.from_module(_tensordict_module(net)).layers
        return chains

    def _stack(self) -> None:
        """Stacked copies of every member's weights, with their own fused Adam optimisers."""
        first = self.algorithms[0]
        ref_norms = {k: v for k, v in first.state_dict().items() if "normalizer" in k}
        for a in self.algorithms[1:]:
            state = a.state_dict()
            if any(not torch.equal(state[k], v) for k, v in ref_norms.items()):
                raise Unsupported("stacked members must share their normaliser statistics")
            if [g["lr"] for g in a.optimizer.param_groups] != [
                g["lr"] for g in first.optimizer.param_groups
            ]:
                raise Unsupported("stacked members must share their learning rates")
        per_member = [self._member_chains(a) for a in self.algorithms]
        self._member_layers = per_member
        stacked: dict[str, list[tuple]] = {}
        for name in per_member[0]:
            # online weights are the stacked optimiser's leaves; targets are plain tensors
            make = nn.Parameter if name != "target_value" else (lambda t: t)
            layers = []
            for i, (_, b) in enumerate(per_member[0][name]):
                ws = make(torch.stack([m[name][i][0].detach() for m in per_member]).clone())
                bs = None
                if b is not None:
                    bs = make(torch.stack([m[name][i][1].detach() for m in per_member]).clone())
                layers.append((ws, bs))
            stacked[name] = layers
        self._stacked = stacked
        self.actor.chain = self.actor.chain.with_weights(stacked["actor"])
        self.value.chain = self.value.chain.with_weights(stacked["value"])
        if "target_value" in stacked:
            self.target_value = self.target_value.with_weights(stacked["target_value"])
        if self.disc is not None:
            self.disc = self.disc.with_weights(stacked["disc"])

        def params(name):
            return [t for pair in stacked[name] for t in pair if t is not None]

        # the members' own groups: actor at lr_actor, value at lr_critic (same order)
        lrs = [g["lr"] for g in first.optimizer.param_groups]
        groups = [
            {"params": params("actor"), "lr": lrs[0]},
            {"params": params("value"), "lr": lrs[1]},
        ]
        self.optimizer = torch.optim.Adam(groups, fused=True)
        if self.disc is not None:
            lr = first.discriminator_optimizer.param_groups[0]["lr"]
            self.discriminator_optimizer = torch.optim.Adam(
                [{"params": params("disc"), "lr": lr}], fused=True
            )
        self._load_optimizer_states()

    def _pairs(self, name: str, member: int):
        """(stacked tensor, the member's own tensor) for every tensor of network ``name``."""
        for (ws, bs), (w, b) in zip(
            self._stacked[name], self._member_layers[member][name], strict=True
        ):
            yield ws, w
            if bs is not None:
                yield bs, b

    def _optimizer_pairs(self):
        yield self.optimizer, lambda a: a.optimizer, ("actor", "value")
        if self.disc is not None:
            yield self.discriminator_optimizer, lambda a: a.discriminator_optimizer, ("disc",)

    def _load_optimizer_states(self) -> None:
        # resumed members: gather their Adam moments into the stacked optimisers
        members = range(self.members)
        for opt, member_opt, names in self._optimizer_pairs():
            for name in names:
                pairs = [list(self._pairs(name, k)) for k in members]
                for i, (ws, _) in enumerate(pairs[0]):
                    rows = [
                        member_opt(self.algorithms[k]).state.get(pairs[k][i][1]) for k in members
                    ]
                    if not any(rows):
                        continue  # a fresh start
                    if not all(rows) or len({int(r["step"]) for r in rows}) != 1:
                        raise Unsupported("stacked members must resume from the same update")
                    opt.state[ws] = {
                        "step": rows[0]["step"].clone(),
                        "exp_avg": torch.stack([r["exp_avg"] for r in rows]).clone(),
                        "exp_avg_sq": torch.stack([r["exp_avg_sq"] for r in rows]).clone(),
                    }

    @torch.no_grad()
    def sync_to_members(self) -> None:
        """Write the stacked weights, targets and Adam states into every member."""
        if self.members is None:
            return
        for k, algorithm in enumerate(self.algorithms):
            for name in self._stacked:
                for ws, w in self._pairs(name, k):
                    w.copy_(ws[k])
            for opt, member_opt, names in self._optimizer_pairs():
                own = member_opt(algorithm)
                for name in names:
                    for ws, w in self._pairs(name, k):
                        state = opt.state.get(ws)
                        if state:
                            own.state[w] = {
                                "step": state["step"].clone(),
                                "exp_avg": state["exp_avg"][k].clone(),
                                "exp_avg_sq": state["exp_avg_sq"][k].clone(),
                            }

    def _soft_update(self) -> None:
        if self.members is None:
            self.algorithm.target_updater.step()
            return
        weight = 1 - self.algorithm.target_updater.eps  # SoftUpdate's lerp weight (tau)
        with torch.no_grad():
            for (wt, bt), (w, b) in zip(
                self._stacked["target_value"], self._stacked["value"], strict=True
            ):
                wt.lerp_(w, weight)
                if bt is not None:
                    bt.lerp_(b, weight)

    # -- the pieces -------------------------------------------------------------
    def sample(self) -> FastBatch:
        if self.members is None:
            return self.samplers[0].sample()
        batches = [s.sample() for s in self.samplers]
        return FastBatch(*(torch.stack(parts) for parts in zip(*batches, strict=True)))

    def _split(self, x: Tensor) -> list[Tensor]:
        return [x] if self.members is None else list(x.unbind(0))

    def _discriminator_losses(
        self, achieved_goal: Tensor, goal: Tensor, eps: Tensor
    ) -> tuple[Tensor, list[dict[str, Tensor]]]:
        from torchrl_gofar.objectives.discriminator import discriminator_bce, gradient_penalty

        ag, g = self.disc_norm(achieved_goal), self.disc_norm(goal)
        n = ag.shape[-2]
        # positives (g, g), data pairs (ag, g) and interpolates, in one call
        pairs = [torch.cat([g, g], -1), torch.cat([ag, g], -1)]
        if self.use_gp:
            pairs.append(torch.cat([eps * g + (1 - eps) * ag, g], -1))
        x = torch.cat(pairs, -2)
        with autocast_context(self.precision, self.device):
            if self.use_gp:
                logits, grad = self.disc.with_input_grad(x, slice(2 * n, 3 * n))
            else:
                logits, grad = self.disc(x), None
        logits = logits.float().squeeze(-1)
        grads = self._split(grad) if grad is not None else None
        total, stats = 0, []
        for k, member_logits in enumerate(self._split(logits)):
            pos, neg = member_logits[:n], member_logits[n : 2 * n]
            loss = discriminator_bce(pos, neg).mean()
            if grads is not None:
                loss_gp = self.gp_coeff * gradient_penalty(grads[k].float(), self.gp_target).mean()
            else:
                loss_gp = torch.zeros_like(loss)
            total = total + loss + loss_gp
            pos, neg = pos.detach(), neg.detach()
            stats.append(
                {
                    "loss_discriminator": loss.detach(),
                    "loss_gradient_penalty": loss_gp.detach(),
                    "accuracy_positive": (pos > 0).float().mean(),
                    "accuracy_negative": (neg < 0).float().mean(),
                    "logits_positive": pos.mean(),
                    "logits_negative": neg.mean(),
                }
            )
        return total, stats

    def _main_losses(self, b: FastBatch) -> tuple[Tensor, list[dict[str, Tensor]]]:
        from torchrl_gofar.objectives.gofar import (
            gofar_diagnostics,
            gofar_dual_objective,
            gofar_policy_weights,
            squared_action_error,
        )

        loss = self.loss
        n = b.observation.shape[-2]
        with autocast_context(self.precision, self.device):
            if self.disc is not None:
                with torch.no_grad():
                    x = torch.cat([self.reward_norm(b.achieved_goal), self.reward_norm(b.goal)], -1)
                    reward = self.disc(x).float()
            else:
                reward = b.reward
            # V(s), V(s0) (and V(s') without a target network) in one call
            states = [b.observation, b.initial_observation]
            if self.target_value is None:
                states.append(b.next_observation)
            goals = torch.cat([b.goal] * len(states), -2)
            values = self.value(torch.cat(states, -2), goals).float()
            value, value_initial = _rows(values, 0, n), _rows(values, n, 2 * n)
            if self.target_value is None:
                next_value = _rows(values, 2 * n)
            else:
                with torch.no_grad():
                    next_value = self.value(
                        b.next_observation, b.goal, chain=self.target_value
                    ).float()
            pred = self.actor(b.observation, b.goal).float()
        residual = reward + self.gamma * b.not_terminated * next_value - value
        per_sample = squared_action_error(pred, b.action, loss.action_reduction)
        total, stats = 0, []
        split = self._split
        levels = loss._quantile_levels.to(residual.device)
        for r, y, v, v0, e in zip(
            split(reward), split(residual), split(value), split(value_initial), split(per_sample),
            strict=True,
        ):  # fmt: skip
            # per member: a normalised divergence (KL's log-mean-exp) is over its own batch
            w = gofar_policy_weights(y, loss.divergence, loss.max_weight)
            loss_value = gofar_dual_objective(
                v0, y, loss.divergence, gamma=self.gamma, dual_scale=loss.dual_scale
            )
            loss_actor = (w.squeeze(-1) * e).mean()
            total = total + loss_value + loss_actor
            member = {"loss_value": loss_value.detach(), "loss_actor": loss_actor.detach()}
            member.update(gofar_diagnostics(y, v, v0, w, r, self.gamma, levels))
            stats.append(member)
        return total, stats

    # -- the trainer's interface ------------------------------------------------
    def _eps(self, n: int) -> Tensor:
        # drawn outside the compiled region, from each member's stream, as GoalDiscriminatorLoss
        eps = [torch.rand(n, 1, device=self.device, generator=g) for g in self.generators]
        return eps[0] if self.members is None else torch.stack(eps)

    def discriminator_step(self, batch: FastBatch):
        if self.disc is None:
            return None
        eps = self._eps(batch.goal.shape[-2])
        total, stats = self._disc_losses(batch.achieved_goal, batch.goal, eps)
        opt = self.discriminator_optimizer
        opt.zero_grad(set_to_none=True)
        total.backward()
        opt.step()
        if self._clone_stats:
            stats = [{k: v.clone() for k, v in member.items()} for member in stats]
        self._last_disc = stats
        return stats[0] if self.members is None else stats

    def update(self, batch: FastBatch, step: int):
        """One update; the stats of the run (a list of K dicts for stacked members)."""
        algo = self.algorithm
        for a in self.algorithms:
            a._apply_lr_schedule(step)
        if self.members is not None and algo.lr_schedule != "constant":
            for opt, member_opt, _ in self._optimizer_pairs():
                for group, own in zip(opt.param_groups, member_opt(algo).param_groups, strict=True):
                    group["lr"] = own["lr"]
        if algo.discriminator_cycle is None:
            self.discriminator_step(batch)
        disc = self._last_disc
        total, stats = self._main(batch)
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()
        self.optimizer.step()
        if self._clone_stats:
            stats = [{k: v.clone() for k, v in member.items()} for member in stats]
        if algo.target_updater is not None and (step + 1) % algo.target_update_every == 0:
            self._soft_update()
        if disc is not None:
            for member, d in zip(stats, disc, strict=True):
                member.update({f"discriminator/{k}": v for k, v in d.items()})
        return stats[0] if self.members is None else stats


# --------------------------------------------------------------------------- factory


def _check_method(algorithm) -> None:
    from torchrl_gofar.objectives import GoFARLoss

    if not isinstance(algorithm.loss, GoFARLoss):
        raise Unsupported(f"no fast path for {algorithm.name} ({type(algorithm.loss).__name__})")


def make_fast_step(
    algorithm,
    dataset,
    relabel: HindsightRelabel,
    batch_size: int,
    *,
    device: torch.device | str = "cpu",
    precision: str = "fp32",
    compile: bool = False,
) -> tuple[FastGoFARStep | None, str]:
    """``(step, reason)``: the fast update of ``algorithm``, or ``(None, why not)``.

    Covered: the GoFAR family (``gofar``, ``gofar_her``, ``gofar_binary``,
    ``gofar_kl``, ``gofar_paper``; any f-divergence) built by
    :func:`~torchrl_gofar.training.build_algorithm`.
    """
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}.")
    try:
        _check_method(algorithm)
        sampler = PackedSampler(dataset, relabel, batch_size, device)
        return FastGoFARStep([algorithm], [sampler], precision=precision, compile=compile), ""
    except Unsupported as why:
        return None, str(why)


def make_stacked_step(
    algorithms: list,
    dataset,
    relabels: list[HindsightRelabel],
    batch_size: int,
    generators: list[torch.Generator],
    *,
    device: torch.device | str = "cpu",
    precision: str = "fp32",
    compile: bool = False,
) -> tuple[FastGoFARStep | None, str]:
    """K members (same method and config, different seeds) trained as one stacked step.

    Member ``k`` samples and draws its gradient-penalty interpolates from
    ``generators[k]`` only (its relabel transform is pointed at it too), so it
    sees the batches a separate run with that RNG state would see.
    """
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}.")
    try:
        samplers: list[PackedSampler] = []
        for algorithm, relabel, generator in zip(algorithms, relabels, generators, strict=True):
            _check_method(algorithm)
            relabel.generator = generator
            if samplers:
                samplers.append(samplers[0].share(relabel, generator))
            else:
                samplers.append(
                    PackedSampler(dataset, relabel, batch_size, device, generator=generator)
                )
        step = FastGoFARStep(
            algorithms, samplers, precision=precision, compile=compile, generators=generators
        )
        return step, ""
    except Unsupported as why:
        return None, str(why)
