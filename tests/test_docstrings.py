"""Run the docstring examples of the public modules (they are documentation)."""

from __future__ import annotations

import doctest
import importlib

import pytest

MODULES = [
    "torchrl_gofar.divergences",
    "torchrl_gofar.objectives.gofar",
    "torchrl_gofar.objectives.discriminator",
    "torchrl_gofar.objectives.actionable_model",
    "torchrl_gofar.objectives.ddpg_her",
    "torchrl_gofar.objectives.offline_torchrl",
    "torchrl_gofar.data.relabel",
]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0, f"{name} has no docstring examples"
    assert result.failed == 0
