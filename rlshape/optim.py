"""Optimiser construction for the RL updates.

:func:`make_adam` is ``torch.optim.Adam`` with the multi-tensor kernel chosen for
the parameters' device: ``fused=True`` where PyTorch has a fused Adam for it (CPU
and CUDA in torch ≥ 2.4), else ``foreach=True``. The update rule is Adam's, with
the same hyper-parameters (Kingma & Ba; the thesis's Appendix A learning rates);
only the kernel differs, so results agree to float rounding. On the 2-core CPU of
``benchmarks/results/update_throughput`` the per-tensor default loop is measurably
slower for the stacked critic parameters (``[num_q, out, in]``).

:class:`SoftUpdate` is TorchRL's soft target update, ``θ' ← θ' + (1 − ε)·(θ − θ')``
(Algorithm 2, polyak τ = 1 − ε), applied with the same ``torch._foreach_lerp_`` kernel
over the same tensors, without rebuilding their TensorDicts at every step.
"""
from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import torch
from torchrl.objectives import SoftUpdate as _TorchRLSoftUpdate

from rlshape._torchrl import own_tensor_dicts, target_pairs

__all__ = ["SoftUpdate", "make_adam"]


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


class SoftUpdate(_TorchRLSoftUpdate):
    """TorchRL's :class:`~torchrl.objectives.SoftUpdate` (same arguments, same update,
    bit for bit) whose :meth:`step` lerps every target leaf towards its source in one
    ``torch._foreach_lerp_`` call over tensors it keeps between steps.

    TorchRL's step builds ``.data`` TensorDicts of the parameters and targets at every
    call, which costs about a millisecond for the recipes' networks on a CPU, as much
    as a small update's matmuls. The kept tensors are checked against the loss's own
    parameter and buffer dicts at each step (a replaced tensor, e.g. after ``.to()``,
    rebuilds them); anything else falls back to TorchRL's step.

    Examples:
        >>> import torch
        >>> from torchrl.data import Bounded
        >>> from torchrl.objectives import TD3Loss
        >>> from rlshape.models import make_critic, make_td3_actor
        >>> spec = Bounded(-1.0, 1.0, shape=(2,))
        >>> loss = TD3Loss(actor_network=make_td3_actor(3, spec, [8]),
        ...                qvalue_network=make_critic(3, 2, [8]), action_spec=spec)
        >>> updater = SoftUpdate(loss, tau=0.5)
        >>> with torch.no_grad():
        ...     for p in loss.qvalue_network_params.values(True, True):
        ...         _ = p.add_(1.0)
        >>> target = next(iter(loss.target_qvalue_network_params.values(True, True)))
        >>> before = target.clone()
        >>> updater.step()  # θ = θ' + 1 now: τ = 0.5 moves θ' halfway
        >>> torch.allclose(target - before, torch.full_like(target, 0.5))
        True
    """

    def step(self) -> None:
        if not self.initialized:
            return super().step()  # TorchRL's error
        # the containers read off the loss (TorchRL's step reads the targets so too:
        # LossModule's bookkeeping of which targets are updated)
        owners = [getattr(self.loss_module, name) for pair in target_pairs(self) for name in pair]
        leaves = self._leaves(owners)
        if leaves is None:
            return super().step()
        with torch.no_grad():
            torch._foreach_lerp_(leaves[0], leaves[1], 1 - self.eps)

    def _leaves(self, owners: list) -> tuple[list, list] | None:
        """``(target tensors, source tensors)``, paired by key, or ``None``;
        ``owners``: the loss's source and target containers, in pair order."""
        try:  # the loss's TensorDictParams: their own dicts show a replaced tensor
            key = [tuple(map(id, d.values())) for o in owners for d in own_tensor_dicts(o)]
        except AttributeError:  # other containers: TorchRL's step
            return None
        cache = self.__dict__.get("_leaf_cache")
        if cache is not None and cache[0] == key:
            return cache[1]
        leaves: tuple[list, list] | None = ([], [])
        for src, tgt in zip(owners[::2], owners[1::2]):
            if set(src.keys(True, True)) != set(tgt.keys(True, True)):
                leaves = None
                break
            for k in tgt.keys(True, True):
                t, s = tgt.get(k), src.get(k)
                if t.requires_grad:
                    raise RuntimeError("the target parameter is part of a graph.")
                leaves[0].append(t)  # not .data: an alias would miss ``t.data = ...``
                leaves[1].append(s)
        self.__dict__["_leaf_cache"] = (key, leaves)
        return leaves
