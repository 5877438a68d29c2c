"""Each default is written once, in ``torchrl_gofar/configs/``: the code's defaults agree with it.

A loss constructor's keyword default that is also a recipe hyper-parameter must
equal the value of the profile that constructor stands for (``GoFARLoss``: the
default profile ``gofar``; ``WGCSLLoss``: ``wgcsl``; ...), so that a user who
drops the loss into their own loop trains what the recipe trains (until
2026-12-25 ``GoFARLoss(dual_scale=1.0)`` sat beside the profile's 2.0).
"""

from __future__ import annotations

import inspect
from typing import Any

import pytest
from torch import nn

from torchrl_gofar.networks import make_actor, make_qvalue, make_value
from torchrl_gofar.objectives import (
    ActionableModelLoss,
    GoalDiscriminatorLoss,
    GoFARLoss,
    WGCSLLoss,
    gofar_variant,
    make_cql_loss,
    make_ddpg_her_loss,
    make_goal_discriminator,
    make_iql_loss,
)
from torchrl_gofar.training.algorithms import available_algorithms, resolve_params
from torchrl_gofar.training.defaults import algorithm_names, recipe_defaults
from torchrl_gofar.training.update_step import UpdateStep

#: (constructor, the profile whose yaml holds its defaults, {parameter: yaml key} where the
#: names differ; a parameter named like a yaml key is compared without being listed)
CONSTRUCTORS = [
    (GoFARLoss, "gofar", {"action_reduction": "actor_action_reduction"}),
    (GoalDiscriminatorLoss, "gofar", {"gradient_penalty_coeff": "gradient_penalty"}),
    (
        make_goal_discriminator,
        "gofar",
        {"hidden": "discriminator_hidden", "activation": "discriminator_activation"},
    ),
    (WGCSLLoss, "wgcsl", {}),
    # GCSLLoss has no hyper-parameter of its own; the profile's choice is the actor's form
    (make_actor, "gcsl", {}),
    (ActionableModelLoss, "am", {}),
    (make_ddpg_her_loss, "ddpg", {}),
    (make_iql_loss, "iql", {}),
    (make_cql_loss, "cql", {}),
    (make_actor, "gofar", {}),
    (make_value, "gofar", {}),
    (make_qvalue, "ddpg", {}),
]

_ACTIVATIONS = {nn.Tanh: "tanh", nn.ReLU: "relu"}


def _profile_values(profile: str) -> dict[str, Any]:
    """The profile's resolved values (``null`` / ``"variant"`` entries as the builder resolves them)."""
    values = resolve_params(profile, "FetchPush")
    if profile.startswith("gofar"):
        kwargs = {"divergence": values["divergence"], "relabel_ratio": values["relabel_ratio"]}
        if values["max_weight"] != "variant":
            kwargs["max_weight"] = values["max_weight"]
        values = {**values, **gofar_variant(values["variant"], **kwargs)["loss"]}
    return values


def _comparable(value: Any) -> Any:
    if isinstance(value, type) and value in _ACTIVATIONS:
        return _ACTIVATIONS[value]
    if isinstance(value, (list, tuple)):
        return [_comparable(v) for v in value]
    return value


@pytest.mark.parametrize(
    "constructor, profile, renamed",
    CONSTRUCTORS,
    ids=[f"{c[0].__name__}-{c[1]}" for c in CONSTRUCTORS],
)
def test_constructor_defaults_are_the_profiles(constructor, profile, renamed):
    values = _profile_values(profile)
    compared, differing = [], []
    for name, parameter in inspect.signature(constructor).parameters.items():
        key = renamed.get(name, name)
        if parameter.default is inspect.Parameter.empty or key not in values:
            continue
        compared.append(name)
        if _comparable(parameter.default) != _comparable(values[key]):
            differing.append(f"{name}={parameter.default!r} but {profile}.{key}={values[key]!r}")
    assert compared, f"{constructor.__name__}: no default compared with {profile}.yaml"
    assert not differing, differing
    # every renaming is still a parameter and a key (a rename cannot hide a comparison)
    assert set(renamed) <= set(compared), sorted(set(renamed) - set(compared))


def test_the_losses_compared_are_every_loss_the_recipe_builds():
    # the comparison covers each method's constructor: one profile per registered family
    families = {p.split("_")[0] for p in algorithm_names()}
    assert families <= {profile.split("_")[0] for _, profile, _ in CONSTRUCTORS}


def test_the_registry_builds_exactly_the_methods_with_a_defaults_file():
    assert available_algorithms() == algorithm_names()


def test_the_update_steps_defaults_are_the_recipes():
    top = recipe_defaults()
    signature = inspect.signature(UpdateStep).parameters
    assert signature["precision"].default == top["precision"]
    assert signature["compile"].default == top["compile"]
