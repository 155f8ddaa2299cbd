"""SAC's critic calls as batched tensor code (thesis eq 4.8–4.11).

TorchRL's ``SACLoss`` evaluates the critic copies through ``vmap`` over
``TensorDictParams.to_module`` (``_vmap_qnetworkN0``, and ``_vmap_qnetwork00``
for SAC v1). :class:`FusedCriticCall` replaces exactly those calls: it reads the
critic's inputs, runs the critic MLP of every copy with one ``baddbmm`` per layer
(:class:`~rlshape.models.plans.MLPPlan`), adds ``k_t·Φ`` where the shaped
loss has put Φ under ``cache_key`` (the total critic ``Q̃_i + k_t·Φ``, eq 3.20), and
returns ``{state_action_value: [C, *B, 1]}``. Everything else — the actor's
distribution, ``rsample`` and log-probabilities, the entropy terms, the targets,
the value estimators, the reductions — is TorchRL's own code, unchanged, so the
losses and gradients are TorchRL's to float rounding. Critics it does not cover
(see :class:`~rlshape.models.plans.MLPPlan`) keep TorchRL's vmap.
"""
from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.objectives import SACLoss

from rlshape._torchrl import (LossHooks, critic_call, keys_as_properties_on_bases,
                              replace_critic_call, vmapped_critic_calls)
from rlshape.models.plans import MLPPlan, module_names, probe_critic
from rlshape.objectives.sac_proposal import SACProposal

__all__ = ["FusedCriticCall", "FusedSACLoss", "fuse_critic_calls"]

class FusedCriticCall:
    """``(tensordict, params) -> {state_action_value}`` for all critic copies at once.

    Args:
        loss: the owning loss (its ``tensor_keys`` are read at each call).
        critic: the critic ``TensorDictModule`` (an MLP over its in_keys).
        plan: its :class:`MLPPlan`.
        prefix: where the critic's parameters sit in the loss's parameters
            (``("critic",)`` inside a :class:`~rlshape.objectives.ShapedQValue`).
        batched_input: whether the input TensorDict carries the copy dimension.
        shared: the shaped loss's potential holder (``None``: no Φ).
        cache_key: where :class:`~rlshape.objectives.shaped_critic.PotentialOutsideVmap`
            puts the unscaled Φ.
    """

    def __init__(self, loss: Any, critic: TensorDictModuleBase, plan: MLPPlan, prefix: tuple,
                 batched_input: bool, shared: Any = None, cache_key: Any = None,
                 fallback: Any = None) -> None:
        self.loss, self.critic, self.plan, self.prefix = loss, critic, plan, prefix
        self.batched_input, self.shared, self.cache_key = batched_input, shared, cache_key
        self.fallback = fallback  # TorchRL's vmapped call, for inputs the plan cannot take

    def __call__(self, tensordict: TensorDictBase, params: TensorDictBase) -> TensorDictBase:
        inputs = [tensordict.get(k, None) for k in self.critic.in_keys]
        if not all(isinstance(v, torch.Tensor) for v in inputs):  # e.g. a composite action
            return self.fallback(tensordict, params)
        p = params.get(self.prefix) if self.prefix else params
        copies = p.batch_size[0]
        x = torch.cat(inputs, -1)
        batch = tensordict.batch_size if self.batched_input else torch.Size(
            [copies, *tensordict.batch_size])
        if not self.batched_input:
            x = x.expand(copies, *x.shape)
        q = self.plan(p, x, copies=True)
        if self.shared is not None:
            phi = tensordict.get(self.cache_key)
            q = q + self.shared.scale * phi  # [*B, 1] broadcasts over the copies
        return TensorDict({self.loss.tensor_keys.state_action_value: q}, batch_size=batch)


def fuse_critic_calls(loss: Any, critic: TensorDictModuleBase, prefix: tuple,
                      shared: Any = None, cache_key: Any = None) -> bool:
    """Replace ``loss``'s vmapped SAC critic calls by :class:`FusedCriticCall` when the
    critic is an MLP plan that matches the module on a probe; True if it did."""
    if len(critic.out_keys) != 1:
        return False
    plan = MLPPlan.of(critic, module_names(critic))
    params = loss.qvalue_network_params
    params = params.get(prefix) if prefix else params
    if plan is None or not probe_critic(plan, critic, params[0]):
        return False
    for name, batched in vmapped_critic_calls(loss):
        if (fn := critic_call(loss, name)) is not None:
            replace_critic_call(loss, name, FusedCriticCall(loss, critic, plan, prefix, batched,
                                                            shared, cache_key, fallback=fn))
    return True


class FusedSACLoss(SACProposal, LossHooks, SACLoss):
    """TorchRL's :class:`~torchrl.objectives.SACLoss` (no potential) whose critic
    copies run as one batched computation (:class:`FusedCriticCall`); same
    constructor (``fused=False``: TorchRL's vmap), losses, parameters and ``forward``.
    It takes a bootstrap proposal (:class:`~rlshape.objectives.sac_proposal.SACProposal`)."""

    def __new__(cls, *args: Any, **kwargs: Any):
        keys_as_properties_on_bases(cls)
        return super().__new__(cls)

    def __init__(self, *, fused: bool = True, **kwargs: Any) -> None:
        object.__setattr__(self, "fused", bool(fused))
        SACLoss.__init__(self, **kwargs)

    def after_make_vmap(self) -> None:
        if self.fused:
            fuse_critic_calls(self, self.qvalue_network, ())


del FusedSACLoss.forward  # the metaclass's re-wrap; SACLoss.forward (with @dispatch) stays
