"""The scripted-expert base class, the random policy and the registry of scripted experts.

An expert is a plain callable usable as a TorchRL policy: ``policy(tensordict)``
reads ``observation`` and ``desired_goal`` and writes ``action`` (clamped to
``[-1, 1]``). :class:`_Expert` holds what every scripted expert shares (the
optional Gaussian action noise); the experts themselves live one per module of
this package and register a factory here with :func:`register_expert`, so this
module imports none of them. :func:`scripted_expert` looks a task's expert up.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch
from tensordict import TensorDictBase
from torch import Tensor

__all__ = [
    "ActionFunctionPolicy",
    "ExpertFactory",
    "RandomPolicy",
    "SCRIPTED_EXPERTS",
    "register_expert",
    "scripted_expert",
]

#: ``factory(noise, seed)``: the task's scripted expert with Gaussian action noise of
#: std ``noise`` drawn from a generator seeded with ``seed`` (``None``: torch's global RNG)
ExpertFactory = Callable[[float, int | None], Any]

#: task name -> factory of its scripted expert, filled by the expert modules of this package
SCRIPTED_EXPERTS: dict[str, ExpertFactory] = {}


class _Expert:
    """Base: ``__call__(td)`` writes ``td["action"] = self.act(obs, goal)``."""

    def __init__(self, noise: float = 0.0, generator: torch.Generator | None = None) -> None:
        if noise < 0:
            raise ValueError(f"noise must be non-negative, got {noise}.")
        self.noise = float(noise)
        self.generator = generator

    @classmethod
    def scripted(cls, noise: float = 0.0, seed: int | None = None) -> _Expert:
        """The expert as :func:`scripted_expert` builds it (an :data:`ExpertFactory`)."""
        if not noise:
            return cls()
        generator = torch.Generator().manual_seed(int(seed)) if seed is not None else None
        return cls(noise=noise, generator=generator)

    def act(self, observation: Tensor, goal: Tensor) -> Tensor:
        raise NotImplementedError

    def action(self, observation: Tensor, goal: Tensor) -> Tensor:
        """The action :meth:`__call__` writes: :meth:`act`, plus the noise, clamped to [-1, 1]."""
        action = self.act(observation, goal)
        if self.noise:
            action = action + self.noise * torch.randn(
                action.shape, generator=self.generator, device=action.device, dtype=action.dtype
            )
        return action.clamp(-1, 1)

    def __call__(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = self.action(tensordict.get("observation"), tensordict.get("desired_goal"))
        tensordict.set("action", action)
        return tensordict

    def __repr__(self) -> str:
        return f"{type(self).__name__}(noise={self.noise})"


class RandomPolicy(_Expert):
    """Uniform actions in ``[-1, 1]^action_dim`` (the behaviour of random datasets)."""

    def __init__(self, action_dim: int, generator: torch.Generator | None = None) -> None:
        super().__init__(generator=generator)
        self.action_dim = int(action_dim)

    def act(self, observation: Tensor, goal: Tensor) -> Tensor:
        shape = (*observation.shape[:-1], self.action_dim)
        return torch.rand(shape, generator=self.generator, device=observation.device) * 2 - 1

    def __repr__(self) -> str:
        return f"RandomPolicy(action_dim={self.action_dim})"


class ActionFunctionPolicy(_Expert):
    """Wrap ``fn(observation, desired_goal) -> action`` as a policy (picklable if fn is)."""

    def __init__(self, fn, **kwargs) -> None:
        super().__init__(**kwargs)
        self.fn = fn

    def act(self, observation: Tensor, goal: Tensor) -> Tensor:
        return self.fn(observation, goal)

    def __repr__(self) -> str:
        return f"ActionFunctionPolicy({getattr(self.fn, '__name__', self.fn)})"


def register_expert(task: str, factory: ExpertFactory, *, overwrite: bool = False) -> ExpertFactory:
    """Make ``factory`` (an :data:`ExpertFactory`) the scripted expert of ``task``."""
    if task in SCRIPTED_EXPERTS and not overwrite:
        raise ValueError(f"A scripted expert for {task!r} is already registered.")
    SCRIPTED_EXPERTS[task] = factory
    return factory


def scripted_expert(task: str, noise: float = 0.0, seed: int | None = None):
    """The scripted expert policy of ``task`` (see :data:`SCRIPTED_EXPERTS`).

    ``noise``: std of i.i.d. Gaussian noise added to every action (then clipped to
    ``[-1, 1]``), drawn from a generator seeded with ``seed`` (``None``: torch's global
    RNG), e.g. to make an expert less consistent than the script (a trained agent's data
    varies more).
    """
    if noise < 0:
        raise ValueError(f"noise must be non-negative, got {noise}.")
    factory = SCRIPTED_EXPERTS.get(task)
    if factory is None:
        raise ValueError(
            f"No scripted expert for {task!r} (experts exist for {list(SCRIPTED_EXPERTS)}); "
            "train one (recipes/train_her_expert.py) and pass the policy instead."
        )
    return factory(noise, seed)
