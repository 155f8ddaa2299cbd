"""rlshape's parts as TorchRL :class:`~torchrl.trainers.Trainer` hooks.

Each is a small :class:`~torchrl.trainers.TrainerHookBase` whose
``register(trainer)`` puts it at its stage (TorchRL 0.14's non-deprecated
stages; the optimisation itself is an
:class:`~torchrl.trainers.OptimizationStepper`, see
:mod:`rlshape.trainers.steppers`) and, when it holds state, registers it as a
Trainer module so that checkpoints carry it:

=======================  ===========================  ==========================================
hook                     stage(s)                     job
=======================  ===========================  ==========================================
``EvaluationHook``       batch_process, shutdown,     deterministic evaluation every ``every``
                         post_steps_log               env steps into ``metrics.csv``
``ShapingReplayHook``    batch_process,               store collected data in B (+ Bⁿ) with
                         process_optim_batch,         Φ(s,a) cached at insertion; draw the
                         post_steps                   critic batch; clear Bⁿ after each epoch
``DemoActorStates``      (the stepper)                demo states in every actor batch
``ScaleScheduleHook``    pre_optim_steps /            ``loss.set_step(t)`` for the k_t schedule
                         post_optim
``BCPretrainHook``       setup                        BC pre-training before the first update
``TargetUpdateHook``     post_steps                   one soft target update per epoch
``LossLogHook``          post_steps                   last losses to the run's loggers
=======================  ===========================  ==========================================

Register ``EvaluationHook`` before ``ShapingReplayHook``: the policy that
collected a batch is evaluated before the batch is stored (the recipes' order).
``EvaluationHook`` and ``LossLogHook``, which write the run's records, live in
:mod:`rlshape.trainers.record_hooks`, and the BC reference proposal's hooks
(``ReferenceProposalHook``, ``ProposalHandoverHook``, ``ProposalTurnsHook``) in
:mod:`rlshape.trainers.proposal_hooks`; both are re-exported here.
"""
from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any, Callable

import torch
from tensordict import TensorDictBase
from torchrl.trainers import TrainerHookBase

from rlshape._torchrl import optim_count
from rlshape.trainers.hook_base import StatelessHook
from rlshape.trainers.proposal_hooks import (ProposalHandoverHook, ProposalTurnsHook,
                                             ReferenceProposalHook)
from rlshape.trainers.record_hooks import EvaluationHook, LossLogHook


class ShapingReplayHook(StatelessHook):
    """Feeds a :class:`~rlshape.data.ShapingReplay` from the collector and the
    optimisation steps from it.

    * ``batch_process``: ``replay.extend(batch)`` (1-step buffer B, n-step buffer
      Bⁿ with the terminal fix, Φ(s,a) cached under ``"potential"``);
    * ``process_optim_batch``: returns ``replay.sample_critic()``;
    * ``post_steps``: ``replay.clear_nstep()`` when ``clear_nstep`` (Algorithm 2
      line 23).

    Checkpoints store the RL and n-step buffers with ``ReplayBuffer.dump``
    (TensorDict memmap storage); the demo buffers are rebuilt from the demos.

    Examples:
        With a stand-in for the Trainer that prints what is registered:

        >>> from types import SimpleNamespace
        >>> from rlshape.data import ShapingReplay
        >>> from rlshape.envs import make_env
        >>> trainer = SimpleNamespace(register_op=lambda stage, op: print(stage),
        ...                           register_module=lambda name, m: print("module:", name))
        >>> hook = ShapingReplayHook(ShapingReplay(1000, 8, gamma=0.95, nstep=3))
        >>> hook.register(trainer)
        batch_process
        process_optim_batch
        post_steps
        module: shaping_replay
        >>> batch = make_env("reach2d").rollout(10)  # a collected batch, [T] = [10]
        >>> hook.extend(batch)  # batch_process
        >>> hook.sample(batch).shape  # process_optim_batch: the critic batch
        torch.Size([8])
        >>> hook.end_of_epoch()  # post_steps: Bⁿ cleared (Algorithm 2 line 23)
        >>> len(hook.replay), len(hook.replay.nstep_buffer)
        (10, 0)
    """

    def __init__(self, replay: Any, *, clear_nstep: bool = True,
                 device: torch.device | str | None = None) -> None:
        self.replay = replay
        self.clear_nstep = clear_nstep
        self.device = device

    def extend(self, batch: TensorDictBase) -> None:
        self.replay.extend(batch if self.device is None else batch.to(self.device))

    def sample(self, batch: TensorDictBase) -> TensorDictBase:
        return self.replay.sample_critic()

    def end_of_epoch(self) -> None:
        if self.clear_nstep:
            self.replay.clear_nstep()

    def _buffers(self) -> dict[str, Any]:
        out = {"rl": self.replay.buffer}
        if self.replay.nstep_buffer is not None:
            out["nstep"] = self.replay.nstep_buffer
        return out

    def dump(self, path: str | Path) -> None:
        """Write the RL (and n-step) buffers under ``path`` (memmap storage)."""
        for name, buffer in self._buffers().items():
            buffer.dump(Path(path) / name)

    def load(self, path: str | Path) -> None:
        """Read the buffers :meth:`dump` wrote (``ReplayBuffer.load``)."""
        for name, buffer in self._buffers().items():
            buffer.load(Path(path) / name)

    def register(self, trainer: Any, name: str = "shaping_replay") -> None:
        trainer.register_op("batch_process", self.extend)
        trainer.register_op("process_optim_batch", self.sample)
        trainer.register_op("post_steps", self.end_of_epoch)
        trainer.register_module(name, self)


class DemoActorStates(StatelessHook):
    """Adds ``replay.sample_demos()`` states to every actor batch (§4.4.2): the
    actor update of the Trainer's stepper sees the critic batch's RL states
    followed by ``replay.demo_buffer``'s batch size of demo states.

    Examples:
        >>> from types import SimpleNamespace
        >>> from rlshape.data import ShapingReplay
        >>> from rlshape.envs import expert_demos, make_env
        >>> replay = ShapingReplay(1000, 16, gamma=0.95, demos=expert_demos("reach2d", 2),
        ...                        demo_batch_size=8)
        >>> replay.extend(make_env("reach2d").rollout(20))
        >>> trainer = SimpleNamespace(optimization_stepper=SimpleNamespace())
        >>> hook = DemoActorStates(replay, ["observation"])
        >>> hook.register(trainer)  # the stepper calls it on each critic batch
        >>> trainer.optimization_stepper.actor_states is hook
        True
        >>> hook(replay.sample_critic()).shape  # 16 RL states + 8 demo states
        torch.Size([24])
    """

    def __init__(self, replay: Any, keys: list) -> None:
        self.replay = replay
        self.keys = list(keys)

    def __call__(self, batch: TensorDictBase) -> TensorDictBase:
        return self.replay.sample_actor(batch, self.keys)

    def register(self, trainer: Any, name: str = "demo_actor_states") -> None:
        trainer.optimization_stepper.actor_states = self


class ScaleScheduleHook(StatelessHook):
    """Tells the loss the step of its k_t schedule (``loss.set_step(t)``).

    Args:
        loss: a :class:`~rlshape.objectives.PotentialShapingLoss`.
        unit: ``"frames"`` (the recipes': ``t`` = env steps collected, set once
            per batch before its updates) or ``"optim_steps"`` (``t`` = the
            Trainer's optimisation-step count, set after every step).

    Examples:
        With stand-ins for the Trainer and for the loss (only its ``set_step`` is
        used):

        >>> from types import SimpleNamespace
        >>> trainer = SimpleNamespace(collected_frames=0, _optim_count=0,
        ...                           register_op=lambda stage, op: print(stage))
        >>> loss = SimpleNamespace(set_step=lambda t: print("set_step", t))
        >>> hook = ScaleScheduleHook(loss)
        >>> hook.register(trainer)
        pre_optim_steps
        >>> trainer.collected_frames = 1000
        >>> hook()
        set_step 1000
        >>> ScaleScheduleHook(loss, unit="optim_steps").register(trainer)
        post_optim
    """

    def __init__(self, loss: Any, unit: str = "frames") -> None:
        if unit not in ("frames", "optim_steps"):
            raise ValueError(f"unit must be 'frames' or 'optim_steps', got {unit!r}")
        self.loss = loss
        self.unit = unit
        self._trainer: Any = None

    def __call__(self) -> None:
        t = self._trainer.collected_frames if self.unit == "frames" else optim_count(self._trainer)
        self.loss.set_step(int(t))

    def register(self, trainer: Any, name: str = "scale_schedule") -> None:
        self._trainer = trainer
        trainer.register_op("pre_optim_steps" if self.unit == "frames" else "post_optim", self)


class BCPretrainHook(TrainerHookBase):
    """Behaviour cloning before the first collection (Trainer ``setup``), then
    the loss's target networks are reset to the cloned weights (as if the loss
    had been built after BC). Skipped when resumed from a checkpoint.

    Args:
        pretrain: ``() -> Any``, e.g. ``partial(pretrain_bc, actor, demos, ...)``.
        target_updater: a TorchRL target updater whose ``init_()`` copies the
            online weights into the targets, or ``None``.

    Examples:
        >>> from types import SimpleNamespace
        >>> trainer = SimpleNamespace(register_op=lambda stage, op: print(stage),
        ...                           register_module=lambda name, m: print("module:", name))
        >>> hook = BCPretrainHook(lambda: print("cloning"))
        >>> hook.register(trainer)
        setup
        module: bc_pretrain
        >>> hook()
        cloning
        >>> hook()  # only once
        >>> hook.state_dict()
        {'done': True}
    """

    def __init__(self, pretrain: Callable[[], Any], target_updater: Any | None = None) -> None:
        self.pretrain = pretrain
        self.target_updater = target_updater
        self.done = False

    def __call__(self) -> None:
        if self.done:
            return
        self.pretrain()
        if self.target_updater is not None:
            with warnings.catch_warnings():  # "Updated already initialized": on purpose
                warnings.simplefilter("ignore", UserWarning)
                self.target_updater.init_()
        self.done = True

    def state_dict(self) -> dict[str, Any]:
        return {"done": self.done}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.done = bool(state_dict["done"])

    def register(self, trainer: Any, name: str = "bc_pretrain") -> None:
        trainer.register_op("setup", self)
        trainer.register_module(name, self)


class TargetUpdateHook(StatelessHook):
    """One ``target_updater.step()`` after the optimisation steps of each
    collected batch (Algorithm 2 lines 20-22).

    Examples:
        >>> from types import SimpleNamespace
        >>> trainer = SimpleNamespace(register_op=lambda stage, op: print(stage))
        >>> hook = TargetUpdateHook(SimpleNamespace(step=lambda: print("soft update")))
        >>> hook.register(trainer)
        post_steps
        >>> hook()
        soft update
    """

    def __init__(self, target_updater: Any) -> None:
        self.target_updater = target_updater

    def __call__(self) -> None:
        self.target_updater.step()

    def register(self, trainer: Any, name: str = "target_update") -> None:
        trainer.register_op("post_steps", self)


__all__ = ["BCPretrainHook", "DemoActorStates", "EvaluationHook", "LossLogHook",
           "ProposalHandoverHook", "ProposalTurnsHook", "ReferenceProposalHook",
           "ScaleScheduleHook", "ShapingReplayHook", "TargetUpdateHook"]
