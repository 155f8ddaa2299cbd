"""TorchRL's own TestTD3 / TestSAC on PotentialShapingLoss(Φ ≡ 0) (``tests/torchrl_suite.py``).

Needs a pytorch/rl checkout (TorchRL's wheel has no tests): set ``TORCHRL_SRC`` to
its root and run ``python -m pytest -q -m slow tests/test_torchrl_suite.py``.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
import torchrl_suite  # noqa: E402

SRC = os.environ.get("TORCHRL_SRC")


def _has_segment_tree() -> bool:
    """TorchRL's prioritised sampler needs its C++ extension, absent from some wheels."""
    from torchrl.data.replay_buffers.samplers import prioritized

    return prioritized.SumSegmentTreeFp32 is not None


@pytest.mark.slow
@pytest.mark.skipif(SRC is None, reason="TORCHRL_SRC (a pytorch/rl checkout) is not set")
@pytest.mark.parametrize("reads", ["none", "action"])
def test_torchrl_td3_and_sac_tests_pass_on_the_shaped_loss(reads):
    args = [SRC, "--reads", reads]
    if not _has_segment_tree():  # the stock losses fail these two tests here too
        args += ["-k", "not prioritized_weights"]
    assert torchrl_suite.main(args) == 0
