"""The Trainer hooks of the BC reference proposal (:mod:`rlshape.models.proposals`):
:class:`ReferenceProposalHook` (the frozen copy of the BC actor, made at ``setup``),
:class:`ProposalHandoverHook` (π acts alone from a given env step on) and
:class:`ProposalTurnsHook` (whole batches acted by π_ref and by π in turn). See
:mod:`rlshape.trainers.hooks` for the stages every hook uses; they are re-exported
there."""
from __future__ import annotations

from typing import Any

from torchrl.trainers import TrainerHookBase

from rlshape.trainers.hook_base import StatelessHook


class ReferenceProposalHook(TrainerHookBase):
    """At the Trainer's ``setup`` (after BC pre-training), copy the actor into the
    frozen :class:`~rlshape.models.proposals.ReferenceProposal`, once; its
    weights are checkpointed with this hook, so a resumed run keeps its reference.

    With ``replay`` and ``loss`` (a TD3 or SAC loss with this bootstrap proposal), the
    replay then stores the proposal's action and Φ at each transition's next state
    (``replay.set_bootstrap_cache(loss.bootstrap_cache)``), so the updates do not
    evaluate them again.

    Examples:
        >>> import torch
        >>> from types import SimpleNamespace
        >>> from torchrl.data import Bounded
        >>> from rlshape.models import ReferenceProposal, make_td3_actor
        >>> actor = make_td3_actor(2, Bounded(-1.0, 1.0, shape=(2,)), [16])
        >>> reference = ReferenceProposal(actor)
        >>> trainer = SimpleNamespace(register_op=lambda stage, op: print(stage),
        ...                           register_module=lambda name, module: print(name))
        >>> hook = ReferenceProposalHook(reference, actor)
        >>> hook.register(trainer)
        setup
        reference_proposal
        >>> from tensordict import TensorDict
        >>> obs = torch.zeros(1, 2)
        >>> acts = lambda: actor(TensorDict({"observation": obs}, [1]))["action"]
        >>> with torch.no_grad():  # BC pre-training changed the actor...
        ...     _ = [p.add_(0.1) for p in actor.parameters()]
        >>> torch.allclose(reference(obs), acts())
        False
        >>> hook()  # ...and setup copies it into the frozen reference, once
        >>> torch.allclose(reference(obs), acts())
        True
        >>> hook.state_dict()["done"]
        True
    """

    def __init__(self, reference: Any, actor: Any, *, replay: Any = None,
                 loss: Any = None) -> None:
        self.reference, self.actor = reference, actor
        self.replay, self.loss = replay, loss
        self.done = False

    def __call__(self) -> None:
        if not self.done:
            self.reference.copy_from(self.actor)
            self.done = True
        if self.replay is not None and self.loss is not None:
            self.replay.set_bootstrap_cache(self.loss.bootstrap_cache)

    def state_dict(self) -> dict[str, Any]:
        return {"done": self.done, "reference": self.reference.state_dict()}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.done = bool(state_dict["done"])
        self.reference.load_state_dict(state_dict["reference"])

    def register(self, trainer: Any, name: str = "reference_proposal") -> None:
        trainer.register_op("setup", self)
        trainer.register_module(name, self)


class ProposalHandoverHook(StatelessHook):
    """Hand the acting over to π alone once ``at_frames`` env steps are collected
    (:meth:`~rlshape.models.proposals.ProposalPolicy.hand_over`; recipe key
    ``td3.proposal_until``). Checked before each batch's updates, so the next batch
    and every later evaluation act with π; stateless, as a resumed run re-derives it
    from the Trainer's frame count.

    Examples:
        >>> from types import SimpleNamespace
        >>> trainer = SimpleNamespace(collected_frames=0, register_op=lambda *a: None)
        >>> acting = SimpleNamespace(hand_over=lambda: print("π acts alone"))
        >>> hook = ProposalHandoverHook(acting, at_frames=1000)
        >>> hook.register(trainer)
        >>> hook()
        >>> trainer.collected_frames = 1000
        >>> hook()
        π acts alone
        >>> hook()
    """

    def __init__(self, acting: Any, *, at_frames: int) -> None:
        self.acting, self.at_frames = acting, int(at_frames)
        self.done = False
        self._trainer: Any = None

    def __call__(self) -> None:
        if not self.done and self._trainer.collected_frames >= self.at_frames:
            self.acting.hand_over()
            self.done = True

    def register(self, trainer: Any, name: str = "proposal_handover") -> None:
        self._trainer = trainer
        trainer.register_op("pre_optim_steps", self)


class ProposalTurnsHook(TrainerHookBase):
    """``td3.proposal_rule=turns``: after each collected batch's updates, hand the
    acting to the other policy (:meth:`~rlshape.models.proposals.ProposalPolicy.next_turn`),
    so whole batches are acted by π_ref and by π in turn. Whose turn it is goes
    into checkpoints with this hook.

    Examples:
        >>> from types import SimpleNamespace
        >>> acting = SimpleNamespace(reference_turn=True)
        >>> acting.next_turn = lambda: setattr(acting, "reference_turn", not acting.reference_turn)
        >>> hook = ProposalTurnsHook(acting)
        >>> hook(); acting.reference_turn
        False
        >>> hook.state_dict()
        {'reference_turn': False}
        >>> hook.load_state_dict({"reference_turn": True}); acting.reference_turn
        True
    """

    def __init__(self, acting: Any) -> None:
        self.acting = acting

    def __call__(self) -> None:
        self.acting.next_turn()

    def state_dict(self) -> dict[str, Any]:
        return {"reference_turn": bool(self.acting.reference_turn)}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.acting.reference_turn = bool(state_dict["reference_turn"])

    def register(self, trainer: Any, name: str = "proposal_turns") -> None:
        trainer.register_op("post_steps", self)
        trainer.register_module(name, self)


__all__ = ["ProposalHandoverHook", "ProposalTurnsHook", "ReferenceProposalHook"]
