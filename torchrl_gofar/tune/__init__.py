"""Sweeps and hyper-parameter searches on Ray Tune: ``recipes/sweep.py --backend ray``.

See ``docs/distributed.md``. The modules, each one concept:

* :mod:`~torchrl_gofar.tune.search_space`: ``--search`` parsing, dotted config keys and
  the metrics a sweep ranks by;
* :mod:`~torchrl_gofar.tune.trial`: one trial (restore, train, report with checkpoints);
* :mod:`~torchrl_gofar.tune.results`: the trials and the best configurations, as tables;
* :mod:`~torchrl_gofar.tune.sweep`: the driver, :func:`tune_sweep`.

Ray is optional (``pip install 'torchrl-gofar[ray]'``) and imported only when a sweep
runs; the names below load their module on first use.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from torchrl_gofar._lazy import lazy_exports

if TYPE_CHECKING:
    from torchrl_gofar.tune.results import SweepResult
    from torchrl_gofar.tune.search_space import (
        SEARCH_KINDS,
        parse_search_space,
        set_config_key,
        success_score,
    )
    from torchrl_gofar.tune.sweep import tune_sweep
    from torchrl_gofar.tune.trial import run_trial

#: each public name and the submodule that defines it
_WHERE = {
    "SweepResult": "results",
    **dict.fromkeys(
        ("SEARCH_KINDS", "parse_search_space", "set_config_key", "success_score"),
        "search_space",
    ),
    "tune_sweep": "sweep",
    "run_trial": "trial",
}

__all__ = [
    "SEARCH_KINDS",
    "SweepResult",
    "parse_search_space",
    "run_trial",
    "set_config_key",
    "success_score",
    "tune_sweep",
]


__getattr__, __dir__ = lazy_exports(__name__, _WHERE, __all__)
