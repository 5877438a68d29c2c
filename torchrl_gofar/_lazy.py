"""Package attributes that import their defining module on first use (PEP 562).

The packages' ``__init__`` files name where each public name lives and get their
module-level ``__getattr__`` / ``__dir__`` from :func:`lazy_exports`, so that
importing a package (e.g. ``torchrl_gofar.training`` for the recipe's config check)
loads none of the heavy modules behind it until a name is used.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Iterable, Mapping
from typing import Any


def lazy_exports(
    package: str, where: Mapping[str, str], public: Iterable[str]
) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """``(__getattr__, __dir__)`` for ``package``: ``where`` maps a name to its submodule
    (relative to ``package``), ``public`` is what ``dir()`` adds to the loaded names."""
    public = set(public)

    def __getattr__(name: str) -> Any:
        module = where.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(f"{package}.{module}"), name)
        vars(sys.modules[package])[name] = value  # later lookups skip __getattr__
        return value

    def __dir__() -> list[str]:
        return sorted(set(vars(sys.modules[package])) | public | set(where))

    return __getattr__, __dir__
