"""Losses: PotentialShapingLoss (TD3/SAC + shaping), BC pre-training, and the
hybrid TD3+BC(λ) / Q-filter baselines.

``ProposalPolicy`` and ``ReferenceProposal`` (the acting policy of the BC reference
proposal) live in :mod:`rlshape.models.proposals`; they are re-exported here, where
they were before, so existing imports keep working."""
from rlshape.objectives.diagnostics import actor_diagnostics
from rlshape.objectives.bc import bc_mse_loss, bc_nll_loss, pretrain_bc
from rlshape.objectives.fused_sac import FusedSACLoss
from rlshape.objectives.fused_td3 import FusedTD3Loss
from rlshape.objectives.hybrid import bc_anchored_actor_loss, td3_bc_actor_loss
from rlshape.objectives.sac_proposal import SACProposal
from rlshape.models.proposals import ProposalPolicy, ReferenceProposal  # re-export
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
    "FusedTD3Loss",
    "FusedSACLoss",
    "SACProposal",
    "evaluate_potential",
    "pretrain_bc",
    "bc_mse_loss",
    "bc_nll_loss",
    "td3_bc_actor_loss",
    "bc_anchored_actor_loss",
    "actor_diagnostics",
    "ProposalPolicy",
    "ReferenceProposal",
]
