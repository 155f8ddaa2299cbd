"""Losses: PotentialShapingLoss (TD3/SAC + shaping), BC pre-training."""
from rlshape.objectives.bc import bc_mse_loss, bc_nll_loss, pretrain_bc
from rlshape.objectives.shaping import (
    PotentialShapingLoss,
    ShapedQValue,
    ShapedSACLoss,
    ShapedTD3Loss,
    evaluate_potential,
)

__all__ = [
    "PotentialShapingLoss",
    "ShapedQValue",
    "ShapedTD3Loss",
    "ShapedSACLoss",
    "evaluate_potential",
    "pretrain_bc",
    "bc_mse_loss",
    "bc_nll_loss",
]
