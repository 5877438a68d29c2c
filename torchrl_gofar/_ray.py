"""What the Ray backends share: the optional import, connecting, fault injection for tests.

Ray is an optional dependency (``pip install 'torchrl-gofar[ray]'``); nothing
here imports it at module level, so the package works without it.
"""

from __future__ import annotations

import os
from typing import Any

__all__ = ["RayNotInstalledError", "claim_kill", "init_ray", "kill_once_marker", "require_ray"]

#: test hook: a path; the first Ray worker that creates this file exits at once
#: (``os._exit``), as a killed process or a lost node would. Read by the driver and
#: handed to the workers, whose environment is the cluster's, not the driver's.
KILL_ONCE_ENV = "TORCHRL_GOFAR_RAY_KILL_ONCE"
#: test hook: with KILL_ONCE_ENV, a killed training trial first deletes its run
#: directories (a node lost with its disk: the retry must restore from Tune's copy)
KILL_WIPES_ENV = "TORCHRL_GOFAR_RAY_KILL_WIPES"


class RayNotInstalledError(ImportError):
    """``backend="ray"`` was asked for, but Ray is not installed."""


def require_ray(tune: bool = False) -> Any:
    """``import ray`` (and ``ray.tune``), or one clear error saying how to install it."""
    try:
        import ray

        if tune:
            import ray.tune  # noqa: F401 (the extra's ray[tune] part)
    except ImportError as err:
        what = "ray[tune]" if tune else "ray"
        raise RayNotInstalledError(
            f"the Ray backend needs {what}, which is not installed ({err}); "
            "pip install 'torchrl-gofar[ray]'"
        ) from None
    return ray


def init_ray(address: str | None = None, **kwargs: Any) -> Any:
    """Connect to Ray once: ``address`` (``auto``, ``ray://...``, ``host:port``), else
    ``$RAY_ADDRESS``, else a new local instance. An already connected process is left as is.

    Without an address this never joins a cluster by itself (``ray.init()`` would try the
    last one ``ray start`` ran on this machine, and wait long for it if it is gone):
    ``auto`` asks for that explicitly.
    """
    ray = require_ray()
    if not ray.is_initialized():
        ray.init(address=address or os.environ.get("RAY_ADDRESS") or "local", **kwargs)
    return ray


def kill_once_marker() -> str | None:
    """The driver's :data:`KILL_ONCE_ENV` (None: no fault injection)."""
    return os.environ.get(KILL_ONCE_ENV) or None


def claim_kill(marker: str | None) -> bool:
    """True for exactly one caller in the cluster (the one that creates ``marker``; ``O_EXCL``
    on a filesystem they share), which should then exit with ``os._exit``; False if unset."""
    if not marker:
        return False
    try:
        fd = os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        return False
    os.write(fd, f"killed pid {os.getpid()}\n".encode())
    os.close(fd)
    return True
