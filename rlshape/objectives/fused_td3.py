"""TorchRL's TD3 losses computed as plain batched tensor code (thesis eq 4.5–4.7).

TorchRL's ``TD3Loss`` evaluates its networks through ``TensorDictParams.to_module``
and ``vmap`` over the critic copies, building and selecting TensorDicts at every
step; on a small CPU that bookkeeping costs as much as the matmuls of a 3×256
update. :class:`FusedTD3` computes the *same* losses from the *same* parameters
(``loss.actor_network_params``, ``loss.qvalue_network_params`` and their targets,
so optimisers, :class:`~torchrl.objectives.SoftUpdate` and ``state_dict`` are
untouched) with one ``baddbmm`` per critic layer for all copies:

* critic (eq 4.5–4.6): ``a' = clip(π'(s') + clip(ε, ±c), low, high)`` with
  ``ε ~ N(0, σ²)`` drawn first with ``randn_like`` (TorchRL's order, so a seeded
  run draws the same noise), ``Q_tot,i = Q̃_i + k_t·Φ``, target from the loss's
  own value estimator on ``min_i Q'_tot,i(s', a')``, loss
  ``Σ_i reduce(ℓ(Q_tot,i(s, a), y))``;
* actor (eq 4.7): ``−(Q̃_1(s, π(s)) + k_t·Φ(s, π(s)))``; the gradient flows through
  copy 1 only (as in TorchRL, which uses ``[0]``), so the other copies are
  evaluated without a graph, for the ``state_action_value_actor`` metadata.

It applies when the actor is a chain of ``TensorDictModule(MLP)`` /
``TanhModule`` steps from one observation key to the action, each critic is a
``TensorDictModule`` over a TorchRL ``MLP`` (or ``nn.Sequential``) of ``Linear``
layers, LayerNorm layers and parameter-free activations (optionally behind a
``Standardized`` input normalisation; see :mod:`rlshape.models.plans`),
and no prioritised weights are in the
batch; a probe at construction compares it with the modules' own outputs. Where
any of this fails, the base ``TD3Loss`` code runs (same values).
"""
from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase, TensorDictParams
from tensordict.utils import NestedKey
from torch import Tensor
from torchrl.objectives import TD3Loss
from torchrl.objectives.utils import distance_loss

from rlshape._torchrl import keys_as_properties_on_bases, priority_weight, reduce_loss
from rlshape.models.plans import (ActorPlan, CopiesOf, MLPPlan, PlainParams, module_names,
                                  probe_critic, tensordict_of)
from rlshape.models.proposals import NEXT_PROPOSAL_ACTION_KEY, NEXT_PROPOSAL_POTENTIAL_KEY

__all__ = ["FusedTD3", "FusedTD3Loss", "MLPPlan", "ActorPlan", "NEXT_PROPOSAL_ACTION_KEY",
           "NEXT_PROPOSAL_POTENTIAL_KEY"]

class FusedTD3:
    """Mixin over :class:`~torchrl.objectives.TD3Loss`: ``value_loss`` and
    ``actor_loss`` as batched tensor code (module docstring); ``fused=False`` or an
    unsupported network runs the base code. Subclasses with a potential override
    :meth:`_potential_at` (Φ is 0 here)."""

    fused: bool = True

    # -- plan -----------------------------------------------------------------
    def _critic_module(self) -> tuple[TensorDictModuleBase, tuple]:
        return self.qvalue_network, ()

    def fused_plan(self) -> tuple[ActorPlan, MLPPlan, tuple] | None:
        """``(actor plan, critic plan, critic param prefix)``, or ``None`` when the
        base TD3Loss code runs (``fused=False`` or networks it does not cover)."""
        if not self.fused:
            return None
        cache = self.__dict__.get("_fused_plan_cache")
        key = (self.tensor_keys.action, self.tensor_keys.state_action_value)
        if cache is None or cache[0] != key:
            cache = (key, self._build_plan())
            self.__dict__["_fused_plan_cache"] = cache
        return cache[1]

    def _build_plan(self):
        critic, prefix = self._critic_module()
        action = self.tensor_keys.action
        if len(critic.out_keys) != 1 or not isinstance(self.actor_network, TensorDictModuleBase):
            return None
        actor = ActorPlan.of(self.actor_network, action)
        plan = MLPPlan.of(critic, module_names(critic))
        if actor is None or plan is None or not self._probe(actor, plan, critic, prefix):
            return None
        return actor, plan, prefix

    @torch.no_grad()
    def _probe(self, actor: ActorPlan, plan: MLPPlan, critic, prefix) -> bool:
        g = torch.Generator().manual_seed(0)
        ref = next(iter(self.actor_network_params.values(True, True)))
        try:
            first = actor.steps[0]
            obs = torch.randn(5, first.in_features, generator=g).to(ref)
            with self.actor_network_params.to_module(self.actor_network):
                theirs = self.actor_network(tensordict_of({actor.in_key: obs}, [5])).get(
                    self.tensor_keys.action)
            if not torch.allclose(actor(self.actor_network_params, obs), theirs, atol=1e-5, rtol=1e-4):
                return False
        except Exception:  # any structure the plan misreads: the base code runs
            return False
        params = self.qvalue_network_params.get(prefix) if prefix else self.qvalue_network_params
        return probe_critic(plan, critic, params[0])

    # -- Φ (none here) ----------------------------------------------------------
    def _potential_at(self, inputs: dict, batch: torch.Size, cached: Tensor | None,
                      scaled: bool = True) -> Tensor | None:
        """``k_t·Φ`` (``scaled=False``: Φ) of the pairs ``inputs`` (``{critic/potential
        key: tensor}``), ``[*batch, 1]``, or ``None`` for no potential."""
        return None

    def _critic_inputs(self, plan: MLPPlan, td: TensorDictBase, action: Tensor | None,
                       prefix: NestedKey | None = None) -> tuple[Tensor, dict]:
        critic, _ = self._critic_module()
        action_key = self.tensor_keys.action
        inputs = {}
        for key in self._input_keys():
            if key == action_key and action is not None:
                inputs[key] = action
            else:
                inputs[key] = td.get(key if prefix is None else _join(prefix, key))
        return torch.cat([inputs[k] for k in critic.in_keys], -1), inputs

    def _input_keys(self) -> list:
        critic, _ = self._critic_module()
        return list(critic.in_keys)

    # -- action proposals (rlshape.models.proposals) ------------------------------
    def set_bootstrap_proposal(self, proposal: Callable[[Tensor], Tensor] | None) -> None:
        """Let ``proposal(s') -> a'`` (e.g. a frozen BC actor,
        :class:`~rlshape.models.proposals.ReferenceProposal`) compete with the
        target actor in the bootstrap: ``max(min_i Q'_tot,i(s', π'(s')+ε),
        min_i Q'_tot,i(s', proposal(s')))`` (IBRL). ``None`` restores TD3's target.
        Needs the fused update (``fused=True`` and networks it covers)."""
        if proposal is not None and self.fused_plan() is None:
            raise ValueError("a bootstrap proposal needs the fused TD3 update (fused=True "
                             "and an MLP actor and critic); this loss runs TorchRL's own code")
        object.__setattr__(self, "bootstrap_proposal", proposal)

    @torch.no_grad()
    def bootstrap_cache(self, tensordict: TensorDictBase) -> dict[NestedKey, Tensor]:
        """What the bootstrap reads from a batch instead of computing it, for the
        transitions in ``tensordict``: the proposal's action at s' (clamped to the
        action bounds) under :data:`NEXT_PROPOSAL_ACTION_KEY` and, with a potential,
        the unscaled Φ(s', that action) under :data:`NEXT_PROPOSAL_POTENTIAL_KEY`.

        The proposal and Φ are frozen, so both are fixed per stored transition:
        :meth:`rlshape.data.ShapingReplay.set_bootstrap_cache` stores them at
        insertion, and the value loss then evaluates neither per update (k_t
        scales the cached Φ at use). Valid for 1-step rows only (s' is the row's
        next state)."""
        proposal = self.__dict__.get("bootstrap_proposal")
        plan = self.fused_plan()
        if proposal is None or plan is None:
            raise ValueError("bootstrap_cache needs a bootstrap proposal "
                             "(set_bootstrap_proposal) and the fused TD3 update")
        actor, critic, _ = plan
        next_obs = tensordict.get(_join("next", actor.in_key))
        action = proposal(next_obs).clamp(self.min_action, self.max_action)
        out = {NEXT_PROPOSAL_ACTION_KEY: action}
        _, inputs = self._critic_inputs(critic, tensordict, action, prefix="next")
        phi = self._potential_at(inputs, tensordict.batch_size, None, scaled=False)
        if phi is not None:
            out[NEXT_PROPOSAL_POTENTIAL_KEY] = phi
        return out

    @torch.no_grad()
    def action_values(self, tensordict: TensorDictBase, actions: list[Tensor], *,
                      copies: bool = False) -> Tensor:
        """``min_i Q_tot,i(s, a)`` of the online critics for each candidate action
        in ``actions`` (each ``[*B, act_dim]``, states from ``tensordict``):
        ``[len(actions), *B]``; with ``copies=True`` every copy's value,
        ``[len(actions), num_qvalue_nets, *B]``. ``Q_tot = Q̃ + k_t·Φ`` with a potential."""
        plan = self.fused_plan()
        if plan is None:
            raise ValueError("action_values needs the fused TD3 update (fused=True and an "
                             "MLP actor and critic)")
        _, critic, prefix = plan
        params = self._plain("qvalue_network_params", prefix)
        n = len(actions)  # all candidates in one batched call: [n, *B]
        action = torch.stack(actions)
        states = tensordict.expand(n, *tensordict.batch_size)
        values = self._total_q(critic, params, states, action, None).transpose(0, 1)
        return values if copies else values.min(1)[0]

    def _plain(self, name: str, prefix: tuple = ()) -> PlainParams | TensorDictBase:
        """The loss's parameters ``name`` (e.g. ``"target_qvalue_network_params"``)
        read by direct reference, without a TensorDict lookup per layer (that
        bookkeeping costs about as much as a small layer); kept while the loss holds
        the same ``TensorDictParams``. The tensors are the loss's own (gradients,
        in-place optimiser and target updates all apply to them)."""
        owner = getattr(self, name)
        if not isinstance(owner, TensorDictParams):
            return self._params(owner, prefix)
        cache = self.__dict__.setdefault("_plain_params", {})
        plain = cache.get(name)
        if plain is None or plain.root is not owner or plain.prefix != tuple(prefix or ()):
            plain = cache[name] = PlainParams(owner, tuple(prefix or ()))
        return plain

    def _total_q(self, critic: MLPPlan, params: TensorDictBase, tensordict: TensorDictBase,
                 action: Tensor, prefix: NestedKey | None, cached: Tensor | None = None) -> Tensor:
        """``Q̃_i + k_t·Φ`` at ``(s, action)`` for every critic copy: ``[C, *B]``
        (``cached``: the unscaled Φ there, if known)."""
        x, inputs = self._critic_inputs(critic, tensordict, action, prefix=prefix)
        q = critic(params, x.expand(self.num_qvalue_nets, *x.shape), copies=True)
        phi = self._potential_at(inputs, action.shape[:-1], cached)
        if phi is not None:
            q = q + phi
        return q.squeeze(-1)

    # -- losses -------------------------------------------------------------------
    def value_loss(self, tensordict: TensorDictBase) -> tuple[Tensor, dict]:
        plan = self.fused_plan()
        if plan is None or priority_weight(self, tensordict) is not None:
            if self.__dict__.get("bootstrap_proposal") is not None:
                raise ValueError("a bootstrap proposal needs the fused TD3 update, but this "
                                 "batch carries priority weights, which only TorchRL's code "
                                 "handles")
            return TD3Loss.value_loss(self, tensordict)
        actor, critic, prefix = plan
        keys = self.tensor_keys
        tensordict = tensordict.clone(False)
        act = tensordict.get(keys.action)
        noise = (torch.randn_like(act) * self.policy_noise).clamp(-self.noise_clip, self.noise_clip)
        target_q = self._plain("target_qvalue_network_params", prefix)
        with torch.no_grad():
            next_obs = tensordict.get(_join("next", actor.in_key))
            target_actor = self._plain("target_actor_network_params")
            next_action = (actor(target_actor, next_obs) + noise).clamp(self.min_action,
                                                                        self.max_action)
            x, inputs = self._critic_inputs(critic, tensordict, next_action, prefix="next")
            batch = tensordict.batch_size
            q_next = critic(target_q, x.expand(self.num_qvalue_nets, *x.shape), copies=True)
            phi = self._potential_at(inputs, batch, None)
            if phi is not None:
                q_next = q_next + phi
            next_value = q_next.squeeze(-1).min(0)[0]
            proposal = self.__dict__.get("bootstrap_proposal")
            if proposal is not None:  # IBRL: the better of π'(s')+ε and π_ref(s')
                # π_ref(s') and Φ there: stored with the batch's transitions, else computed
                stored = tensordict.get(NEXT_PROPOSAL_ACTION_KEY, None) is not None
                ref = tensordict if stored else self.bootstrap_cache(tensordict)
                next_value = torch.maximum(next_value, self._total_q(
                    critic, target_q, tensordict, ref.get(NEXT_PROPOSAL_ACTION_KEY), "next",
                    ref.get(NEXT_PROPOSAL_POTENTIAL_KEY, None)).min(0)[0])
        tensordict.set(("next", keys.state_action_value), next_value.unsqueeze(-1))
        x, inputs = self._critic_inputs(critic, tensordict, None)
        params = self._plain("qvalue_network_params", prefix)
        current = critic(params, x.expand(self.num_qvalue_nets, *x.shape), copies=True)
        phi = self._potential_at(inputs, tensordict.batch_size, self._cached_phi(tensordict))
        if phi is not None:
            current = current + phi
        current = current.squeeze(-1)
        target = self.value_estimator.value_estimate(tensordict).squeeze(-1)
        loss = distance_loss(current, target.expand_as(current),
                             loss_function=self.loss_function).sum(0)
        metadata = {"td_error": (current - target).pow(2), "next_state_value": next_value.detach(),
                    "pred_value": current.detach(), "target_value": target.detach()}
        return reduce_loss(self, loss, tensordict), metadata

    def actor_loss(self, tensordict: TensorDictBase) -> tuple[Tensor, dict]:
        plan = self.fused_plan()
        if plan is None or priority_weight(self, tensordict) is not None:
            return TD3Loss.actor_loss(self, tensordict)
        actor, critic, prefix = plan
        action = actor(self._plain("actor_network_params"), tensordict.get(actor.in_key))
        x, inputs = self._critic_inputs(critic, tensordict, action)
        params = self._plain("qvalue_network_params", prefix)  # detached by CopiesOf
        q = critic(CopiesOf(params, 0), x, copies=False)
        phi = self._potential_at(inputs, tensordict.batch_size, None)
        if phi is not None:
            q = q + phi
        q = q.squeeze(-1)
        loss = reduce_loss(self, -q, tensordict)
        # the other copies only feed the metadata: evaluated when it is read, on a
        # snapshot of their weights taken now (an optimiser step may come first)
        rest = CopiesOf(params, slice(1, None)).snapshot(critic.keys())
        others = self.num_qvalue_nets - 1
        x, q0 = x.detach(), q.detach()
        phi = None if phi is None else phi.detach()

        def all_copies() -> Tensor:
            with torch.no_grad():
                out = critic(rest, x.expand(others, *x.shape), copies=True)
                out = out if phi is None else out + phi
            return torch.cat([q0.unsqueeze(0), out.squeeze(-1)], 0)

        return loss, _LazyMetadata("state_action_value_actor", all_copies)

    # -- helpers -------------------------------------------------------------------
    @staticmethod
    def _params(params: TensorDictBase, prefix: tuple) -> TensorDictBase:
        return params.get(prefix) if prefix else params

    def _cached_phi(self, tensordict: TensorDictBase) -> Tensor | None:
        return None


class _LazyMetadata(Mapping):
    """``{key: value}`` whose value is computed at the first read (then kept)."""

    def __init__(self, key: str, compute: Callable[[], Tensor]) -> None:
        self._key, self._compute, self._value = key, compute, None

    def __getitem__(self, key: str) -> Tensor:
        if key != self._key:
            raise KeyError(key)
        if self._value is None:
            self._value = self._compute()
        return self._value

    def __iter__(self) -> Iterator[str]:
        return iter((self._key,))

    def __len__(self) -> int:
        return 1


def _join(root: NestedKey, key: NestedKey) -> tuple:
    root = (root,) if isinstance(root, str) else tuple(root)
    return root + ((key,) if isinstance(key, str) else tuple(key))


def fused_option(value: Any, base_loss_cls: type) -> bool:
    """Resolve the ``fused`` argument: ``None`` (auto) is on for TD3 and SAC."""
    from torchrl.objectives import SACLoss

    supported = issubclass(base_loss_cls, (TD3Loss, SACLoss))
    if value is None:
        return supported
    if value and not supported:
        raise ValueError(f"fused=True is implemented for TD3Loss and SACLoss, not "
                         f"{base_loss_cls.__name__}; pass fused=None or False")
    return bool(value)


class FusedTD3Loss(FusedTD3, TD3Loss):
    """TorchRL's :class:`~torchrl.objectives.TD3Loss` (no potential) with the fused
    update of :class:`FusedTD3`: same constructor (``fused=False`` runs TorchRL's
    own code), same losses, metadata, parameters, targets and ``forward``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> from rlshape.models import make_critic, make_td3_actor
        >>> spec = Bounded(-1.0, 1.0, shape=(2,))
        >>> actor, critic = make_td3_actor(3, spec, [32]), make_critic(3, 2, [32])
        >>> loss = FusedTD3Loss(actor_network=actor, qvalue_network=critic,
        ...                     action_spec=spec, loss_function="l2")
        >>> loss.make_value_estimator(gamma=0.95)
        >>> batch = TensorDict({"observation": torch.randn(8, 3), "action": torch.zeros(8, 2),
        ...     "next": {"observation": torch.randn(8, 3), "reward": -torch.ones(8, 1),
        ...              "done": torch.zeros(8, 1, dtype=torch.bool),
        ...              "terminated": torch.zeros(8, 1, dtype=torch.bool)}}, [8])
        >>> loss_q, _ = loss.value_loss(batch)
        >>> loss_q.shape
        torch.Size([])
    """

    def __new__(cls, *args: Any, **kwargs: Any):
        keys_as_properties_on_bases(cls)
        return super().__new__(cls)

    def __init__(self, *, fused: bool = True, **kwargs: Any) -> None:
        object.__setattr__(self, "fused", bool(fused))
        TD3Loss.__init__(self, **kwargs)


del FusedTD3Loss.forward  # the metaclass's re-wrap; TD3Loss.forward (with @dispatch) stays
