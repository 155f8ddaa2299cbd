"""Optimisation steppers for TD3 / SAC from demonstrations (one Trainer step each).

A TorchRL :class:`~torchrl.trainers.OptimizationStepper` owns the optimisers and
runs one update on the critic batch the Trainer hands it (drawn by
:class:`~rlshape.trainers.ShapingReplayHook` at ``process_optim_batch``).
These mirror Algorithm 2 of the thesis exactly as the recipes did before they
moved onto the Trainer: the critic every step, the actor every
``policy_delay`` steps after ``critic_warmup`` (TD3), or the critic, actor and
temperature every step with a soft target update (SAC). The actor batch comes
from :attr:`actor_states` (RL states only, or RL + demo states when a
:class:`~rlshape.trainers.DemoActorStates` hook is registered), and the TD3
actor objective can be replaced, e.g. by the TD3+BC(λ) baseline.

Every loss is checked before its backward pass: a NaN or inf raises
:class:`NonFiniteLossError` naming the loss, so training stops before the bad
value reaches the weights (and before any later checkpoint is written).
"""
from __future__ import annotations

from typing import Any, Callable

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.objectives import LossModule
from torchrl.trainers import OptimizationStepper


class NonFiniteLossError(FloatingPointError):
    """A loss became NaN or inf; training was stopped before using it."""


def check_finite(name: str, value: torch.Tensor, step: int, frames: int) -> None:
    """Raise :class:`NonFiniteLossError` if ``value`` holds a NaN or an inf."""
    if not bool(torch.isfinite(value).all()):
        raise NonFiniteLossError(
            f"{name} is {value.detach().flatten()[0].item()} at optimisation step {step} "
            f"(env step {frames}): training stopped before it reached the weights; the "
            "last checkpoint is intact")


def _default_states(keys: list) -> Callable[[TensorDictBase], TensorDictBase]:
    def states(batch: TensorDictBase) -> TensorDictBase:
        return batch.reshape(-1).select(*keys)
    return states


class _ShapingStepper(OptimizationStepper):
    """Shared parts: optimisers, update counter, last losses, actor states."""

    def __init__(self, loss: LossModule, optimizers: dict[str, torch.optim.Optimizer]) -> None:
        self.loss = loss
        self.optimizers = optimizers
        self.num_updates = 0
        self.last: dict[str, float] = {}
        #: ``batch -> actor states``; replaced by :class:`DemoActorStates`
        self.actor_states: Callable[[TensorDictBase], TensorDictBase] = _default_states(
            list(loss.actor_network.in_keys))

    def _apply(self, name: str, value: torch.Tensor, trainer: Any) -> None:
        check_finite(name, value, self.num_updates + 1, getattr(trainer, "collected_frames", 0))
        optim = self.optimizers[name.removeprefix("loss_")]
        optim.zero_grad()
        value.backward()
        optim.step()
        self.last[name] = float(value.detach())

    def _metrics(self) -> TensorDictBase:
        return TensorDict({k: torch.tensor(v) for k, v in self.last.items()}, [])

    def state_dict(self) -> dict[str, Any]:
        return {"num_updates": self.num_updates,
                **{f"optim_{k}": o.state_dict() for k, o in self.optimizers.items()}}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.num_updates = int(state_dict["num_updates"])
        for k, optim in self.optimizers.items():
            optim.load_state_dict(state_dict[f"optim_{k}"])


class ShapingTD3Stepper(_ShapingStepper):
    """One TD3 update (eq 4.5-4.7 with a potential, stock TD3 without).

    Args:
        loss: a ``TD3Loss`` or ``PotentialShapingLoss(TD3Loss, ...)``.
        optim_actor, optim_critic: the optimisers (keys ``optimizer_actor`` /
            ``optimizer_critic`` are not used: see :meth:`state_dict`).
        policy_delay: actor update every this many critic updates.
        critic_warmup: critic-only updates before the actor starts learning.
        target_updater: soft update stepped after every actor update when
            given (``td3.target_update=step``); otherwise the recipe updates the
            targets once per epoch (:class:`~rlshape.trainers.TargetUpdateHook`).
        actor_objective: ``states -> (loss, metadata)``; default
            ``loss.actor_loss`` (−(Q̃ + Φ) on the actor states).

    Returned metrics: ``loss_qvalue`` and ``loss_actor`` (the latest actor loss).
    """

    def __init__(self, loss: LossModule, optim_actor: torch.optim.Optimizer,
                 optim_critic: torch.optim.Optimizer, *, policy_delay: int = 2,
                 critic_warmup: int = 0, target_updater: Any | None = None,
                 actor_objective: Callable[[TensorDictBase], tuple] | None = None) -> None:
        super().__init__(loss, {"qvalue": optim_critic, "actor": optim_actor})
        self.policy_delay = int(policy_delay)
        self.critic_warmup = int(critic_warmup)
        self.target_updater = target_updater
        self.actor_objective = actor_objective or loss.actor_loss
        self.last = {"loss_qvalue": 0.0, "loss_actor": 0.0}

    def step(self, trainer: Any, sub_batch: TensorDictBase) -> TensorDictBase:
        loss_qvalue, _ = self.loss.value_loss(sub_batch)
        self._apply("loss_qvalue", loss_qvalue, trainer)
        self.num_updates += 1
        if self.num_updates > self.critic_warmup and self.num_updates % self.policy_delay == 0:
            loss_actor, _ = self.actor_objective(self.actor_states(sub_batch))
            self._apply("loss_actor", loss_actor, trainer)
            if self.target_updater is not None:
                self.target_updater.step()
        return self._metrics()


class ShapingSACStepper(_ShapingStepper):
    """One SAC update (eq 4.8-4.11 with a potential): critic, actor, temperature
    (unless ``optim_alpha`` is ``None``), then a soft target update. For the first
    ``critic_warmup`` updates only the critic learns (and the targets follow it).

    Returned metrics: ``loss_qvalue``, ``loss_actor`` (and ``loss_alpha``).
    """

    def __init__(self, loss: LossModule, optim_actor: torch.optim.Optimizer,
                 optim_critic: torch.optim.Optimizer, optim_alpha: torch.optim.Optimizer | None,
                 *, target_updater: Any, critic_warmup: int = 0) -> None:
        optimizers = {"qvalue": optim_critic, "actor": optim_actor}
        if optim_alpha is not None:
            optimizers["alpha"] = optim_alpha
        super().__init__(loss, optimizers)
        self.target_updater = target_updater
        self.critic_warmup = int(critic_warmup)
        # every key from the first step on: TorchRL's Trainer averages them per batch
        self.last = {"loss_qvalue": 0.0, "loss_actor": 0.0,
                     **({"loss_alpha": 0.0} if optim_alpha is not None else {})}

    def step(self, trainer: Any, sub_batch: TensorDictBase) -> TensorDictBase:
        loss_qvalue, _ = self.loss.qvalue_v2_loss(sub_batch)
        self._apply("loss_qvalue", loss_qvalue, trainer)
        if self.num_updates >= self.critic_warmup:
            loss_actor, meta = self.loss.actor_loss(self.actor_states(sub_batch))
            self._apply("loss_actor", loss_actor, trainer)
            if "alpha" in self.optimizers:  # automatic entropy tuning
                self._apply("loss_alpha", self.loss.alpha_loss(meta["log_prob"]).mean(), trainer)
        self.target_updater.step()
        self.num_updates += 1
        return self._metrics()


__all__ = ["NonFiniteLossError", "ShapingSACStepper", "ShapingTD3Stepper", "check_finite"]
