"""Objects named by an import path (``package.module:Name``), checked before anything is called.

A config value such as ``algorithm.divergence=mypkg.divs:SmoothTV`` names code
in the user's own package. :func:`resolve_plugin` imports the module (which runs
its top-level code, as any import does), looks the name up without calling
anything, and returns it only if it is a subclass of the expected base class,
an instance of one, or a ``functools.partial`` of a subclass: an import path to
``tempfile:mkdtemp`` or ``os:abort`` is refused, never called.

The module is looked for where Python would, and also in the working
directory when it is not importable otherwise: ``python recipes/train.py``
puts ``recipes/`` on ``sys.path``, not the directory it is run from, so a
user's ``mypkg/`` beside them would not be found.
"""

from __future__ import annotations

import functools
import importlib
import importlib.util
import os
import re
import sys
from pathlib import Path
from typing import Any

__all__ = ["is_import_path", "resolve_plugin"]

#: ``package.module:Name`` (``Name`` may be dotted: ``Outer.Inner``)
_IMPORT_PATH = re.compile(r"^[A-Za-z_]\w*(\.[A-Za-z_]\w*)*:[A-Za-z_]\w*(\.[A-Za-z_]\w*)*$")
_MISSING = object()


def is_import_path(value: object) -> bool:
    """Whether ``value`` is spelled as an import path ``package.module:Name``.

    >>> is_import_path("mypkg.divs:SmoothTV"), is_import_path("chi2"), is_import_path("os:abort()")
    (True, False, False)
    """
    return isinstance(value, str) and bool(_IMPORT_PATH.match(value.strip()))


def _import_module(path: str, module_name: str, what: str):
    top = module_name.split(".")[0]
    cwd = os.getcwd()
    if importlib.util.find_spec(top) is None and cwd not in sys.path:
        here = Path(cwd)
        if (here / top / "__init__.py").is_file() or (here / f"{top}.py").is_file():
            sys.path.append(cwd)  # at the end: it never shadows an installed package
    try:
        return importlib.import_module(module_name)
    except ImportError as err:
        raise ValueError(
            f"{what} {path!r}: cannot import {module_name!r} ({err}); run from the "
            f"directory that holds {top}/ (or {top}.py), or add that directory to PYTHONPATH."
        ) from None


def resolve_plugin(path: str, base: type, what: str) -> Any:
    """The object ``path`` names if it is a ``base`` subclass, instance or partial of one.

    Args:
        path: ``package.module:Name``.
        base: the class the object must be (or subclass).
        what: the kind of object, for the messages (``"f-divergence"``).

    Raises:
        ValueError: one line naming ``path``: misspelled, not importable (saying how
            to make it importable), no such name, or not a ``base`` (not called).
    """
    if not is_import_path(path):
        raise ValueError(f"{what} {path!r}: an import path is spelled 'package.module:ClassName'.")
    module_name, _, attr = path.strip().partition(":")
    obj = _import_module(path, module_name, what)
    for part in attr.split("."):
        # a plain lookup in the namespace: no property or module __getattr__ runs
        obj = vars(obj).get(part, _MISSING) if hasattr(obj, "__dict__") else _MISSING
        if obj is _MISSING:
            raise ValueError(
                f"{what} {path!r}: {module_name} has no {base.__name__} named {attr!r}."
            )
    target = obj.func if isinstance(obj, functools.partial) else obj
    if isinstance(obj, base) or (isinstance(target, type) and issubclass(target, base)):
        return obj
    raise ValueError(
        f"{what} {path!r}: {attr} is a {type(obj).__name__}, not a subclass or instance of "
        f"{base.__name__}, so it was not called; point the path at a class that subclasses "
        f"{base.__module__}.{base.__name__}."
    )
