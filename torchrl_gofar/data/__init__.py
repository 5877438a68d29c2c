"""Offline data: episodic datasets on TorchRL storage and importers of public formats.

See ``docs/data.md``.
"""

from torchrl_gofar.data.collect import collect, make_policy
from torchrl_gofar.data.dataset import (
    FORMAT_VERSION,
    DatasetCorruptedError,
    DatasetError,
    DatasetFormatError,
    DatasetTaskMismatchError,
    EpisodicDataset,
    mix_datasets,
)
from torchrl_gofar.data.experts import (
    EXPERT_TASKS,
    SCRIPTED_EXPERTS,
    FetchPickAndPlaceExpert,
    FetchPushExpert,
    FetchReachExpert,
    RandomPolicy,
    scripted_expert,
)
from torchrl_gofar.data.importers import (
    RestrictedUnpickler,
    load_gofar_pickle,
    load_minari,
    load_ogbench_npz,
    save_gofar_pickle,
)
from torchrl_gofar.data.relabel import STRATEGIES, HindsightRelabel

__all__ = [
    "EXPERT_TASKS",
    "STRATEGIES",
    "scripted_expert",
    "SCRIPTED_EXPERTS",
    "FetchPickAndPlaceExpert",
    "FetchPushExpert",
    "FetchReachExpert",
    "HindsightRelabel",
    "RandomPolicy",
    "collect",
    "make_policy",
    "FORMAT_VERSION",
    "DatasetCorruptedError",
    "DatasetError",
    "DatasetFormatError",
    "DatasetTaskMismatchError",
    "EpisodicDataset",
    "RestrictedUnpickler",
    "load_gofar_pickle",
    "load_minari",
    "load_ogbench_npz",
    "mix_datasets",
    "save_gofar_pickle",
]
