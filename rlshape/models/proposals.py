"""Action proposals from a frozen reference policy (IBRL, Hu et al. 2023): an
option beyond the thesis (recipe key ``td3.proposal``: ``auto``, the TD3 recipe's
default, turns it on for shaped, BC-initialised runs; ``none`` is the thesis's TD3).

Why. A BC-initialised actor is competent before RL starts, but its first updates
follow a critic that has not learned anything yet: within a few hundred updates
the actor drifts away from the demonstrated actions (‖π(s_d) − a_d‖ ≈ 1.5 after
100 actor updates on Fetch PickAndPlace) and the task's only reward is lost. On
tasks where random exploration never finds the goal again, it never recovers.

What. A frozen copy of the BC actor, π_ref, proposes an action beside the RL
actor's, and the critic decides between them by the *total* value
``Q_tot = Q̃ + k·Φ`` (eq 3.20; ``Q_tot = Q`` without a potential):

* acting and evaluation (:class:`ProposalPolicy`; the exploration noise is added
  afterwards): ``rule="confident"`` (default) takes π(s) only where the critics
  agree it is better, ``min_i Q_tot,i(s, π(s)) > max_i Q_tot,i(s, π_ref(s))``, else
  π_ref(s); ``rule="greedy"`` (IBRL's) takes the larger ``min_i Q_tot,i``;
  ``rule="turns"`` makes no per-state choice: whole collector batches are acted by
  π_ref and by π in turn (:class:`~rlshape.trainers.hooks.ProposalTurnsHook`), and
  π alone is evaluated;
* bootstrap target (eq 4.6): ``ỹ = r − k·Φ(s,a) + γ(1−term)·max_{a' ∈ {π'(s')+ε,
  π_ref(s')}} min_i Q'_tot,i(s', a')`` (:meth:`rlshape.objectives.fused_td3.FusedTD3.set_bootstrap_proposal`);
  SAC (recipe key ``sac.proposal``): the larger of SAC's soft target and the
  reference's (:mod:`rlshape.objectives.sac_proposal`).

The RL actor's own loss is unchanged (eq 4.7). :meth:`ProposalPolicy.hand_over` ends
the competition in acting and evaluation: from then on π acts alone, as the thesis's
TD3 does (recipe key ``td3.proposal_until``, in env steps, default 120000; ``null``
never hands over). Why: late in a run the per-state choice mixes the two policies
within an episode, and that mixture can be worse than π alone (measured on a
PickAndPlace GAN run at 120k and 140k env steps, 50 episodes each: success 0.98 and
0.96 mixed, 1.0 and 1.0 for π alone, with returns −7.7 / −7.3 against −7.2 / −6.7).
The bootstrap target keeps its proposal. Why "confident": π is trained to
climb ``Q_tot``, so wherever the critic is still flat and noisy π(s) scores
higher than π_ref(s) by construction, and a greedy choice hands control to a
drifted actor before the critic can tell the two apart (measured on
PickAndPlace: greedy picks π on 70-80 % of states while the eval success falls
from 1.0 to 0). The twin critics' disagreement is the critic's own measure of
how far it can be trusted: π takes over where its pessimistic value beats
π_ref's optimistic one. Either way π acts wherever the critics rate it better,
so the demonstrator sets a floor, not a target, unlike the TD3+BC(λ) term of
eq 5.1.
"""
from __future__ import annotations

import copy

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import Tensor

from rlshape.models.plans import PlainParams

__all__ = ["PROPOSALS", "SELECTION_RULES", "NEXT_PROPOSAL_ACTION_KEY",
           "NEXT_PROPOSAL_POTENTIAL_KEY", "ReferenceProposal", "ProposalPolicy"]

#: the TD3 recipe's ``td3.proposal`` values: ``bc`` (the BC actor proposes),
#: ``none`` (the thesis's TD3), ``auto`` (``bc`` for shaped, BC-initialised runs)
PROPOSALS = ("auto", "bc", "none")
#: how :class:`ProposalPolicy` chooses between π and π_ref
SELECTION_RULES = ("confident", "greedy", "turns")
#: a stored transition's bootstrap proposal at s', ``[*B, act_dim]``: what the TD3 and
#: SAC losses' ``bootstrap_cache`` return and their critic targets read from a batch
NEXT_PROPOSAL_ACTION_KEY = ("next", "proposal_action")
#: the unscaled Φ(s', proposal action), ``[*B, 1]`` (``bootstrap_cache``, as above)
NEXT_PROPOSAL_POTENTIAL_KEY = ("next", "proposal_potential")


class ReferenceProposal(torch.nn.Module):
    """A frozen copy of an actor that proposes actions.

    Args:
        actor: the actor to copy (``"observation"`` → ``"action"``, or its own
            in/out keys). Call :meth:`copy_from` to refresh the copy, e.g. after
            BC pre-training; the copy is never trained.

    Calling it on an observation tensor ``[*B, obs_dim]`` returns the proposed
    action ``[*B, act_dim]``. A stochastic actor's copy (SAC) acts as the actor
    does under TorchRL's exploration type: a sample while collecting, its mode in
    evaluation (and in SAC's critic target,
    :class:`~rlshape.objectives.sac_proposal.SACProposal`). Its weights are in its
    ``state_dict`` (checkpoints).
    """

    def __init__(self, actor: TensorDictModuleBase) -> None:
        super().__init__()
        if len(actor.in_keys) != 1 or len(actor.out_keys) < 1:
            raise ValueError(f"a reference proposal needs an actor with one in_key (the "
                             f"observation), got in_keys {actor.in_keys}")
        self.reference = copy.deepcopy(actor).requires_grad_(False).eval()
        self.in_key, self.action_key = actor.in_keys[0], actor.out_keys[-1]

    @torch.no_grad()
    def copy_from(self, actor: TensorDictModuleBase) -> None:
        """Copy ``actor``'s current weights into the frozen reference."""
        self.reference.load_state_dict(actor.state_dict())

    @torch.no_grad()
    def forward(self, observation: Tensor) -> Tensor:
        td = TensorDict({self.in_key: observation}, observation.shape[:-1])
        return self.reference(td).get(self.action_key)


class ProposalPolicy(TensorDictModuleBase):
    """π(s) or π_ref(s), whichever the critics rate higher (module docstring).

    Args:
        actor: the RL actor π (a TensorDictModule writing ``action_key``).
        proposal: the frozen reference (:class:`ReferenceProposal`).
        loss: a loss with ``action_values`` (TD3:
            :meth:`~rlshape.objectives.fused_td3.FusedTD3.action_values`; SAC:
            :meth:`~rlshape.objectives.sac_proposal.SACProposal.action_values`), whose
            online critics score the two candidates.
        rule: ``"confident"``: π where ``min_i Q_tot,i(s, π(s)) > max_i
            Q_tot,i(s, π_ref(s))``; ``"greedy"``: π where ``min_i Q_tot,i(s, π(s)) >=
            min_i Q_tot,i(s, π_ref(s))`` (IBRL, Hu et al. 2023); ``"turns"``: no
            per-state choice: π_ref acts on every state while :attr:`reference_turn`,
            π otherwise (:meth:`next_turn` flips it, e.g. after each collector batch).

    Keys: reads the actor's in_keys, writes its action key. :attr:`reference_share`
    is the share of calls (states) where π_ref's action won since the last
    :meth:`reset_share`. After :meth:`hand_over` π acts alone (:attr:`reference_acts`
    is ``False``; the share counts those states as π's).
    """

    def __init__(self, actor: TensorDictModuleBase, proposal: ReferenceProposal,
                 loss: torch.nn.Module, *, rule: str = "confident") -> None:
        super().__init__()
        if rule not in SELECTION_RULES:
            raise ValueError(f"rule={rule!r} must be one of {', '.join(SELECTION_RULES)}")
        self.rule = rule
        if not hasattr(loss, "action_values"):
            raise TypeError(f"ProposalPolicy needs a TD3 or SAC loss with action_values(); "
                            f"{type(loss).__name__} has none")
        self.actor, self.proposal = actor, proposal
        object.__setattr__(self, "_loss", loss)  # not a submodule: no second copy in state_dict
        self.in_keys = list(actor.in_keys)
        self.out_keys = [actor.out_keys[-1]]
        self._chosen, self._seen = 0, 0
        #: whether π_ref still competes with π (``False`` after :meth:`hand_over`)
        self.reference_acts = True
        #: ``rule="turns"``: whether π_ref acts on every state now (else π does)
        self.reference_turn = True

    def hand_over(self) -> None:
        """From now on π acts alone: no candidate scoring, π's action is written."""
        self.reference_acts = False

    def next_turn(self) -> None:
        """``rule="turns"``: hand the acting to the other policy, π_ref ↔ π."""
        self.reference_turn = not self.reference_turn

    @property
    def reference_share(self) -> float:
        return self._chosen / self._seen if self._seen else float("nan")

    def reset_share(self) -> None:
        self._chosen, self._seen = 0, 0

    def _plain_actions(self, obs: Tensor) -> tuple[Tensor, Tensor] | None:
        """π(s) and π_ref(s) through the loss's fused actor plan on plain tensors (one
        addmm per layer, no TensorDict per module: at one state per call that
        overhead cost more than the layers), with this actor's and the reference's
        own current weights; ``None`` where the plan does not apply."""
        plan = self._loss.fused_plan() if hasattr(self._loss, "fused_plan") else None
        if plan is None or plan[0].in_key != self.proposal.in_key:
            return None
        if "_plain_ok" not in self.__dict__:  # the plan reads the loss's actor's names
            names = set(self._loss.actor_network_params.keys(True, True))
            mine = set(TensorDict.from_module(self.actor).keys(True, True))
            self.__dict__["_plain_ok"] = mine == names
            self.__dict__["_plain_params"] = (PlainParams(self.actor),
                                              PlainParams(self.proposal.reference))
        if not self.__dict__["_plain_ok"]:
            return None
        params, ref_params = self.__dict__["_plain_params"]
        return plan[0](params, obs), plan[0](ref_params, obs)

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        action_key = self.out_keys[0]
        obs = tensordict.get(self.proposal.in_key)
        if self.reference_acts and self.rule == "turns" and self.reference_turn:
            n = obs[..., 0].numel()  # π_ref alone, on every state
            self._seen, self._chosen = self._seen + n, self._chosen + n
            return tensordict.set(action_key, self.proposal(obs))
        if not self.reference_acts or self.rule == "turns":  # π alone: its action only
            self._seen += obs[..., 0].numel()
            rl = self.actor(tensordict.select(*self.in_keys).clone()).get(action_key)
            return tensordict.set(action_key, rl)
        plain = self._plain_actions(obs)
        if plain is not None:
            rl, ref = plain
        else:
            rl = self.actor(tensordict.select(*self.in_keys).clone()).get(action_key)
            ref = self.proposal(obs)
        values = self._loss.action_values(tensordict.select(*self.in_keys), [rl, ref],
                                          copies=True)  # [2, copies, *B]
        if self.rule == "greedy":
            take_ref = values[1].min(0)[0] > values[0].min(0)[0]
        else:
            take_ref = values[0].min(0)[0] <= values[1].max(0)[0]
        self._chosen += int(take_ref.sum())
        self._seen += take_ref.numel()
        tensordict.set(action_key, torch.where(take_ref.unsqueeze(-1), ref, rl))
        return tensordict
