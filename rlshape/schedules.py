"""Scale schedules ``k_t`` for the shaping potential (thesis §4.4.5).

A schedule is a callable ``t -> multiplier``. :class:`PotentialShapingLoss`
multiplies the potential's output by ``schedule(t)`` at every call, where ``t``
is the step the loss was last told about (``loss.set_step(t)``; the recipes use
environment steps). For long horizons the thesis decays the scale linearly to
zero so that RL gradually switches from the shaped MDP back to the original one.
"""
from __future__ import annotations

import math
from dataclasses import dataclass


class Schedule:
    """Base class: ``schedule(t)`` returns the scale multiplier at step ``t``."""

    def __call__(self, t: int) -> float:  # pragma: no cover - interface
        raise NotImplementedError


@dataclass(frozen=True)
class ConstantSchedule(Schedule):
    """``k_t = value`` for all ``t``."""

    value: float = 1.0

    def __post_init__(self) -> None:
        if not math.isfinite(self.value):
            raise ValueError(f"schedule value must be finite, got {self.value}")

    def __call__(self, t: int) -> float:
        return float(self.value)


@dataclass(frozen=True)
class LinearDecaySchedule(Schedule):
    """``k_t = value`` before ``start``, then linearly to ``0`` at ``start + window``.

    This is the thesis's decaying scale (Fig. 5.9: "k decreases linearly to 0 in
    the gray region"); ``lim_{t→∞} k_t = 0``.
    """

    value: float = 1.0
    start: int = 0
    window: int = 1

    def __post_init__(self) -> None:
        if self.window <= 0:
            raise ValueError(f"decay window must be > 0 steps, got {self.window}")
        if self.start < 0:
            raise ValueError(f"decay start must be >= 0, got {self.start}")

    def __call__(self, t: int) -> float:
        frac = min(max((t - self.start) / self.window, 0.0), 1.0)
        return float(self.value) * (1.0 - frac)


def make_schedule(spec: float | Schedule | None) -> Schedule:
    """A :class:`Schedule` from a number (constant), a schedule, or ``None`` (1.0)."""
    if spec is None:
        return ConstantSchedule(1.0)
    if isinstance(spec, Schedule):
        return spec
    if callable(spec):
        return _CallableSchedule(spec)
    return ConstantSchedule(float(spec))


@dataclass(frozen=True)
class _CallableSchedule(Schedule):
    fn: object

    def __call__(self, t: int) -> float:
        return float(self.fn(t))


__all__ = ["Schedule", "ConstantSchedule", "LinearDecaySchedule", "make_schedule"]
