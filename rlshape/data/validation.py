"""The one validator of demonstration sets, used by every entry point that takes demos.

:func:`validate_demos` is called by :func:`~rlshape.data.load_demos`, the Minari
reader, the recipes (against the env's specs), ``FlowPotential.fit`` /
``GANPotential.fit`` (through :func:`rlshape.potentials.check_demos`),
:func:`~rlshape.objectives.pretrain_bc` and :class:`~rlshape.data.ShapingReplay`,
so a bad demo set is refused with the same message wherever it enters. It has no
rlshape imports, so any layer may use it.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
import torch
from tensordict import TensorDictBase

REQUIRED_KEYS = ("observation", "action")

_Bound = float | Sequence[float] | torch.Tensor | np.ndarray | None


def _key_name(key) -> str:
    return ".".join(key) if isinstance(key, tuple) else str(key)


def _as_bound(bound: _Bound, dim: int, name: str) -> torch.Tensor | None:
    if bound is None:
        return None
    t = torch.as_tensor(np.asarray(bound, dtype=np.float64), dtype=torch.float64)
    if t.ndim == 0:
        t = t.expand(dim)
    if t.shape != (dim,):
        raise ValueError(f"{name} must be a scalar or have shape ({dim},), got {tuple(t.shape)}")
    return t


def validate_demos(
    demos: TensorDictBase,
    *,
    observation_dim: int | None = None,
    action_dim: int | None = None,
    action_low: _Bound = None,
    action_high: _Bound = None,
    atol: float = 1e-5,
    where: str | None = None,
) -> TensorDictBase:
    """Check a demo TensorDict and return it unchanged; raise ``ValueError`` naming the field.

    Checks: it is a TensorDict with one batch dimension and ``N > 0`` rows; the
    keys ``"observation"`` and ``"action"`` exist, are floating point, have shape
    ``[N, d]`` (and ``d`` matches ``observation_dim``/``action_dim`` if given) and
    are finite; ``("next", "observation")`` (if present) matches
    ``"observation"`` and is finite; ``("next", "reward")`` (if present) is
    finite floating point ``[N]`` or ``[N, 1]``; ``"episode"``/``"step"`` (if
    present) are integer ``[N]``; actions lie within ``[action_low,
    action_high]`` (± ``atol``). ``where`` (e.g. ``"FlowPotential.fit"``) prefixes
    the message, so the user knows which call refused the demos.

    Examples:
        >>> from rlshape.envs import expert_demos
        >>> demos = expert_demos("reach2d", 2)
        >>> validate_demos(demos, observation_dim=2, action_dim=2) is demos
        True
        >>> validate_demos(demos, action_dim=3, where="my_fit")
        Traceback (most recent call last):
        ...
        ValueError: my_fit: demos field 'action' has 2 columns, expected action_dim=3
    """
    prefix = f"{where}: " if where else ""

    def fail(message: str) -> ValueError:
        return ValueError(prefix + message)

    if not isinstance(demos, TensorDictBase):
        raise fail("demos must be a TensorDict with keys 'observation' and 'action', got "
                   f"{type(demos).__name__}")
    if demos.batch_dims != 1:
        raise fail("demos must have exactly one batch dimension [N], got batch_size "
                   f"{tuple(demos.batch_size)}")
    n = demos.batch_size[0]
    if n == 0:
        raise fail("demos is empty: batch size [0] (no state-action pairs)")
    keys = set(demos.keys(True, True))
    for key in REQUIRED_KEYS:
        if key not in keys:
            raise fail(f"demos is missing key {key!r} (it has "
                       f"{sorted(_key_name(k) for k in keys)})")

    def check_float(key, expected_dim: int | None, name_dim: str) -> torch.Tensor:
        value = demos.get(key)
        name = _key_name(key)
        if not torch.is_floating_point(value):
            raise fail(f"demos field {name!r} must be floating point, got dtype {value.dtype}")
        if value.ndim != 2:
            raise fail(f"demos field {name!r} must have shape [N, {name_dim}], got "
                       f"{tuple(value.shape)}")
        if expected_dim is not None and value.shape[-1] != expected_dim:
            raise fail(f"demos field {name!r} has {value.shape[-1]} columns, expected "
                       f"{name_dim}={expected_dim}")
        finite = torch.isfinite(value).all(-1)
        if not finite.all():
            raise fail(f"demos field {name!r} contains NaN or inf values "
                       f"({int((~finite).sum())} rows, first at row {int((~finite).nonzero()[0])})")
        return value

    obs = check_float("observation", observation_dim, "observation_dim")
    action = check_float("action", action_dim, "action_dim")
    if ("next", "observation") in keys:
        check_float(("next", "observation"), obs.shape[-1], "observation_dim")
    if ("next", "reward") in keys:
        reward = demos.get(("next", "reward"))
        if not torch.is_floating_point(reward):
            raise fail(f"demos field 'next.reward' must be floating point, got {reward.dtype}")
        if tuple(reward.shape) not in ((n,), (n, 1)):
            raise fail(f"demos field 'next.reward' must have shape [N, 1], got "
                       f"{tuple(reward.shape)}")
        if not torch.isfinite(reward).all():
            raise fail("demos field 'next.reward' contains NaN or inf values")
    for key in ("episode", "step"):
        if key in keys:
            value = demos.get(key)
            if (torch.is_floating_point(value) or value.dtype == torch.bool
                    or tuple(value.shape) != (n,)):
                raise fail(f"demos field {key!r} must be an integer tensor of shape [N], got "
                           f"{value.dtype} {tuple(value.shape)}")
    act_dim = action.shape[-1]
    low = _as_bound(action_low, act_dim, "action_low")
    high = _as_bound(action_high, act_dim, "action_high")
    a64 = action.detach().to("cpu", torch.float64)
    for bound, side, outside in ((low, "below action_low", lambda b: a64 < b - atol),
                                 (high, "above action_high", lambda b: a64 > b + atol)):
        if bound is not None and outside(bound).any():
            rows = outside(bound).any(-1)
            row = int(rows.nonzero()[0])
            raise fail(f"demos field 'action' is {side} (the env's action box "
                       f"[{_fmt(low, '-inf')}, {_fmt(high, 'inf')}]) in {int(rows.sum())} rows, first at row "
                       f"{row}: {[round(float(v), 4) for v in action[row]]}")
    return demos


def _fmt(bound: torch.Tensor | None, missing: str) -> str:
    if bound is None:
        return missing
    values = sorted(set(float(v) for v in bound))
    return f"{values[0]:g}" if len(values) == 1 else str([round(v, 4) for v in bound.tolist()])


__all__ = ["REQUIRED_KEYS", "validate_demos"]
