"""Test-suite settings shared by every test file."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent / "golden"))
from record import make_cache  # noqa: E402  (tests/golden/record.py: the suite's dataset)

#: the slowest tests, marked ``slow``: the default ``pytest -q`` deselects them
#: (pyproject.toml: ``-m 'not slow'``), ``pytest -q -m slow`` runs them, ``.ci/run`` runs
#: both. Each with its duration on the shared 2-core machine at load 3-4 (2026-12-25,
#: ``--durations``): multi-process recipe runs and sweeps (every train.py process imports
#: torch, TorchRL and the simulators first), multi-process collection, torch.compile,
#: long trainings, Ray. A whole file by its path, one test (every parameter) by its id.
#: ``tests/test_run_safety.py`` checks that every entry exists.
SLOW = {
    "tests/test_ray.py": "Ray clusters and Tune experiments (one waits up to 400 s)",
    "tests/test_recipes.py::test_sweep_runs_in_parallel_and_skips_finished_runs": "128 s",
    "tests/test_recipes.py::test_sweep_stacks_seeds_in_one_process": "92 s",
    "tests/test_recipes.py::test_train_cli_end_to_end_and_resume": "40 s",
    "tests/test_loss_conformance.py::test_compiles_without_graph_breaks": "129 s, 11 methods",
    "tests/test_training.py::test_compiled_losses_train": "34 s",
    "tests/test_collect.py::test_same_dataset_whatever_the_number_of_workers": "32 s",
    "tests/test_collect.py::test_collection_workers_die_with_a_killed_parent": "29 s",
    "tests/test_online_her.py::test_fetch_reach_end_to_end": "26 s",
    "tests/test_report.py::test_cli_end_to_end": "20 s",
    "tests/test_run_safety.py::test_a_refused_start_or_resume_changes_no_byte_of_a_live_run": (
        "31 s"
    ),
    "tests/test_run_safety.py::test_the_recipe_refuses_a_non_divergence_and_finds_the_users_package": (
        "17 s"
    ),
}


def pytest_collection_modifyitems(config, items):
    for item in items:
        test_id = item.nodeid.split("[")[0]
        if test_id in SLOW or test_id.split("::")[0] in SLOW:
            item.add_marker(pytest.mark.slow)


@pytest.fixture(autouse=True)
def _one_torch_thread():
    # The tests use small networks: one intra-op thread is as fast on 2 cores
    # and avoids the many-fold slow-downs of oversubscribed OpenMP threads
    # when other processes share the machine.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="session")
def cache(tmp_path_factory):
    """A dataset cache holding a tiny self-collected random FetchReach dataset (10 episodes).

    Shared by the training, golden-trace and stacked-seed tests (``dataset.transitions=500``,
    ``dataset.cache_dir=<cache>`` loads it instead of collecting); made by the golden
    traces' own recorder, so the traces are recorded on exactly this dataset.
    """
    return make_cache(tmp_path_factory.mktemp("cache"))
