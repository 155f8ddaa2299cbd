"""The base of rlshape's Trainer hooks that hold no state of their own."""
from __future__ import annotations

from typing import Any

from torchrl.trainers import TrainerHookBase


class StatelessHook(TrainerHookBase):
    """A :class:`~torchrl.trainers.TrainerHookBase` with nothing to checkpoint:
    ``state_dict()`` is ``{}`` and ``load_state_dict`` accepts it. Subclasses
    define ``__call__`` and ``register``. (A hook whose state lives elsewhere, e.g.
    replay buffers written by their own ``dump``, is stateless in this sense.)

    Examples:
        >>> class Tick(StatelessHook):
        ...     def __call__(self) -> None:
        ...         print("tick")
        ...     def register(self, trainer, name: str = "tick") -> None:
        ...         trainer.register_op("post_steps", self)
        >>> hook = Tick()
        >>> hook.state_dict()
        {}
        >>> hook.load_state_dict({})
    """

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        return


__all__ = ["StatelessHook"]
