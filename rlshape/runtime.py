"""Process set-up for a run: the device, torch's thread count and the seeds."""
from __future__ import annotations

import os
from typing import Any

import torch


def select_device(spec: str = "auto") -> torch.device:
    """``"auto"`` → CUDA when available, else CPU; anything else is passed to torch."""
    if spec == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(spec)


def apply_threads(spec: Any = "auto") -> int:
    """Set torch's intra-op thread count for this process and return it.

    ``"auto"`` (the recipes' default) is one thread: the networks here are small
    (3×256, batch 256), and two threads on a pair of cores shared with any other
    job spin against each other (measured on the 2-core machine: the default
    Reach-2D recipe took 144 s with one thread beside another job, and was about
    6× slower with torch's default of two). A number sets that many threads.
    """
    threads = 1 if spec in (None, "auto") else int(spec)
    if threads < 1:
        raise ValueError(f"threads={spec!r} must be auto or an integer >= 1")
    torch.set_num_threads(threads)
    return threads


def seed_everything(seed: int, *, deterministic: bool = False) -> None:
    """Seed torch, numpy and ``random`` from ``seed``.

    On CPU, a run is then reproducible (identical ``metrics.csv`` apart from the
    ``wall_time_s`` column) for the same config, seed, thread count
    (``OMP_NUM_THREADS`` / ``torch.set_num_threads``), hardware and library
    versions: float reductions are summed in an order that depends on those.
    ``deterministic=True`` also makes torch refuse kernels without a
    deterministic implementation (``torch.use_deterministic_algorithms``) and
    sets ``CUBLAS_WORKSPACE_CONFIG``, which CUDA runs need to be reproducible;
    it can raise on an op that has no deterministic version.
    """
    import random

    import numpy as np

    torch.manual_seed(seed)
    np.random.seed(seed % 2**32)
    random.seed(seed)
    if deterministic:
        os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
        torch.use_deterministic_algorithms(True)


__all__ = ["apply_threads", "seed_everything", "select_device"]
