"""Test-suite settings shared by every test file."""

import pytest
import torch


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

    Shared by the training, fast-path and stacked-seed tests (``dataset.transitions=500``,
    ``dataset.cache_dir=<cache>`` loads it instead of collecting).
    """
    from torchrl_gofar.data import collect

    root = tmp_path_factory.mktemp("cache")
    collect(
        "FetchReach",
        "random",
        num_episodes=10,
        seed=0,
        num_workers=0,
        progress=False,
        path=root / "FetchReach-random-500-seed0",
    )
    return root
