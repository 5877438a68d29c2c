"""Offline data: episodic datasets on TorchRL storage and importers of public formats.

See ``docs/data.md``. The names below load their module on first use, so
that importing one piece (e.g. ``HindsightRelabel`` from the losses) does
not import the simulators that collection needs.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from torchrl_gofar._lazy import lazy_exports

_EXPORTS = {
    "collect": "collection",
    "make_policy": "shards",
    "FORMAT_VERSION": "dataset",
    "DatasetCorruptedError": "dataset",
    "DatasetError": "dataset",
    "DatasetFormatError": "dataset",
    "DatasetNonFiniteError": "dataset",
    "DatasetTaskMismatchError": "dataset",
    "DatasetWriteError": "dataset",
    "check_finite": "dataset",
    "EpisodicDataset": "dataset",
    "mix_datasets": "dataset",
    "GoalSpaceView": "goal_space",
    "goal_space_view": "goal_space",
    "EXPERT_TASKS": "experts",
    "SCRIPTED_EXPERTS": "experts.base",
    "FetchPickAndPlaceExpert": "experts.fetch",
    "FetchPushExpert": "experts.fetch",
    "FetchReachExpert": "experts.fetch",
    "FetchSlideExpert": "experts.fetch_slide",
    "HandReachExpert": "experts.hand_reach",
    "RandomPolicy": "experts.base",
    "register_expert": "experts.base",
    "scripted_expert": "experts.base",
    "RestrictedUnpickler": "_safe_pickle",
    "load_gofar_pickle": "import_gofar",
    "load_minari": "import_minari",
    "load_ogbench_npz": "import_ogbench",
    "save_gofar_pickle": "import_gofar",
    "STRATEGIES": "relabel",
    "HindsightRelabel": "relabel",
}

__all__ = [
    "DatasetCorruptedError",
    "DatasetError",
    "DatasetFormatError",
    "DatasetNonFiniteError",
    "DatasetTaskMismatchError",
    "DatasetWriteError",
    "EXPERT_TASKS",
    "EpisodicDataset",
    "FORMAT_VERSION",
    "FetchPickAndPlaceExpert",
    "FetchPushExpert",
    "FetchReachExpert",
    "FetchSlideExpert",
    "GoalSpaceView",
    "HandReachExpert",
    "HindsightRelabel",
    "RandomPolicy",
    "RestrictedUnpickler",
    "SCRIPTED_EXPERTS",
    "STRATEGIES",
    "check_finite",
    "collect",
    "goal_space_view",
    "load_gofar_pickle",
    "load_minari",
    "load_ogbench_npz",
    "make_policy",
    "mix_datasets",
    "register_expert",
    "save_gofar_pickle",
    "scripted_expert",
]


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, __all__)


if TYPE_CHECKING:  # for type checkers and IDEs
    from torchrl_gofar.data._safe_pickle import RestrictedUnpickler
    from torchrl_gofar.data.collection import collect
    from torchrl_gofar.data.dataset import (
        FORMAT_VERSION,
        DatasetCorruptedError,
        DatasetError,
        DatasetFormatError,
        DatasetNonFiniteError,
        DatasetTaskMismatchError,
        DatasetWriteError,
        EpisodicDataset,
        check_finite,
        mix_datasets,
    )
    from torchrl_gofar.data.experts import EXPERT_TASKS
    from torchrl_gofar.data.experts.base import (
        SCRIPTED_EXPERTS,
        RandomPolicy,
        register_expert,
        scripted_expert,
    )
    from torchrl_gofar.data.experts.fetch import (
        FetchPickAndPlaceExpert,
        FetchPushExpert,
        FetchReachExpert,
    )
    from torchrl_gofar.data.experts.fetch_slide import FetchSlideExpert
    from torchrl_gofar.data.experts.hand_reach import HandReachExpert
    from torchrl_gofar.data.goal_space import GoalSpaceView, goal_space_view
    from torchrl_gofar.data.import_gofar import load_gofar_pickle, save_gofar_pickle
    from torchrl_gofar.data.import_minari import load_minari
    from torchrl_gofar.data.import_ogbench import load_ogbench_npz
    from torchrl_gofar.data.relabel import STRATEGIES, HindsightRelabel
    from torchrl_gofar.data.shards import make_policy
