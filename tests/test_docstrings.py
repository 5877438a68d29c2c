"""Run the docstring examples of every module of the package (they are documentation).

Every module is collected (``pkgutil.walk_packages``), so an example added
anywhere runs here; the listed modules must have examples.
"""

from __future__ import annotations

import doctest
import importlib
import pkgutil

import pytest

import torchrl_gofar

#: modules whose docstrings must hold examples (the public API's main pages)
MUST_HAVE_EXAMPLES = {
    "torchrl_gofar.divergences",
    "torchrl_gofar.objectives.gofar",
    "torchrl_gofar.objectives.actionable_model",
    "torchrl_gofar.objectives.ddpg_her",
    "torchrl_gofar.objectives.offline_torchrl",
    "torchrl_gofar.objectives.stacked",
    "torchrl_gofar.data.relabel",
    "torchrl_gofar.training.config",
    "torchrl_gofar.training.algorithms",
    "torchrl_gofar.training.defaults",
}

MODULES = sorted(
    info.name
    for info in pkgutil.walk_packages(torchrl_gofar.__path__, prefix="torchrl_gofar.")
    if not info.name.split(".")[-1].startswith("__")
)


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    if name.startswith("torchrl_gofar.tune.") or name.endswith(("_ray", "ray_collect")):
        pytest.importorskip("ray")
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    if name in MUST_HAVE_EXAMPLES:
        assert result.attempted > 0, f"{name} has no docstring examples"
    assert result.failed == 0


def test_every_listed_module_exists():
    assert MUST_HAVE_EXAMPLES <= set(MODULES)
