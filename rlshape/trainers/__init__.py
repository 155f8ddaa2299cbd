"""rlshape on TorchRL's :class:`~torchrl.trainers.Trainer`: optimisation steppers,
hooks (replay with cached Φ and n-step, demo states for the actor, k_t schedule,
BC pre-training, evaluation into ``metrics.csv``), checkpointing, and the
builder the recipes use (:func:`make_shaping_trainer`)."""
from rlshape.trainers.checkpoint import (
    CheckpointHook,
    latest_checkpoint,
    load_checkpoint,
    save_checkpoint,
)
from rlshape.trainers.hooks import (
    BCPretrainHook,
    DemoActorStates,
    EvaluationHook,
    LossLogHook,
    ReferenceProposalHook,
    ScaleScheduleHook,
    ShapingReplayHook,
    TargetUpdateHook,
)
from rlshape.trainers.steppers import (
    NonFiniteLossError,
    ShapingSACStepper,
    ShapingTD3Stepper,
    check_finite,
)


def __getattr__(name: str):
    # the builder pulls in the envs and models: imported on first use
    if name in ("make_shaping_trainer", "ShapingRun"):
        from rlshape.trainers import builder

        return getattr(builder, name)
    raise AttributeError(f"module 'rlshape.trainers' has no attribute {name!r}")


__all__ = [
    "BCPretrainHook", "CheckpointHook", "DemoActorStates", "EvaluationHook", "LossLogHook",
    "NonFiniteLossError", "ReferenceProposalHook", "ScaleScheduleHook", "ShapingReplayHook",
    "ShapingRun",
    "ShapingSACStepper", "ShapingTD3Stepper", "TargetUpdateHook", "check_finite",
    "latest_checkpoint", "load_checkpoint", "make_shaping_trainer", "save_checkpoint",
]
