"""Potential-based reward shaping for TorchRL's TD3 and SAC losses (thesis §4.3).

With a frozen potential Φ, the shaped critic Q̃ satisfies Q* = Q̃* + Φ (eq 3.20),
and the shaped losses are exactly the stock losses applied to the *total* critic
``Q_total = Q̃ + k_t·Φ``, because ``min_i (Q̃_i + Φ) = min_i Q̃_i + Φ``:

* TD3 critic (eq 4.5–4.6): ``(Q̃(s,a) + Φ(s,a) − [r + γ(1−term)(min_i Q̃'_i(s',a') +
  Φ(s',a'))])²  =  (Q̃(s,a) − ỹ)²`` with ``ỹ = r − Φ(s,a) + γ(1−term)(min Q̃' + Φ)(s',a')``
  and ``a'`` the smoothed target action the base loss draws itself;
* TD3 actor (eq 4.7): ``−(Q̃(s,π(s)) + Φ(s,π(s)))``;
* SAC critic (eq 4.8–4.10) and actor (eq 4.11): the same with ``a' ~ π(·|s')`` and
  the entropy term, which TorchRL enters as ``−α log π`` (standard SAC).

So :class:`PotentialShapingLoss` hands TorchRL's loss a :class:`ShapedQValue`
critic and otherwise leaves the loss untouched. Two pitfalls are handled here:

* ``LossModule.convert_to_functional(..., expand_dim=num_qvalue_nets)`` re-samples
  every ``nn.Parameter`` of the critic module. The potential therefore is *not* a
  submodule of the critic (nor of the loss): it is held by a :class:`_Shared`
  reference that module copies and ``.to(...)`` do not follow. Its weights are
  never in ``loss.parameters()``, never in an optimizer, never target-averaged.
* Φ(s,a) of a stored transition never changes while Φ is frozen: if the batch
  carries it under ``cache_key`` (unscaled; see :func:`rlshape.data.add_potential`),
  the critic's current-value call reads it instead of re-evaluating the potential.
  The actor loss always drops that key so Φ is evaluated at the policy's action.
"""
from __future__ import annotations

import warnings
from typing import Any

from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.objectives import LossModule, SACLoss, TD3Loss

from rlshape.data.buffers import evaluate_potential
from rlshape.schedules import Schedule, make_schedule


class _Shared:
    """A reference that ``copy.deepcopy`` and ``nn.Module`` traversal do not follow."""

    def __init__(self, potential: TensorDictModuleBase, schedule: Schedule) -> None:
        self.potential = potential
        self.schedule = schedule
        self.step = 0

    def __deepcopy__(self, memo: dict) -> "_Shared":
        return self

    @property
    def scale(self) -> float:
        return self.schedule(self.step)


class ShapedQValue(TensorDictModuleBase):
    """The total critic ``Q̃(s,a) + k_t·Φ(s,a)`` (eq 3.20) handed to TorchRL's losses.

    Keys: in_keys are the critic's plus ``cache_key`` (optional: read when the batch
    carries the cached unscaled Φ(s,a)); out_key is the critic's
    (``"state_action_value"``), which holds the *total* value.

    Args:
        critic: the Q̃ network (a TensorDictModule); its parameters are the only
            parameters of this module.
        shared: the frozen potential and its scale schedule.
        cache_key: key of the cached Φ(s,a) in stored transitions.
    """

    def __init__(self, critic: TensorDictModuleBase, shared: _Shared, cache_key: str) -> None:
        super().__init__()
        self.critic = critic
        self._shared = shared
        self.cache_key = cache_key
        self.in_keys = [*critic.in_keys, cache_key]
        self.out_keys = list(critic.out_keys)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        phi = tensordict.get(self.cache_key, None)
        if phi is None:
            phi = evaluate_potential(self._shared.potential, tensordict)
        tensordict = self.critic(tensordict.exclude(self.cache_key))
        key = self.out_keys[0]
        return tensordict.set(key, tensordict.get(key) + self._shared.scale * phi)


class PotentialShapingLoss(LossModule):
    """TorchRL's TD3 or SAC loss on the MDP shaped by a frozen potential (§4.3).

    ``PotentialShapingLoss(TD3Loss, actor_network=..., qvalue_network=...,
    potential=..., **base_kwargs)`` returns an instance of a subclass of both this
    class and ``base_loss_cls`` (``ShapedTD3Loss`` / ``ShapedSACLoss``), built with
    ``qvalue_network`` replaced by :class:`ShapedQValue`. Everything else — target
    networks, ``make_value_estimator``, ``forward`` and its ``loss_*`` keys, the
    per-part methods (``actor_loss``, ``value_loss``, ``qvalue_v2_loss``, …),
    :class:`~torchrl.objectives.SoftUpdate` — is the base loss's, unchanged.

    Args:
        base_loss_cls: ``TD3Loss`` or ``SACLoss`` (or a subclass with the same
            actor/qvalue keyword arguments).

    Keyword Args:
        actor_network: the policy, as for the base loss.
        qvalue_network: the shaped critic Q̃ (it learns Q̃ = Q* − Φ, eq 3.20).
        potential: a frozen TensorDictModule with in_keys ``["observation",
            "action"]`` and out_key ``"potential"`` (e.g. a fitted
            :class:`~rlshape.potentials.FlowPotential`). It is not registered as a
            submodule: move it to the loss's device yourself.
        scale: multiplier ``k_t`` on the potential's output: a number, a
            :class:`~rlshape.schedules.Schedule` (read at every call with the step
            given to :meth:`set_step`), or ``None`` for 1.
        cache_key: key under which stored transitions may carry the unscaled
            Φ(s,a) (default ``"potential"``, the potential's own out_key).
        **base_kwargs: passed unchanged to ``base_loss_cls`` (``action_spec``,
            ``policy_noise``, ``loss_function``, ``num_qvalue_nets``, …).
    """

    def __new__(cls, base_loss_cls: type[LossModule] | None = None, *args: Any, **kwargs: Any):
        if cls is PotentialShapingLoss:
            if base_loss_cls is None or not (
                isinstance(base_loss_cls, type) and issubclass(base_loss_cls, LossModule)
            ):
                raise TypeError(
                    "PotentialShapingLoss needs a TorchRL loss class as first argument "
                    f"(TD3Loss or SACLoss), got {base_loss_cls!r}"
                )
            cls = _shaped_class(base_loss_cls)
        return super().__new__(cls)

    def __init__(
        self,
        base_loss_cls: type[LossModule],
        *,
        actor_network: TensorDictModuleBase,
        qvalue_network: TensorDictModuleBase,
        potential: TensorDictModuleBase,
        scale: float | Schedule | None = None,
        cache_key: str = "potential",
        **base_kwargs: Any,
    ) -> None:
        if isinstance(qvalue_network, (list, tuple)):
            raise TypeError("PotentialShapingLoss takes one qvalue_network (copies are "
                            "made by the base loss through num_qvalue_nets)")
        if not set(potential.in_keys) <= set(qvalue_network.in_keys):
            raise ValueError(
                f"the potential reads {potential.in_keys}, which the critic's inputs "
                f"{qvalue_network.in_keys} do not provide"
            )
        if any(p.requires_grad for p in potential.parameters()):
            warnings.warn(
                "the potential has trainable parameters; PotentialShapingLoss freezes it "
                "(requires_grad=False, eval mode): Φ must stay fixed during RL (§4.3)",
                UserWarning, stacklevel=3,
            )
        potential.requires_grad_(False).eval()
        shared = _Shared(potential, make_schedule(scale))
        shaped = ShapedQValue(qvalue_network, shared, cache_key)
        # set before the base __init__, which calls our _make_vmap
        object.__setattr__(self, "_shared", shared)
        object.__setattr__(self, "cache_key", cache_key)
        base_loss_cls.__init__(
            self, actor_network=actor_network, qvalue_network=shaped, **base_kwargs
        )

    # -- potential and its scale -------------------------------------------------
    @property
    def potential(self) -> TensorDictModuleBase:
        """The frozen potential Φ (not a submodule; not in ``parameters()``)."""
        return self._shared.potential

    @property
    def scale(self) -> float:
        """The current multiplier ``k_t`` on the potential."""
        return self._shared.scale

    def set_step(self, step: int) -> None:
        """Tell the loss the current step ``t`` at which ``scale(t)`` is read."""
        self._shared.step = int(step)

    # -- Φ once for all critic copies -----------------------------------------------
    def _make_vmap(self) -> None:
        """The base loss vmaps the critic over its ``num_qvalue_nets`` copies; Φ has
        no per-copy parameters, so each vmapped critic call is wrapped to evaluate
        Φ once, outside the vmap, and hand it in under ``cache_key``. (If a future
        TorchRL renames these private attributes, nothing is wrapped and
        :class:`ShapedQValue` evaluates Φ inside the vmap: slower, same values.)"""
        super()._make_vmap()
        for name, batched_input in _VMAPPED_CRITIC_CALLS:
            fn = self.__dict__.get(name)
            if fn is not None and not isinstance(fn, _PotentialOutsideVmap):
                object.__setattr__(self, name, _PotentialOutsideVmap(
                    fn, self._shared, self.cache_key, batched_input))

    # -- losses -----------------------------------------------------------------
    # TorchRL's loss metaclass sets ``forward`` on every subclass, which would hide
    # the base loss's ``forward`` behind ``LossModule.forward``: delegate explicitly.
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """The base loss's ``forward`` (same ``loss_*`` keys) on the shaped critic."""
        return super().forward(tensordict)

    def actor_loss(self, tensordict: TensorDictBase):
        """The base actor loss on ``Q̃ + k_t·Φ`` (eq 4.7 / 4.11)."""
        return super().actor_loss(tensordict.exclude(self.cache_key))


# (attribute, whether its TensorDict input carries the critic-copy dimension)
_VMAPPED_CRITIC_CALLS = (
    ("_vmap_qvalue_network00", True),  # TD3Loss
    ("_vmap_qnetworkN0", False),  # SACLoss
    ("_vmap_qnetwork00", True),  # SACLoss (v1)
)


class _PotentialOutsideVmap:
    """A base loss's vmapped critic call with Φ evaluated once for all copies."""

    def __init__(self, fn, shared: _Shared, cache_key: str, batched_input: bool) -> None:
        self.fn, self.shared, self.cache_key = fn, shared, cache_key
        self.batched_input = batched_input

    def __call__(self, tensordict: TensorDictBase, params: TensorDictBase) -> TensorDictBase:
        if self.cache_key not in tensordict.keys():
            tensordict = tensordict.clone(False)
            potential = self.shared.potential
            if self.batched_input and _copies_are_views(tensordict, potential.in_keys):
                # TD3 expands one batch over the copies: evaluate the first only.
                phi = evaluate_potential(potential, tensordict[0])
                phi = phi.expand(tensordict.shape[0], *phi.shape)
            else:
                phi = evaluate_potential(potential, tensordict)
            tensordict.set(self.cache_key, phi)
        return self.fn(tensordict, params)


def _copies_are_views(tensordict: TensorDictBase, keys: list) -> bool:
    """True when every input is expanded (stride 0) along the copy dimension."""
    return all(
        tensordict.get(k).ndim > 0 and tensordict.get(k).stride(0) == 0 for k in keys
    )


def _shaped_class(base_loss_cls: type[LossModule]) -> type:
    if base_loss_cls is TD3Loss:
        return ShapedTD3Loss
    if base_loss_cls is SACLoss:
        return ShapedSACLoss
    return type(f"Shaped{base_loss_cls.__name__}", (PotentialShapingLoss, base_loss_cls), {})


class ShapedTD3Loss(PotentialShapingLoss, TD3Loss):
    """TD3 + shaping (eq 4.5–4.7); build it through :class:`PotentialShapingLoss`."""

    def __init__(self, base_loss_cls: type[LossModule] = TD3Loss, **kwargs: Any) -> None:
        PotentialShapingLoss.__init__(self, base_loss_cls, **kwargs)


class ShapedSACLoss(PotentialShapingLoss, SACLoss):
    """SAC + shaping (eq 4.8–4.11); build it through :class:`PotentialShapingLoss`."""

    def __init__(self, base_loss_cls: type[LossModule] = SACLoss, **kwargs: Any) -> None:
        PotentialShapingLoss.__init__(self, base_loss_cls, **kwargs)


__all__ = ["PotentialShapingLoss", "ShapedQValue", "ShapedTD3Loss", "ShapedSACLoss",
           "evaluate_potential"]
