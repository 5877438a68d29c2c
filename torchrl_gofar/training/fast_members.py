"""The fast path's stacked members: K runs' weights as one set of ``[K, ...]`` tensors.

:class:`StackedMembers` is the part of
:class:`~torchrl_gofar.training.fast.FastGoFARStep` that trains K members
(same method and config, different seeds) as one update: it stacks every
member's network weights and target copies along a leading member dim, builds
fused Adam optimisers over the stacked tensors (Adam is elementwise, so one
Adam over ``[K, ...]`` is K independent Adams), gathers resumed members' Adam
moments into them, soft-updates the stacked targets, and writes weights and
optimiser states back into the members (:meth:`StackedMembers.sync_to_members`).
"""

from __future__ import annotations

import torch
from torch import nn

from torchrl_gofar.training.fast_networks import (
    Unsupported,
    _Chain,
    _target_tensors,
    _tensordict_module,
)
from torchrl_gofar.training.fast_sampler import FastBatch

__all__ = ["StackedMembers"]


class StackedMembers:
    """Mixin of :class:`~torchrl_gofar.training.fast.FastGoFARStep`: the stacked-members machinery.

    Reads the step's ``algorithm``, ``algorithms`` and ``members`` (``None``
    for one run). A step names its networks in :meth:`_member_chains` (one
    member's ``name -> layers``; ``target_<name>`` entries are the target
    copies of ``<name>``), lists the main optimiser's networks, in its
    parameter-group order, in :attr:`_main_networks`, and takes the stacked
    weights in :meth:`_install_stacked`. A ``"disc"`` network gets the
    discriminator optimiser. For K members :meth:`_stack` replaces the
    step's ``optimizer`` / ``discriminator_optimizer`` with stacked ones.
    """

    #: the networks of the main optimiser, in the order of its parameter groups
    _main_networks: tuple[str, ...] = ("actor", "value")

    def _init_members(
        self,
        algorithms: list,
        samplers: list,
        precision: str,
        generators: list[torch.Generator | None] | None,
    ) -> None:
        """The members (one run: ``members is None``), their samplers and RNG streams."""
        if len(algorithms) != len(samplers) or not algorithms:
            raise ValueError("one sampler per algorithm")
        self.algorithms = list(algorithms)
        self.samplers = list(samplers)
        self.members = len(algorithms) if len(algorithms) > 1 else None
        self.generators = list(generators) if generators else [None] * len(algorithms)
        self.precision = precision
        self.device = samplers[0].device
        self.algorithm = self.algorithms[0]
        self.loss = self.algorithm.loss

    def sample(self) -> FastBatch:
        """One batch per member (stacked ``[K, B, ...]``), each from its own sampler."""
        if self.members is None:
            return self.samplers[0].sample()
        batches = [s.sample() for s in self.samplers]
        return FastBatch(*(torch.stack(parts) for parts in zip(*batches, strict=True)))

    def _apply_lr_schedules(self, step: int) -> None:
        """Every member's learning-rate schedule at ``step``, copied into the stacked optimisers."""
        algo = self.algorithm
        for a in self.algorithms:
            a._apply_lr_schedule(step)
        if self.members is not None and algo.lr_schedule != "constant":
            for opt, member_opt, _ in self._optimizer_pairs():
                for group, own in zip(opt.param_groups, member_opt(algo).param_groups, strict=True):
                    group["lr"] = own["lr"]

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
            make = (lambda t: t) if name.startswith("target_") else nn.Parameter
            layers = []
            for i, (_, b) in enumerate(per_member[0][name]):
                ws = make(torch.stack([m[name][i][0].detach() for m in per_member]).clone())
                bs = None
                if b is not None:
                    bs = make(torch.stack([m[name][i][1].detach() for m in per_member]).clone())
                layers.append((ws, bs))
            stacked[name] = layers
        self._stacked = stacked
        self._install_stacked(stacked)

        def params(name):
            return [t for pair in stacked[name] for t in pair if t is not None]

        # the members' own groups, in their order (e.g. actor at lr_actor, critic at lr_critic)
        lrs = [g["lr"] for g in first.optimizer.param_groups]
        groups = [
            {"params": params(name), "lr": lr}
            for name, lr in zip(self._main_networks, lrs, strict=True)
        ]
        self.optimizer = torch.optim.Adam(groups, fused=True)
        if "disc" in stacked:
            lr = first.discriminator_optimizer.param_groups[0]["lr"]
            self.discriminator_optimizer = torch.optim.Adam(
                [{"params": params("disc"), "lr": lr}], fused=True
            )
        self._load_optimizer_states()

    def _install_stacked(self, stacked: dict[str, list[tuple]]) -> None:
        """Point the step's chains at the stacked weights (GoFAR's networks)."""
        self.actor.chain = self.actor.chain.with_weights(stacked["actor"])
        self.value.chain = self.value.chain.with_weights(stacked["value"])
        if "target_value" in stacked:
            self.target_value = self.target_value.with_weights(stacked["target_value"])
        if self.disc is not None:
            self.disc = self.disc.with_weights(stacked["disc"])

    def _pairs(self, name: str, member: int):
        """(stacked tensor, the member's own tensor) for every tensor of network ``name``."""
        for (ws, bs), (w, b) in zip(
            self._stacked[name], self._member_layers[member][name], strict=True
        ):
            yield ws, w
            if bs is not None:
                yield bs, b

    def _optimizer_pairs(self):
        yield self.optimizer, lambda a: a.optimizer, self._main_networks
        if getattr(self, "disc", None) is not None:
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
            for name, target in self._stacked.items():
                if not name.startswith("target_"):
                    continue
                online = self._stacked[name.removeprefix("target_")]
                for (wt, bt), (w, b) in zip(target, online, strict=True):
                    wt.lerp_(w, weight)
                    if bt is not None:
                        bt.lerp_(b, weight)
