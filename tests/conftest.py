import os

import pytest
import torch

os.environ.setdefault("RL_WARNINGS", "False")  # TorchRL's "no target updater" warnings


@pytest.fixture(autouse=True, scope="session")
def _one_torch_thread():
    """The tests' networks are small: one intra-op thread is faster on 2 cores,
    immune to oversubscription by other processes, and gives the same numerics on
    every machine (the learning tests' budgets were measured this way)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
