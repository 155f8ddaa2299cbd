"""A frozen reference policy in SAC's critic target, and the critic's scores for acting.

The SAC counterpart of TD3's bootstrap proposal
(:meth:`rlshape.objectives.fused_td3.FusedTD3.set_bootstrap_proposal`; IBRL, Hu et
al. 2023; not in the thesis). With a proposal ``π_ref`` (e.g. a frozen copy of the
BC actor, :class:`~rlshape.models.proposals.ReferenceProposal`, read at its mode),
the soft critic target of eq 4.9 becomes the larger of SAC's own and the
reference's:

``y = max(r + γ(1−term)·(min_i Q'_tot,i(s', a') − α log π(a'|s')),
r + γ(1−term)·min_i Q'_tot,i(s', π_ref(s')))``, with ``a' ~ π(·|s')``,

``Q_tot = Q̃ + k_t·Φ`` with a potential (eq 3.20) and ``Q`` without. Both targets
come from the loss's own TD(0) estimator, which is increasing in the next-state
value, so this is the TD(0) target of the larger next-state value. The reference's
action carries no entropy term: it is one action, not a distribution. The actor's
loss (eq 4.11) and α's are unchanged.

:meth:`SACProposal.action_values` scores candidate actions with the online critics,
for :class:`~rlshape.models.proposals.ProposalPolicy`, which lets the critics choose
between π and π_ref when acting.

π_ref and Φ are frozen, so π_ref(s') and Φ(s', π_ref(s')) are fixed per stored
transition: :meth:`SACProposal.bootstrap_cache` computes them once, for
:meth:`rlshape.data.ShapingReplay.set_bootstrap_cache` to store at insertion (as TD3
does), and the target reads them from the batch instead of evaluating the reference
and Φ at every update.
"""
from __future__ import annotations

from collections.abc import Callable

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torch import Tensor
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives.value import TD0Estimator

from rlshape._torchrl import SACTargetHook, sac_critic_call, sac_version
from rlshape.models.proposals import NEXT_PROPOSAL_ACTION_KEY, NEXT_PROPOSAL_POTENTIAL_KEY

__all__ = ["SACProposal"]


class SACProposal(SACTargetHook):
    """Mixin over TorchRL's ``SACLoss`` (v2): a bootstrap proposal in the critic
    target (module docstring) and :meth:`action_values`. Used by
    :class:`~rlshape.objectives.ShapedSACLoss` and
    :class:`~rlshape.objectives.FusedSACLoss`.

    Examples:
        >>> import torch
        >>> from torchrl.data import Bounded
        >>> from rlshape.envs import expert_demos
        >>> from rlshape.models import ReferenceProposal, make_critic, make_sac_actor
        >>> from rlshape.objectives import FusedSACLoss
        >>> spec = Bounded(-1.0, 1.0, shape=(2,))
        >>> actor = make_sac_actor(2, spec, [16])
        >>> loss = FusedSACLoss(actor_network=actor, qvalue_network=make_critic(2, 2, [16]),
        ...                     action_spec=spec)
        >>> loss.make_value_estimator(gamma=0.95)
        >>> loss.set_bootstrap_proposal(ReferenceProposal(actor))  # e.g. after BC
        >>> batch = expert_demos("reach2d", 2)[:8]
        >>> loss.action_values(batch, [batch["action"], -batch["action"]]).shape
        torch.Size([2, 8])
        >>> sorted(k for k in loss(batch).keys() if k.startswith("loss_"))
        ['loss_actor', 'loss_alpha', 'loss_qvalue']
    """

    def set_bootstrap_proposal(self, proposal: Callable[[Tensor], Tensor] | None) -> None:
        """Let ``proposal(s') -> a'`` compete with π in the critic target (module
        docstring); it is called at its deterministic mode on the batch's next
        states under ``proposal.in_key`` (``"observation"`` if it has none, as
        :class:`~rlshape.models.proposals.ReferenceProposal` has). ``None`` restores
        SAC's target. Needs SAC v2 (no state-value network) and a TD(0) value
        estimator."""
        if proposal is not None and sac_version(self) != 2:
            raise ValueError("a bootstrap proposal needs SAC v2 (SACLoss without a "
                             "value_network)")
        object.__setattr__(self, "bootstrap_proposal", proposal)

    def adjust_target(self, tensordict: TensorDictBase, target: Tensor) -> Tensor:
        proposal = self.__dict__.get("bootstrap_proposal")
        if proposal is None:
            return target
        estimator = self.value_estimator
        if not isinstance(estimator, TD0Estimator):
            raise ValueError(f"a bootstrap proposal needs the TD(0) value estimator; this "
                             f"loss has {type(estimator).__name__}")
        with torch.no_grad():
            stored = tensordict.get(NEXT_PROPOSAL_ACTION_KEY, None) is not None
            ref = tensordict if stored else self.bootstrap_cache(tensordict)
            value = self._copy_values(
                tensordict.get("next"), ref.get(NEXT_PROPOSAL_ACTION_KEY),
                self.target_qvalue_network_params, ref.get(NEXT_PROPOSAL_POTENTIAL_KEY, None),
            ).min(0)[0]
            td = tensordict.clone(False)
            td.set(("next", estimator.tensor_keys.value), value.unsqueeze(-1))
            reference = estimator.value_estimate(td).squeeze(-1)
        return torch.maximum(target, reference)

    @torch.no_grad()
    def bootstrap_cache(self, tensordict: TensorDictBase) -> dict[NestedKey, Tensor]:
        """The reference's action at each transition's next state, at its mode, under
        :data:`~rlshape.models.proposals.NEXT_PROPOSAL_ACTION_KEY` and, with a
        potential, the unscaled Φ(s', that action) under
        :data:`~rlshape.models.proposals.NEXT_PROPOSAL_POTENTIAL_KEY` (module
        docstring): what :meth:`adjust_target` reads from a batch that carries them.
        Valid for 1-step rows only (s' is the row's next state)."""
        proposal = self.__dict__.get("bootstrap_proposal")
        if proposal is None:
            raise ValueError("bootstrap_cache needs a bootstrap proposal (set_bootstrap_proposal)")
        next_td = tensordict.get("next")
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            action = proposal(next_td.get(getattr(proposal, "in_key", "observation")))
        out = {NEXT_PROPOSAL_ACTION_KEY: action}
        qvalue = self.qvalue_network
        if hasattr(qvalue, "evaluate_potential"):  # shaped: Q_tot = Q̃ + k_t·Φ
            out[NEXT_PROPOSAL_POTENTIAL_KEY] = qvalue.evaluate_potential(
                self._pairs(next_td, action))
        return out

    @torch.no_grad()
    def action_values(self, tensordict: TensorDictBase, actions: list[Tensor], *,
                      copies: bool = False) -> Tensor:
        """``min_i Q_tot,i(s, a)`` of the online critics for each candidate action in
        ``actions`` (each ``[*B, act_dim]``, states from ``tensordict``):
        ``[len(actions), *B]``; with ``copies=True`` every copy's value,
        ``[len(actions), num_qvalue_nets, *B]``."""
        params = self.qvalue_network_params
        values = torch.stack([self._copy_values(tensordict, a, params) for a in actions])
        return values if copies else values.min(1)[0]

    def _copy_values(self, tensordict: TensorDictBase, action: Tensor, params,
                     phi: Tensor | None = None) -> Tensor:
        """Every critic copy's ``Q_tot`` at ``(s, action)``: ``[C, *B]``; ``phi``: the
        unscaled Φ there, if known (else the critic call evaluates it)."""
        pairs = self._pairs(tensordict, action)
        if phi is not None:
            pairs.set(self.cache_key, phi)
        out = sac_critic_call(self)(pairs, params)  # fused, and k_t·Φ added where shaped
        return out.get(self.tensor_keys.state_action_value).squeeze(-1)

    def _pairs(self, tensordict: TensorDictBase, action: Tensor) -> TensorDictBase:
        """The critic's inputs from ``tensordict`` with ``action`` as the action."""
        keys = [k for k in self.qvalue_network.in_keys if k != getattr(self, "cache_key", None)]
        return tensordict.select(*keys, strict=False).set(self.tensor_keys.action, action)
