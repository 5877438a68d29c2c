"""``UpdateStep``: one training update of an offline method, built from its TorchRL pieces.

The recipe's :class:`~torchrl_gofar.training.Trainer` trains with exactly this
object, and a TorchRL user builds the same one in their own loop from a replay
buffer (with :class:`~torchrl_gofar.data.HindsightRelabel` as its transform),
the loss modules, their optimisers and a :class:`~torchrl.objectives.SoftUpdate`.
One call does, in this order::

    [discriminator steps on their own batches, when the cycle is due]
    sample -> (relabel: the buffer's transform)
           -> discriminator loss -> backward -> discriminator optimiser step
           -> reward (the *updated* discriminator's logit, no grad)
           -> main loss -> backward -> optimiser step
           -> target lerp (every ``target_update_every`` updates)

which is the public GoFAR code's order (its discriminator is trained before the
value and policy update of the same cycle, and the reward is read from it
afterwards). ``docs/gofar_loss.md`` shows the hand-written loop this wraps.

``compile=True`` compiles the whole update into one graph (``fullgraph=True``:
zero graph breaks): the losses' forwards, their gradients
(``torch.autograd.grad``, traced), the Adam steps and the target lerp. The
optimiser step inside the graph is Adam's arithmetic written as tensor ops on
the optimiser's own state (``exp_avg``, ``exp_avg_sq``, ``step``, so
``optimizer.state_dict()`` checkpoints stay valid) with the learning rates as
tensors (a scheduled rate does not recompile); ``torch.optim.Adam.step`` itself
graph-breaks (``torch._dynamo.graph_break()`` in torch.optim). The eager step
uses torch's fused Adam; both give the same update to float rounding
(``tests/test_update_step.py``). Sampling stays eager: the replay buffer's
lock and storage length are opaque to the compiler. ``precision="bf16"`` runs
the losses under ``torch.autocast`` (weights, optimiser state and the loss
arithmetic stay float32: the library's networks hand float32 back).

No host synchronisation happens in a step: the statistics come back as
detached device tensors, read by the caller when it chooses.
"""

from __future__ import annotations

import contextlib
import types
from collections.abc import Callable, Mapping
from typing import Any

import torch
from tensordict import TensorDictBase
from torch import Tensor, nn
from torchrl.modules import MLP
from torchrl.objectives import LossModule, SoftUpdate

from torchrl_gofar.networks import GoalConditionedMLP
from torchrl_gofar.training.schema import PRECISIONS

__all__ = ["PRECISIONS", "UpdateStep", "autocast_context"]


def autocast_context(
    precision: str, device: torch.device | str, *, cache: bool = True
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
    device = torch.device(device)
    return torch.autocast(device_type=device.type, dtype=torch.bfloat16, cache_enabled=cache)


def _loss_terms(out: TensorDictBase, exclude: tuple[str, ...]) -> Tensor:
    terms = [v for k, v in out.items() if k.startswith("loss_") and k not in exclude]
    if not terms:
        raise ValueError(f"the loss returned no loss_* entry to optimise (got {list(out.keys())})")
    return sum(terms)


class UpdateStep:
    """One gradient update of an offline (goal-conditioned) method: sample, losses, steps.

    Args:
        loss: the main TorchRL loss; the sum of its ``loss_*`` outputs (but
            ``exclude_terms``) is minimised by ``optimizer``.
        optimizer: the main loss's optimiser (one parameter group per network
            is the same as one optimiser per network: each term's gradient
            reaches only its own networks).
        replay_buffer: where batches come from (``sample()``); typically a
            :class:`~torchrl.data.ReplayBuffer` over the dataset with a
            :class:`~torchrl_gofar.data.HindsightRelabel` transform. May be
            ``None`` when every batch is passed to :meth:`update`.

    Keyword Args:
        discriminator_loss: optional goal discriminator loss (GoFAR's
            :class:`~torchrl_gofar.objectives.GoalDiscriminatorLoss`).
        discriminator_optimizer: its optimiser (required with it).
        reward: optional module that rewrites ``("next", "reward")`` before
            the main loss (:class:`~torchrl_gofar.objectives.GoalDiscriminatorReward`);
            run without gradients, after the discriminator's step.
        discriminator_cycle: ``None`` (default): one discriminator step per
            update, on the update's batch. ``n``: the public code's cadence,
            ``n`` discriminator steps, each on its own batch, before every
            ``n``-th update (the ``n`` updates then skip it).
        target_updater: a :class:`~torchrl.objectives.SoftUpdate` (or any
            object with ``step()``) applied after the optimiser step.
        target_update_every: apply it once every this many updates.
        exclude_terms: ``loss_*`` outputs reported but not optimised.
        lr_schedule: called as ``lr_schedule(update)`` before the optimiser
            steps of that update (e.g. to set scheduled learning rates).
        precision: ``"fp32"`` or ``"bf16"`` (autocast around the losses).
        compile: compile the whole update (losses, gradients, Adam steps, target lerp)
            into one graph with ``torch.compile(fullgraph=True)``; needs ``torch.optim.Adam``
            optimisers (no weight decay, amsgrad or maximize) and a TorchRL ``SoftUpdate``.
        running_normalizers: ``{batch key: InputNormalizer}``, e.g. the networks'
            observation and goal normalisers under ``"observation"`` / ``"desired_goal"``:
            each update first adds its sampled, relabelled batch's values to their
            statistics (the public HER / GoFAR code's normaliser, updated from every
            batch before it is used), and copies the new statistics into the loss's
            target networks (TorchRL keeps separate target buffers). ``None``
            (default): the statistics stay as built (e.g. fixed dataset statistics).
        loss_bound: every ``loss*`` statistic of every update is watched on the
            device (no host sync): a non-finite value, or one whose magnitude
            exceeds this bound (``None``: only non-finite ones), is recorded
            with its first update; :meth:`health` reads the record.

    Examples:
        >>> import torch
        >>> from torchrl_gofar.envs import get_task
        >>> from torchrl_gofar.data import HindsightRelabel
        >>> from torchrl_gofar.data.collection import collect
        >>> from torchrl_gofar.networks import normalizers_from_dataset
        >>> from torchrl_gofar.training import build_algorithm, UpdateStep
        >>> data = collect("PointMass", "random", num_episodes=4, seed=0, progress=False)
        >>> task = get_task("PointMass")
        >>> algo = build_algorithm("gofar", task, normalizers_from_dataset(data), {"hidden": [32]})
        >>> relabel = HindsightRelabel.from_dataset(data, **algo.relabel)
        >>> buffer = data.to_replay_buffer(64, transforms=[relabel])
        >>> step = UpdateStep.from_algorithm(algo, buffer)
        >>> stats = [step(k) for k in range(3)]
        >>> sorted(k for k in stats[-1] if k.startswith("loss_"))
        ['loss_actor', 'loss_value']
    """

    def __init__(
        self,
        loss: LossModule,
        optimizer: torch.optim.Optimizer,
        replay_buffer: Any = None,
        *,
        discriminator_loss: LossModule | None = None,
        discriminator_optimizer: torch.optim.Optimizer | None = None,
        reward: nn.Module | None = None,
        discriminator_cycle: int | None = None,
        target_updater: SoftUpdate | None = None,
        target_update_every: int = 1,
        exclude_terms: tuple[str, ...] = (),
        lr_schedule: Callable[[int], None] | None = None,
        precision: str = "fp32",
        compile: bool = False,
        running_normalizers: Mapping[str, nn.Module] | None = None,
        loss_bound: float | None = None,
    ) -> None:
        if precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}.")
        if (discriminator_loss is None) != (discriminator_optimizer is None):
            raise ValueError("give discriminator_loss and discriminator_optimizer together.")
        if discriminator_cycle is not None and int(discriminator_cycle) < 1:
            raise ValueError(f"discriminator_cycle must be >= 1, got {discriminator_cycle}.")
        if int(target_update_every) < 1:
            raise ValueError(f"target_update_every must be >= 1, got {target_update_every}.")
        self.loss = loss
        self.optimizer = optimizer
        self.replay_buffer = replay_buffer
        self.discriminator_loss = discriminator_loss
        self.discriminator_optimizer = discriminator_optimizer
        self.reward = reward
        self.discriminator_cycle = (
            int(discriminator_cycle)
            if discriminator_cycle is not None and discriminator_loss is not None
            else None
        )
        self.target_updater = target_updater
        self.target_update_every = int(target_update_every)
        self.exclude_terms = tuple(exclude_terms)
        self.lr_schedule = lr_schedule
        self.precision = precision
        self.compiled = bool(compile)
        self.device = next(iter(loss.parameters())).device
        self.running_normalizers = dict(running_normalizers or {})
        self._normalizer_copies = {
            key: _normalizer_copies(loss, normalizer)
            for key, normalizer in self.running_normalizers.items()
        }
        # TorchRL losses build in_keys lazily; built now, a compiled call's guards see
        # the same object on every call (else the second call recompiles)
        for built in (loss, discriminator_loss):
            getattr(built, "in_keys", None)  # a loss may not declare in_keys at all
        if precision != "fp32":
            # autocast runs the matmuls in bfloat16; the networks hand float32 back, so
            # the losses' arithmetic (residuals, squares, log-sum-exp) stays float32
            _float_outputs(loss, discriminator_loss, reward)
        # with CUDA graphs a compiled call's outputs live in the graph's buffers, which the
        # next replay overwrites: the statistics are cloned out
        self._clone_stats = bool(compile) and self.device.type == "cuda"
        if compile:
            self._build_compiled()
        self._last_discriminator: dict[str, Tensor] | None = None
        if loss_bound is not None and not loss_bound > 0:
            raise ValueError(f"loss_bound must be positive or None, got {loss_bound}.")
        self.loss_bound = loss_bound
        self._watched: list[str] = []
        self._first_bad: Tensor | None = None  # per watched statistic: first bad update or -1

    def _build_compiled(self) -> None:
        """The compiled step's pieces: Adam as traced arithmetic, the target pairs, the graphs."""
        self._adam = _TracedAdam(self.optimizer)
        self._discriminator_adam = (
            _TracedAdam(self.discriminator_optimizer)
            if self.discriminator_loss is not None
            else None
        )
        self._target_pairs = _target_pairs(self.target_updater)
        # fallback_random: the losses' random draws (the penalty's interpolates, AM's
        # random actions) come from torch's generator as in eager mode, not from
        # inductor's own, so a compiled run draws what an eager one draws. On a GPU
        # the graphs are replayed as CUDA graphs (mode="reduce-overhead"'s option);
        # NOT yet run on a GPU (docs/performance.md)
        options = {"fallback_random": True, "triton.cudagraphs": self._clone_stats}
        kw = {"fullgraph": True, "dynamic": False, "options": options}
        self._compiled_update = torch.compile(_own_code(self._traced_update), **kw)
        self._compiled_discriminator = torch.compile(_own_code(self._traced_discriminator), **kw)

    @classmethod
    def from_algorithm(
        cls,
        algorithm: Any,
        replay_buffer: Any = None,
        *,
        precision: str = "fp32",
        compile: bool = False,
        running_normalizers: Mapping[str, nn.Module] | None = None,
        loss_bound: float | None = None,
    ) -> UpdateStep:
        """The step of an :class:`~torchrl_gofar.training.OfflineAlgorithm` (its losses,
        optimisers, target updater, discriminator cadence and learning-rate schedule)."""
        return cls(
            algorithm.loss,
            algorithm.optimizer,
            replay_buffer,
            discriminator_loss=algorithm.discriminator_loss,
            discriminator_optimizer=algorithm.discriminator_optimizer,
            reward=algorithm.reward,
            discriminator_cycle=algorithm.discriminator_cycle,
            target_updater=algorithm.target_updater,
            target_update_every=algorithm.target_update_every,
            exclude_terms=algorithm.exclude_terms,
            lr_schedule=algorithm.apply_lr_schedule,
            precision=precision,
            compile=compile,
            running_normalizers=running_normalizers,
            loss_bound=loss_bound,
        )

    # ------------------------------------------------------------------ pieces
    def sample(self) -> TensorDictBase:
        """A batch from the replay buffer (relabelled by its transform)."""
        if self.replay_buffer is None:
            raise ValueError("this UpdateStep has no replay buffer: pass batches to update().")
        return self.replay_buffer.sample()

    def discriminator_due(self, update: int) -> int:
        """How many discriminator steps, on their own batches, come before ``update``."""
        cycle = self.discriminator_cycle
        return cycle if cycle is not None and update % cycle == 0 else 0

    # autocast's cache of bfloat16 weight copies lives inside each ``with`` block, which
    # closes before backward and the optimiser step: no forward sees pre-step weights
    def _discriminator_terms(self, batch: TensorDictBase) -> tuple[TensorDictBase, Tensor]:
        with autocast_context(self.precision, self.device):
            out = self.discriminator_loss(batch)
            return out, _loss_terms(out, ())

    def _main_terms(self, batch: TensorDictBase) -> tuple[TensorDictBase, Tensor]:
        with autocast_context(self.precision, self.device):
            if self.reward is not None:
                with torch.no_grad():
                    batch = self.reward(batch)
            out = self.loss(batch)
            return out, _loss_terms(out, self.exclude_terms)

    # the eager step: backward, then the optimiser's own step (by the caller)
    def _discriminator_backward(self, batch: TensorDictBase) -> dict[str, Tensor]:
        out, total = self._discriminator_terms(batch)
        total.backward()
        return _scalars(out)

    def _main_backward(self, batch: TensorDictBase) -> dict[str, Tensor]:
        out, total = self._main_terms(batch)
        total.backward()
        return _scalars(out)

    # the compiled step: one graph per (discriminator step?, target lerp?) combination
    def _traced_discriminator(
        self, batch: TensorDictBase, state: list[list[Tensor]]
    ) -> dict[str, Tensor]:
        out, total = self._discriminator_terms(batch.copy())
        self._discriminator_adam.step(total, state)
        return _scalars(out)

    def _traced_update(
        self,
        batch: TensorDictBase,
        state: list[list[Tensor]],
        discriminator_state: list[list[Tensor]] | None,
        target_lerp: bool,
    ) -> tuple[dict[str, Tensor], dict[str, Tensor] | None]:
        # what a loss writes into its input (TorchRL's IQL / CQL write their actions'
        # distribution parameters) stays in the copy: no graph output, nothing to backward twice
        batch = batch.copy()
        disc = None
        if discriminator_state is not None:
            disc = self._traced_discriminator(batch, discriminator_state)
        out, total = self._main_terms(batch)
        self._adam.step(total, state)
        if target_lerp:
            with torch.no_grad():
                for source, target, weight in self._target_pairs:
                    target.lerp_(source, weight)
        return _scalars(out), disc

    def discriminator_update(self, batch: TensorDictBase) -> dict[str, Tensor] | None:
        """One discriminator step on ``batch``; its statistics (``None`` without one)."""
        if self.discriminator_loss is None:
            return None
        if self.compiled:
            with torch._dynamo.config.patch(trace_autograd_ops=True):
                stats = self._compiled_discriminator(batch, self._discriminator_adam.state())
            stats = _cloned(stats) if self._clone_stats else stats
        else:
            opt = self.discriminator_optimizer
            opt.zero_grad(set_to_none=True)
            stats = self._discriminator_backward(batch)
            opt.step()
        self._last_discriminator = stats
        return stats

    def update(self, batch: TensorDictBase, update: int) -> dict[str, Tensor]:
        """One update on a relabelled ``batch``; ``update`` counts from 0.

        Runs the interleaved discriminator step first (when there is no cycle).
        Returns detached scalars (losses and the losses' diagnostics, the last
        discriminator step's under ``discriminator/``) without reading them on the host.
        """
        if self.lr_schedule is not None:
            self.lr_schedule(update)
        if self.running_normalizers:
            self._update_normalizers(batch)
        lerp = self.target_updater is not None and (update + 1) % self.target_update_every == 0
        interleaved = self.discriminator_loss is not None and self.discriminator_cycle is None
        if self.compiled:
            disc_state = self._discriminator_adam.state() if interleaved else None
            with torch._dynamo.config.patch(trace_autograd_ops=True):
                stats, disc = self._compiled_update(batch, self._adam.state(), disc_state, lerp)
            if self._clone_stats:
                stats, disc = _cloned(stats), disc and _cloned(disc)
            self._last_discriminator = disc if interleaved else self._last_discriminator
        else:
            if interleaved:
                self.discriminator_update(batch)
            self.optimizer.zero_grad(set_to_none=True)
            stats = self._main_backward(batch)
            self.optimizer.step()
            if lerp:
                self.target_updater.step()
        disc = self._last_discriminator
        if disc is not None:
            stats = {**stats, **{f"discriminator/{k}": v for k, v in disc.items()}}
        self._watch(stats, update)
        return stats

    @torch.no_grad()
    def _update_normalizers(self, batch: TensorDictBase) -> None:
        # eager and in place, on the loss's own buffers (what the compiled graph reads as
        # inputs), then copied into the other copies: the target networks' and whatever
        # the module's attributes hold (a compiled TorchRL loss may leave the module's
        # buffers pointing at its target copy after a call)
        buffers = dict(self.loss.named_buffers())
        for key, normalizer in self.running_normalizers.items():
            fields = [name for name, _ in normalizer.named_buffers(recurse=False)]
            prefixes = self._normalizer_copies[key]
            first = {f: buffers[f"{prefixes[0]}.{f}"] for f in fields}
            normalizer.update(batch.get(key), buffers=first)
            current = dict(normalizer.named_buffers(recurse=False))
            for f in fields:
                copies = [buffers[f"{p}.{f}"] for p in prefixes[1:]] + [current[f]]
                for copy in copies:
                    if copy.data_ptr() != first[f].data_ptr():
                        copy.copy_(first[f])

    # ------------------------------------------------------------------ health
    def _watch(self, stats: dict[str, Tensor], update: int) -> None:
        """Record, on the device, the first update at which each loss went bad."""
        keys = [k for k in stats if "loss" in k]
        if not keys:
            return
        values = torch.stack([stats[k].float() for k in keys])
        bad = ~torch.isfinite(values)
        if self.loss_bound is not None:
            bad = bad | (values.abs() > self.loss_bound)
        if keys != self._watched or self._first_bad is None:
            self._watched = keys
            self._first_bad = torch.full((len(keys),), -1, dtype=torch.int64, device=bad.device)
        newly = bad & (self._first_bad < 0)
        self._first_bad = torch.where(
            newly, torch.full_like(self._first_bad, update), self._first_bad
        )

    def health(self) -> str | None:
        """``None`` if every watched loss stayed finite (and within ``loss_bound``), else
        which went bad first and at which update. One host read."""
        if self._first_bad is None:
            return None
        first = self._first_bad.tolist()
        bad = sorted((f, k) for f, k in zip(first, self._watched, strict=True) if f >= 0)
        if not bad:
            return None
        update = bad[0][0]
        terms = ", ".join(k for f, k in bad if f == update)
        what = (
            "non-finite"
            if self.loss_bound is None
            else f"non-finite or beyond +-{self.loss_bound:g}"
        )
        return f"{terms} {what} (first at update {update})"

    def reset_health(self) -> None:
        """Forget the record (e.g. after a checkpoint was restored)."""
        self._first_bad = None

    def __call__(self, update: int) -> dict[str, Tensor]:
        """The whole update number ``update``: due discriminator steps, sample, update."""
        for _ in range(self.discriminator_due(update)):
            self.discriminator_update(self.sample())
        return self.update(self.sample(), update)


def _normalizer_copies(loss: nn.Module, normalizer: nn.Module) -> list[str]:
    """Where ``loss`` holds ``normalizer``'s buffers: module paths, online copies first.

    A TorchRL loss's online parameters share the modules' storage (found by
    storage at construction), its ``target_*`` ones are copies beside them.
    """
    owned = {b.data_ptr() for b in normalizer.buffers(recurse=False)}
    buffers = dict(loss.named_buffers())
    online: list[str] = []
    for name, buffer in buffers.items():
        prefix = name.rpartition(".")[0]
        if not name.startswith("target_") and buffer.data_ptr() in owned and prefix not in online:
            online.append(prefix)
    if not online:
        raise ValueError(
            f"running_normalizers: {type(normalizer).__name__} is not among the loss's buffers "
            "(give the normalisers the loss's networks were built with)."
        )
    targets = [f"target_{p}" for p in online if any(n.startswith(f"target_{p}.") for n in buffers)]
    return online + targets


def _own_code(method: Callable) -> Callable:
    """The bound ``method`` with a code object of its own.

    ``torch.compile`` keeps its graphs per code object, guarded on ``self``: every
    ``UpdateStep`` in a process (stacked seeds, tests) would share one cache and
    reach its recompile limit, which ``fullgraph=True`` turns into an error.
    """
    f = method.__func__
    fresh = types.FunctionType(
        f.__code__.replace(), f.__globals__, f.__name__, f.__defaults__, f.__closure__
    )
    return types.MethodType(fresh, method.__self__)


def _scalars(out: TensorDictBase) -> dict[str, Tensor]:
    return {k: v.detach() for k, v in out.items() if v.numel() == 1}


def _cloned(stats: dict[str, Tensor]) -> dict[str, Tensor]:
    return {k: v.clone() for k, v in stats.items()}


class _TracedAdam:
    """``torch.optim.Adam``'s update as tensor ops on the optimiser's own state.

    What the compiled step runs in place of ``optimizer.step()`` (which breaks
    the graph): the same arithmetic as torch's Adam (``exp_avg`` lerped to the
    gradient, ``exp_avg_sq`` by ``beta2``, bias corrections from the per-tensor
    ``step``, ``lr / (1 - beta1^t) * exp_avg / (sqrt(exp_avg_sq / (1 - beta2^t)) + eps)``),
    on the tensors ``optimizer.state`` holds, so the optimiser's ``state_dict``
    checkpoints and resumes either step. The learning rates are tensors refreshed
    from the parameter groups at every call (a schedule changes values, not the graph).
    """

    def __init__(self, optimizer: torch.optim.Optimizer) -> None:
        if type(optimizer) is not torch.optim.Adam:
            raise ValueError(
                "compile=True compiles the optimiser step as Adam's arithmetic and needs a "
                f"torch.optim.Adam; got {type(optimizer).__name__} (use compile=False)."
            )
        for group in optimizer.param_groups:
            unsupported = {
                k: group[k]
                for k in ("weight_decay", "amsgrad", "maximize", "differentiable")
                if group.get(k)
            }
            if unsupported:
                raise ValueError(f"compile=True supports plain Adam only; got {unsupported}.")
        self.optimizer = optimizer
        self.params = [[p for p in g["params"] if p.requires_grad] for g in optimizer.param_groups]
        device = self.params[0][0].device
        self.lrs = [torch.tensor(float(g["lr"]), device=device) for g in optimizer.param_groups]
        # the traced step reads these constants, never the parameter groups: the compiler
        # guards every value of a dict it iterates, so a scheduled lr would recompile per update
        self.hyper = [_adam_constants(g) for g in optimizer.param_groups]

    def state(self) -> list[list[Tensor]]:
        """Per group: the learning rate, then (step, exp_avg, exp_avg_sq) of each parameter
        (created as torch's Adam creates them, on first use)."""
        out = []
        for lr, group, params, hyper in zip(
            self.lrs, self.optimizer.param_groups, self.params, self.hyper, strict=True
        ):
            if _adam_constants(group) != hyper:
                raise ValueError(
                    "compile=True: Adam's betas / eps changed after the step was built "
                    f"({hyper} -> {_adam_constants(group)}); build a new UpdateStep."
                )
            lr.fill_(float(group["lr"]))
            tensors = [lr]
            for p in params:
                st = self.optimizer.state[p]
                if not st:
                    st["step"] = torch.zeros((), dtype=torch.float32, device=p.device)
                    st["exp_avg"] = torch.zeros_like(p, memory_format=torch.preserve_format)
                    st["exp_avg_sq"] = torch.zeros_like(p, memory_format=torch.preserve_format)
                tensors += [st["step"], st["exp_avg"], st["exp_avg_sq"]]
            out.append(tensors)
        return out

    def step(self, total: Tensor, state: list[list[Tensor]]) -> None:
        flat = [p for params in self.params for p in params]
        grads = iter(torch.autograd.grad(total, flat, allow_unused=True))
        for (beta1, beta2, eps), params, tensors in zip(
            self.hyper, self.params, state, strict=True
        ):
            lr = tensors[0]
            with torch.no_grad():
                for i, p in enumerate(params):
                    grad = next(grads)
                    if grad is None:  # torch's Adam skips a parameter without a gradient
                        continue
                    step, exp_avg, exp_avg_sq = tensors[1 + 3 * i : 4 + 3 * i]
                    step.add_(1)
                    exp_avg.lerp_(grad, 1 - beta1)
                    exp_avg_sq.mul_(beta2).addcmul_(grad, grad, value=1 - beta2)
                    bias1 = 1 - beta1**step
                    bias2 = (1 - beta2**step).sqrt()
                    denom = (exp_avg_sq.sqrt() / bias2).add_(eps)
                    p.sub_((lr / bias1) * exp_avg / denom)


def _adam_constants(group: Mapping[str, Any]) -> tuple[float, float, float]:
    beta1, beta2 = group["betas"]
    return float(beta1), float(beta2), float(group["eps"])


def _target_pairs(updater: Any) -> list[tuple[Tensor, Tensor, float]]:
    """``(source, target, weight)`` per leaf of a TorchRL SoftUpdate (its ``lerp_``)."""
    if updater is None:
        return []
    if not isinstance(updater, SoftUpdate):
        raise ValueError(
            "compile=True lerps the targets inside the compiled step and needs a TorchRL "
            f"SoftUpdate; got {type(updater).__name__} (use compile=False)."
        )
    pairs = []
    for key, source in updater._sources.items():
        target = updater._targets.get(f"target_{key}")
        if isinstance(source, Tensor):
            pairs.append((source, target, 1 - updater.eps))
            continue
        for leaf in source.keys(True, True):
            pairs.append((source.get(leaf), target.get(leaf), 1 - updater.eps))
    return pairs


def _float_outputs(*modules: nn.Module | None) -> None:
    seen: set[int] = set()
    for root in modules:
        if root is None:
            continue
        for module in root.modules():
            if isinstance(module, (GoalConditionedMLP, MLP)) and id(module) not in seen:
                seen.add(id(module))
                if not getattr(module, "_gofar_float_output", False):
                    module.register_forward_hook(_float_output)
                    module._gofar_float_output = True


def _float_output(module: nn.Module, args: Any, output: Any) -> Any:
    if isinstance(output, torch.Tensor) and output.is_floating_point():
        return output.float()
    if isinstance(output, tuple):
        return tuple(o.float() if isinstance(o, torch.Tensor) else o for o in output)
    return output
