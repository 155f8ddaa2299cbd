"""Networks: the recipes' actors and critics, and their batched evaluation.

* :mod:`rlshape.models.networks` — actor and critic networks for TD3 / SAC (thesis
  Appendix A: 3×256 MLPs), input standardisation and the exploration policy;
* :mod:`rlshape.models.plans` — a TorchRL MLP module read as plain batched tensor
  steps, so the twin critic copies run as one ``baddbmm`` per layer (the losses'
  fused update and the proposal policy use it);
* :mod:`rlshape.models.proposals` — the acting policy of the BC reference proposal:
  a frozen BC actor beside π, the critics choosing between them (IBRL).
"""
from rlshape.models.networks import (ObsStats, Standardized, make_critic,
                                     make_exploration_policy, make_potential, make_sac_actor,
                                     make_td3_actor, observation_stats, pessimistic_value)
from rlshape.models.proposals import ProposalPolicy, ReferenceProposal

__all__ = ["make_td3_actor", "make_sac_actor", "make_critic", "make_exploration_policy",
           "pessimistic_value", "make_potential", "Standardized", "observation_stats",
           "ObsStats", "ProposalPolicy", "ReferenceProposal"]
