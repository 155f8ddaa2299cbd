"""Optimiser construction for the RL updates.

:func:`make_adam` is ``torch.optim.Adam`` with the multi-tensor kernel chosen for
the parameters' device: ``fused=True`` where PyTorch has a fused Adam for it (CPU
and CUDA in torch ≥ 2.4), else ``foreach=True``. The update rule is Adam's, with
the same hyper-parameters (Kingma & Ba; the thesis's Appendix A learning rates);
only the kernel differs, so results agree to float rounding. On the 2-core CPU of
``benchmarks/results/update_throughput`` the per-tensor default loop is measurably
slower for the stacked critic parameters (``[num_q, out, in]``).
"""
from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import torch

__all__ = ["make_adam"]


def make_adam(params: Iterable[torch.Tensor], lr: float, **kwargs: Any) -> torch.optim.Adam:
    """``torch.optim.Adam(params, lr, **kwargs)`` with a fused (else foreach) kernel.

    Args:
        params: the tensors to optimise (e.g. ``loss.qvalue_network_params.values(True, True)``;
            tensors without a gradient are skipped by Adam, as usual).
        lr: learning rate.
        **kwargs: other ``Adam`` arguments (``betas``, ``eps``, ``weight_decay``);
            an explicit ``fused`` or ``foreach`` wins.

    Raises:
        ValueError: if ``params`` holds no tensor that requires grad.
    """
    params = list(params)
    if not any(p.requires_grad for p in params):
        raise ValueError("make_adam got no tensor that requires grad")
    if "fused" not in kwargs and "foreach" not in kwargs:
        devices = {p.device.type for p in params}
        fusable = len(devices) == 1 and devices <= {"cpu", "cuda"} and all(
            p.is_floating_point() for p in params)
        kwargs["fused" if fusable else "foreach"] = True
    return torch.optim.Adam(params, lr=lr, **kwargs)
