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
