"""The total critic ``Q̃ + k_t·Φ`` handed to TorchRL's losses (thesis eq 3.20).

:class:`ShapedQValue` wraps the shaped critic Q̃ and adds the frozen potential Φ
to its output, so that TorchRL's TD3/SAC losses run unchanged on the shaped MDP
(eq 4.5–4.11; see :mod:`rlshape.objectives.shaping`). This module also holds:

* the mapping from the potential's input keys to the keys of the loss's data
  (``potential_keys``; the potential's ``"action"`` follows the loss's
  ``tensor_keys.action``, so ``loss.set_keys(action=...)`` moves it too);
* the check that Φ returns ``[*batch, 1]``;
* :class:`PotentialOutsideVmap`, which evaluates Φ once, outside the vmap over
  the critic copies, and hands it to the copies under ``cache_key``.
"""
from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Callable

import torch
from tensordict import TensorDictBase, is_tensor_collection, unravel_key
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey

from rlshape.schedules import Schedule

#: the potential's in_key that follows the loss's configured action key
POTENTIAL_ACTION_KEY = "action"


class _Shared:
    """A reference that ``copy.deepcopy`` and ``nn.Module`` traversal do not follow."""

    def __init__(self, potential: TensorDictModuleBase, schedule: Schedule) -> None:
        self.potential = potential
        self.schedule = schedule
        self.step = 0

    def __deepcopy__(self, memo: dict) -> "_Shared":
        return self

    @property
    def scale(self) -> float:
        return self.schedule(self.step)


def potential_name(potential: Any) -> str:
    """``FlowPotential`` or ``TensorDictModule(LinearPotentialNet)``, for messages."""
    name = type(potential).__name__
    inner = getattr(potential, "__dict__", {}).get("_modules", {}).get("module")
    return f"{name}({type(inner).__name__})" if inner is not None else name


def check_potential_output(
    potential: Any, phi: Any, batch_size: torch.Size, what: str = "returned"
) -> torch.Tensor:
    """Return ``phi`` if it is a tensor of shape ``[*batch_size, 1]``, else raise ValueError."""
    expected = (*batch_size, 1)
    shape = tuple(phi.shape) if hasattr(phi, "shape") else None
    if not isinstance(phi, torch.Tensor) or shape != expected:
        kind = type(phi).__name__ if not isinstance(phi, torch.Tensor) else "a tensor"
        raise ValueError(
            f"the potential {potential_name(potential)} {what} {kind} of shape {shape} "
            f"under {potential.out_keys[0]!r} for a batch of shape {tuple(batch_size)}; "
            f"PotentialShapingLoss needs Φ of shape [*batch, 1], here {expected}"
        )
    return phi


def composite_action_error(potential: Any, source: NestedKey | None, leaves: list) -> str:
    """Why Φ cannot follow a composite action with several leaves, and what to do.
    ``leaves`` are relative to ``source`` (``None``: they are full keys)."""
    leaves = [leaf if source is None else _nested(source, leaf) for leaf in leaves]
    hint = leaves[0] if leaves else source
    return (
        f"the loss's action {'' if source is None else repr(source) + ' '}is composite "
        f"with the leaves {leaves}; the "
        f"potential {potential_name(potential)} takes one action tensor. Pass "
        "PotentialShapingLoss(..., potential_keys={'action': <the key Φ reads, e.g. "
        f"{hint!r}>}})"
    )


def _nested(root: NestedKey, leaf: NestedKey) -> NestedKey:
    """``leaf`` under ``root``, unless ``leaf`` already starts with ``root``."""
    root = (root,) if isinstance(root, str) else tuple(root)
    leaf = (leaf,) if isinstance(leaf, str) else tuple(leaf)
    return unravel_key(leaf if leaf[:len(root)] == root else root + leaf)


def _covered(key: NestedKey, keys: list) -> bool:
    """True if ``key`` or one of its parents (a nested TensorDict) is in ``keys``."""
    key = unravel_key(key)
    parts = (key,) if isinstance(key, str) else key
    return any(unravel_key(parts[:i]) in keys for i in range(1, len(parts) + 1))


class ShapedQValue(TensorDictModuleBase):
    """The total critic ``Q̃(s,a) + k_t·Φ(s,a)`` (eq 3.20) handed to TorchRL's losses.

    Keys: ``in_keys`` are the critic's, plus the batch keys the potential reads
    that the critic does not, plus ``cache_key`` (optional: read when the batch
    carries the cached unscaled Φ(s,a)); ``out_keys`` are the critic's, and the
    state-action value among them holds the *total* value.

    Args:
        critic: the Q̃ network (a TensorDictModule); its parameters are the only
            parameters of this module.
        shared: the frozen potential and its scale schedule.
        cache_key: key of the cached Φ(s,a) in stored transitions.
        potential_keys: ``{potential in_key: batch key}``; unmapped keys are read
            under their own name, except ``"action"``, which follows the loss's
            ``tensor_keys.action``.
    """

    def __init__(
        self,
        critic: TensorDictModuleBase,
        shared: _Shared,
        cache_key: NestedKey,
        potential_keys: Mapping[NestedKey, NestedKey] | None = None,
    ) -> None:
        super().__init__()
        self.critic = critic
        self._shared = shared
        self.cache_key = unravel_key(cache_key)
        self.potential_keys = {unravel_key(k): unravel_key(v) for k, v in (potential_keys or {}).items()}
        self.loss_keys: Any = None  # the owning loss's ``tensor_keys`` (set by the loss)
        self.out_keys = list(critic.out_keys)

    @property
    def in_keys(self) -> list:
        keys = list(self.critic.in_keys)
        for _, source in self.potential_sources():
            if not _covered(source, keys):
                keys.append(source)
        if self.cache_key not in keys:
            keys.append(self.cache_key)
        return keys

    @property
    def action_key(self) -> NestedKey | list:
        """The loss's configured action key (``"action"`` before the loss is built)."""
        return POTENTIAL_ACTION_KEY if self.loss_keys is None else self.loss_keys.action

    @property
    def value_key(self) -> NestedKey:
        """The critic output that receives ``k_t·Φ``: the loss's state-action value key."""
        key = None if self.loss_keys is None else unravel_key(self.loss_keys.state_action_value)
        return key if key in self.out_keys else self.out_keys[0]

    def potential_sources(self) -> list[tuple[NestedKey, NestedKey]]:
        """``(potential in_key, batch key)`` pairs, resolved with the current keys."""
        sources = []
        for key in self._shared.potential.in_keys:
            source = self.potential_keys.get(key)
            if source is None and key == POTENTIAL_ACTION_KEY:
                source = self.action_key
                if isinstance(source, list) or (
                    isinstance(source, tuple) and not all(isinstance(s, str) for s in source)
                ):  # SACLoss sets a list of keys for a composite action with several leaves
                    raise ValueError(composite_action_error(
                        self._shared.potential, None, list(source)))
                source = unravel_key(source)
            sources.append((key, key if source is None else source))
        return sources

    def potential_input(self, tensordict: TensorDictBase) -> TensorDictBase:
        """The potential's inputs, under its own in_keys, read from ``tensordict``."""
        inputs = tensordict.empty()
        for key, source in self.potential_sources():
            value = tensordict.get(source, None)
            if value is None:
                raise KeyError(
                    f"the potential {potential_name(self._shared.potential)} reads "
                    f"{key!r} from {source!r}, which the loss's critic input lacks (keys: "
                    f"{list(tensordict.keys(True, True))}); map it with "
                    f"PotentialShapingLoss(..., potential_keys={{{key!r}: <batch key>}})"
                )
            if is_tensor_collection(value) and key == POTENTIAL_ACTION_KEY and (
                key not in self.potential_keys
            ):
                value = self._single_leaf(value, source)
            inputs.set(key, value)
        return inputs

    def _single_leaf(self, action: TensorDictBase, source: NestedKey) -> torch.Tensor:
        """A composite action with one leaf is that leaf; several leaves need a map."""
        leaves = list(action.keys(True, True))
        if len(leaves) != 1:
            raise ValueError(composite_action_error(self._shared.potential, source, leaves))
        return action.get(leaves[0])

    def evaluate_potential(self, tensordict: TensorDictBase) -> torch.Tensor:
        """Unscaled Φ of the pairs in ``tensordict``, shape ``[*batch, 1]``."""
        potential = self._shared.potential
        phi = potential(self.potential_input(tensordict)).get(potential.out_keys[0])
        return check_potential_output(potential, phi, tensordict.batch_size)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        phi = tensordict.get(self.cache_key, None)
        if phi is None:
            phi = self.evaluate_potential(tensordict)
        else:
            check_potential_output(self._shared.potential, phi, tensordict.batch_size,
                                   f"cached under {self.cache_key!r}: got")
        tensordict = self.critic(tensordict.exclude(self.cache_key))
        key = self.value_key
        return tensordict.set(key, tensordict.get(key) + self._shared.scale * phi)


class PotentialOutsideVmap:
    """A base loss's vmapped critic call with Φ evaluated once for all copies.

    The base loss vmaps the critic over its ``num_qvalue_nets`` copies; Φ has no
    per-copy parameters, so it is evaluated here, outside the vmap, and handed in
    under ``cache_key`` (where the batch already carries Φ(s,a), nothing is
    evaluated). ``batched_input``: whether the call's TensorDict carries the copy
    dimension (TD3 expands one batch over the copies: Φ of the first only).
    ``fn`` is the base loss's own vmapped function.
    """

    def __init__(self, fn: Callable, qvalue: ShapedQValue, batched_input: bool) -> None:
        self.fn, self.qvalue, self.batched_input = fn, qvalue, batched_input

    def __call__(self, tensordict: TensorDictBase, params: TensorDictBase) -> TensorDictBase:
        qvalue = self.qvalue
        if tensordict.get(qvalue.cache_key, None) is None:
            tensordict = tensordict.clone(False)
            sources = [source for _, source in qvalue.potential_sources()]
            if self.batched_input and _copies_are_views(tensordict, sources):
                phi = qvalue.evaluate_potential(tensordict[0])
                phi = phi.expand(tensordict.shape[0], *phi.shape)
            else:
                phi = qvalue.evaluate_potential(tensordict)
            tensordict.set(qvalue.cache_key, phi)
        return self.fn(tensordict, params)


def _copies_are_views(tensordict: TensorDictBase, keys: list) -> bool:
    """True when every input is expanded (stride 0) along the copy dimension."""
    for key in keys:
        value = tensordict.get(key, None)
        values = value.values(True, True) if is_tensor_collection(value) else [value]
        for v in values:
            if not isinstance(v, torch.Tensor) or v.ndim == 0 or v.stride(0) != 0:
                return False
    return True


__all__ = ["ShapedQValue", "PotentialOutsideVmap", "check_potential_output",
           "composite_action_error", "potential_name"]
