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

So :class:`PotentialShapingLoss` hands TorchRL's loss a
:class:`~rlshape.objectives.shaped_critic.ShapedQValue` critic and otherwise leaves
the loss untouched: ``forward`` (with TorchRL's keyword-tensor interface and
``select_out_keys``), ``set_keys``, the value estimators, lists of critics, any
batch shape. Two pitfalls are handled here:

* ``LossModule.convert_to_functional(..., expand_dim=num_qvalue_nets)`` re-samples
  every ``nn.Parameter`` of the critic module. The potential therefore is *not* a
  submodule of the critic (nor of the loss): it is held by a reference that module
  copies and ``.to(...)`` do not follow. Its weights are never in
  ``loss.parameters()``, never in an optimizer, never target-averaged.
* Φ(s,a) of a stored transition never changes while Φ is frozen: if the batch
  carries it under ``cache_key`` (unscaled; see :func:`rlshape.data.add_potential`),
  the critic's current-value call reads it instead of re-evaluating the potential.
  The actor loss and SAC's next-state value always drop that key, so Φ is
  evaluated at the policy's actions.
"""
from __future__ import annotations

import warnings
from collections.abc import Mapping
from typing import Any

import torch
import torchrl
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.data import Composite
from torchrl.objectives import LossModule, SACLoss, TD3Loss

from rlshape.data.buffers import evaluate_potential
from rlshape._torchrl import (VMAPPED_CRITIC_CALLS, LossHooks, critic_call,
                              keys_as_properties_on_bases, replace_critic_call,
                              vmapped_critic_calls)
from rlshape.objectives.shaped_critic import (
    POTENTIAL_ACTION_KEY,
    PotentialOutsideVmap,
    ShapedQValue,
    _covered,
    _Shared,
    check_potential_output,
    composite_action_error,
    potential_name,
)
from rlshape.objectives.fused_sac import fuse_critic_calls
from rlshape.objectives.fused_td3 import FusedTD3, fused_option
from rlshape.objectives.sac_proposal import SACProposal
from rlshape.models.plans import tensordict_of
from rlshape.potentials.base import PotentialBase
from rlshape.schedules import Schedule, make_schedule


class PotentialShapingLoss(LossHooks, LossModule):
    """TorchRL's TD3 or SAC loss on the MDP shaped by a frozen potential (§4.3).

    ``PotentialShapingLoss(TD3Loss, actor_network=..., qvalue_network=...,
    potential=..., **base_kwargs)`` returns an instance of a subclass of both this
    class and ``base_loss_cls`` (``ShapedTD3Loss`` / ``ShapedSACLoss``), built with
    each critic replaced by :class:`ShapedQValue` (``Q̃ + k_t·Φ``, eq 3.20).
    Everything else — target networks, ``make_value_estimator`` (TD(0), TD(1),
    TD(λ)), ``forward`` and its ``loss_*`` keys, keyword-tensor calls
    (``loss(observation=..., action=..., next_reward=..., ...)``) and
    ``select_out_keys``, ``set_keys``, the per-part methods (``actor_loss``,
    ``value_loss``, ``qvalue_v2_loss``, …), :class:`~torchrl.objectives.SoftUpdate`
    — is the base loss's, unchanged. With Φ ≡ 0 every output and gradient equals
    the stock loss's (``tests/test_torchrl_parity.py``).

    Which batch entries Φ reads: the potential's in_keys (``["observation",
    "action"]`` for rlshape's potentials) are read under their own names, except
    ``"action"``, which follows the loss's ``tensor_keys.action`` (so
    ``loss.set_keys(action="act")`` moves Φ's action too, and a SAC actor with a
    single-leaf composite action makes Φ read that leaf). Map any of them with
    ``potential_keys``, e.g. ``potential_keys={"observation": "obs"}`` for a critic
    and actor that read ``"obs"``; an explicit entry wins over ``set_keys``. The
    critic need not read the action itself: Φ's inputs are added to the critic's
    in_keys. Each non-action key must be read by the critic or the actor (the loss
    has no other entries at s'), else the constructor raises ``ValueError``.

    Args:
        base_loss_cls: ``TD3Loss`` or ``SACLoss`` (or a subclass with the same
            actor/qvalue keyword arguments).

    Keyword Args:
        actor_network: the policy, as for the base loss.
        qvalue_network: the shaped critic Q̃ (it learns Q̃ = Q* − Φ, eq 3.20), or a
            list of ``num_qvalue_nets`` critics with the same structure (SAC, TD3).
        potential: a frozen TensorDictModule whose single out_key holds Φ of shape
            ``[*batch, 1]`` (e.g. a fitted :class:`~rlshape.potentials.FlowPotential`).
            It is not registered as a submodule: move it to the loss's device
            yourself. Its output shape is checked at construction when the
            potential declares ``observation_dim`` and ``action_dim`` (rlshape's
            potentials do) or ``example_data`` is given, else at its first
            evaluation; a wrong shape raises ``ValueError``.
        scale: multiplier ``k_t`` on the potential's output: a number, a
            :class:`~rlshape.schedules.Schedule` (read at every call with the step
            given to :meth:`set_step`), or ``None`` for 1.
        cache_key: key under which stored transitions may carry the unscaled
            Φ(s,a) at the root (default ``"potential"``, the potential's own
            out_key); it is never an input key of the loss.
        potential_keys: ``{potential in_key: batch key}`` (see above).
        example_data: optional batch of the loss's input data (e.g. a replay
            sample) on which Φ is evaluated at construction to check its shape.
        fused: TD3: compute ``value_loss`` / ``actor_loss`` as batched tensor code
            (:class:`~rlshape.objectives.fused_td3.FusedTD3`); SAC: run the critic
            copies as one batched computation in place of TorchRL's vmap
            (:class:`~rlshape.objectives.fused_sac.FusedCriticCall`). Same losses and
            gradients to float rounding. ``None`` (default): on; ``False``: TorchRL's code.
        **base_kwargs: passed unchanged to ``base_loss_cls`` (``action_spec``,
            ``policy_noise``, ``loss_function``, ``num_qvalue_nets``, …).

    Examples:
        TD3 on Reach-2D shaped by a (tiny) flow potential, with k_t decaying
        linearly from 1 to 0 over 100 steps (§4.4.5):

        >>> from torchrl.data import Bounded
        >>> from torchrl.objectives import SoftUpdate, TD3Loss
        >>> from rlshape.envs import expert_demos
        >>> from rlshape.models import make_critic, make_td3_actor
        >>> from rlshape.potentials import FlowPotential
        >>> from rlshape.schedules import LinearDecaySchedule
        >>> demos = expert_demos("reach2d", 4)
        >>> phi = FlowPotential(2, 2, num_transforms=1, hidden_features=[16])
        >>> _ = phi.fit(demos, epochs=2, progress=False)
        >>> spec = Bounded(-1.0, 1.0, shape=(2,))
        >>> loss = PotentialShapingLoss(
        ...     TD3Loss, actor_network=make_td3_actor(2, spec, [32]),
        ...     qvalue_network=make_critic(2, 2, [32]), potential=phi,
        ...     scale=LinearDecaySchedule(1.0, start=0, window=100), action_spec=spec)
        >>> type(loss).__name__, isinstance(loss, TD3Loss)
        ('ShapedTD3Loss', True)
        >>> loss.make_value_estimator(gamma=0.95)
        >>> updater = SoftUpdate(loss, tau=0.005)
        >>> out = loss(demos[:16])  # the demos are transitions: they carry ("next", ...)
        >>> sorted(k for k in out.keys() if k.startswith("loss_"))
        ['loss_actor', 'loss_qvalue']
        >>> loss.set_step(50)
        >>> loss.scale
        0.5
        >>> loss.potential is phi  # frozen, and not among the loss's parameters
        True
        >>> any(p is q for p in phi.parameters() for q in loss.parameters())
        False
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
        keys_as_properties_on_bases(cls)
        return super().__new__(cls)

    def __init__(
        self,
        base_loss_cls: type[LossModule],
        *,
        actor_network: TensorDictModuleBase,
        qvalue_network: TensorDictModuleBase | list[TensorDictModuleBase],
        potential: TensorDictModuleBase,
        scale: float | Schedule | None = None,
        cache_key: NestedKey = "potential",
        potential_keys: Mapping[NestedKey, NestedKey] | None = None,
        example_data: TensorDictBase | None = None,
        fused: bool | None = None,
        **base_kwargs: Any,
    ) -> None:
        if len(potential.out_keys) != 1:
            raise ValueError(f"the potential {potential_name(potential)} must have one "
                             f"out_key (Φ), got {potential.out_keys}")
        unknown = set(potential_keys or {}) - set(potential.in_keys)
        if unknown:
            raise ValueError(f"potential_keys maps {sorted(map(str, unknown))}, which are not "
                             f"in_keys of the potential ({potential.in_keys})")
        if any(p.requires_grad for p in potential.parameters()):
            warnings.warn(
                "the potential has trainable parameters; PotentialShapingLoss freezes it "
                "(requires_grad=False, eval mode): Φ must stay fixed during RL (§4.3)",
                UserWarning, stacklevel=3,
            )
        potential.requires_grad_(False).eval()
        shared = _Shared(potential, make_schedule(scale))
        many = isinstance(qvalue_network, (list, tuple))
        shaped = [ShapedQValue(q, shared, cache_key, potential_keys)
                  for q in (qvalue_network if many else [qvalue_network])]
        # set before the base __init__, which builds the vmapped calls (after_make_vmap)
        object.__setattr__(self, "_shared", shared)
        object.__setattr__(self, "cache_key", shaped[0].cache_key)
        object.__setattr__(self, "fused", fused_option(fused, base_loss_cls))
        base_loss_cls.__init__(self, actor_network=actor_network,
                               qvalue_network=shaped if many else shaped[0], **base_kwargs)
        for q in shaped:  # Φ's action follows set_keys from now on
            q.loss_keys = self.tensor_keys
        self.refresh_in_keys()
        _check_potential_inputs(self.qvalue_network, actor_network,
                                base_kwargs.get("action_spec") or getattr(actor_network, "spec", None))
        _probe_potential(self.qvalue_network, example_data)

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

    @property
    def step(self) -> int:
        """The step last given to :meth:`set_step` (0 before the first call)."""
        return self._shared.step

    # -- keys ---------------------------------------------------------------------
    def filter_in_keys(self, keys: list) -> list:
        """The base loss's in_keys (they include Φ's inputs), less ``cache_key``:
        the cache is optional, and keyword-tensor calls never carry it."""
        return [k for k in keys if k != self.cache_key]

    # -- Φ once for all critic copies -----------------------------------------------
    def after_make_vmap(self) -> None:
        """Wrap each vmapped critic call of the base loss so Φ, which has no
        per-copy parameters, is evaluated once outside the vmap
        (:class:`PotentialOutsideVmap`). These are private TorchRL attributes
        (:data:`~rlshape._torchrl.VMAPPED_CRITIC_CALLS`); if one is missing, Φ is
        evaluated inside the vmap (same values, slower) and a RuntimeWarning says so —
        ``tests/test_torchrl_parity.py`` fails on it."""
        if isinstance(self, SACLoss) and self.__dict__.get("fused"):  # one baddbmm per layer
            fuse_critic_calls(self, self.qvalue_network.critic, ("critic",), self._shared,
                              self.cache_key)
        calls = vmapped_critic_calls(self)
        missing = [name for name, _ in calls if critic_call(self, name) is None]
        if missing:
            warnings.warn(
                f"torchrl {torchrl.__version__}: {type(self).__mro__[2].__name__} has no "
                f"{missing}; PotentialShapingLoss evaluates Φ inside the vmap over the "
                "critic copies (same values, slower)", RuntimeWarning, stacklevel=2,
            )
        for name, batched_input in calls:
            fn = critic_call(self, name)
            if fn is not None and not isinstance(fn, PotentialOutsideVmap):
                replace_critic_call(self, name, PotentialOutsideVmap(
                    fn, self.qvalue_network, batched_input))

    # -- losses -----------------------------------------------------------------
    def actor_loss(self, tensordict: TensorDictBase):
        """The base actor loss on ``Q̃ + k_t·Φ`` (eq 4.7 / 4.11): Φ at π's action."""
        return super().actor_loss(_drop(tensordict, self.cache_key))


# TorchRL's loss metaclass gives every subclass a ``forward``, which would hide the base
# loss's ``@dispatch``-decorated one; deleted, ShapedTD3Loss.forward is TD3Loss.forward.
del PotentialShapingLoss.forward


def _drop(tensordict: TensorDictBase, key: NestedKey) -> TensorDictBase:
    return tensordict.exclude(key) if tensordict.get(key, None) is not None else tensordict


def _check_potential_inputs(qvalue: ShapedQValue, actor: TensorDictModuleBase,
                            action_spec: Any) -> None:
    """Every non-action input of Φ must be an entry the loss has at s and s', and a
    composite action Φ follows must have one leaf (else ``potential_keys`` maps it)."""
    potential = qvalue._shared.potential
    readable = [*qvalue.critic.in_keys, *actor.in_keys]
    action = qvalue.action_key  # raises for SAC's list of composite-action leaves
    if POTENTIAL_ACTION_KEY in potential.in_keys and POTENTIAL_ACTION_KEY not in qvalue.potential_keys:
        spec = _spec_at(action_spec, action)
        if isinstance(spec, Composite) and len(list(spec.keys(True, True))) != 1:
            raise ValueError(composite_action_error(potential, action, list(spec.keys(True, True))))
    for key, source in qvalue.potential_sources():
        if source == action or _covered(source, readable):
            continue
        hint = [k for k in qvalue.critic.in_keys if k in actor.in_keys] or [
            k for k in qvalue.critic.in_keys if k != action]
        hint = hint[0] if len(hint) == 1 else "<batch key>"
        raise ValueError(
            f"the potential {potential_name(potential)} reads {key!r} from the batch key "
            f"{source!r}, which neither the critic (in_keys {qvalue.critic.in_keys}) nor "
            f"the actor (in_keys {actor.in_keys}) reads, so the loss has no such entry at "
            f"s'; map it: PotentialShapingLoss(..., potential_keys={{{key!r}: {hint!r}}})"
        )


def _spec_at(spec: Any, key: NestedKey) -> Any:
    if not isinstance(spec, Composite):
        return None
    try:
        return spec[key]
    except KeyError:
        return None


def _probe_potential(qvalue: ShapedQValue, example_data: TensorDictBase | None) -> None:
    """Evaluate Φ once at construction, when inputs are known, to check its shape."""
    potential = qvalue._shared.potential
    if example_data is not None:
        inputs = qvalue.potential_input(example_data)
    else:
        dims = (getattr(potential, "observation_dim", None), getattr(potential, "action_dim", None))
        if list(potential.in_keys) != ["observation", POTENTIAL_ACTION_KEY] or not all(
            isinstance(d, int) for d in dims
        ):
            return  # checked at the first evaluation instead
        ref = next(iter([*potential.parameters(), *potential.buffers()]), torch.empty(0))
        batch = (2, 3)  # a 2-D batch: Φ must keep every batch dim
        inputs = TensorDict({k: torch.zeros(*batch, d, dtype=ref.dtype, device=ref.device)
                             for k, d in zip(potential.in_keys, dims)}, batch)
    flags = {m: m.__dict__["_warned_unfitted"] for m in potential.modules()
             if "_warned_unfitted" in m.__dict__}
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # e.g. "evaluated before .fit": not the user's call
        phi = potential(inputs).get(potential.out_keys[0])
    for module, flag in flags.items():
        module.__dict__["_warned_unfitted"] = flag
    check_potential_output(potential, phi, inputs.batch_size)


def _shaped_class(base_loss_cls: type[LossModule]) -> type:
    if base_loss_cls is TD3Loss:
        return ShapedTD3Loss
    if base_loss_cls is SACLoss:
        return ShapedSACLoss
    return type(f"Shaped{base_loss_cls.__name__}", (PotentialShapingLoss, base_loss_cls), {})


class ShapedTD3Loss(PotentialShapingLoss, FusedTD3, TD3Loss):
    """TD3 + shaping (eq 4.5–4.7); build it through :class:`PotentialShapingLoss`.

    With ``fused`` on (the default) the losses run as :class:`FusedTD3` code on
    ``Q̃_i + k_t·Φ``: Φ once per critic call (read from ``cache_key`` for the
    current pairs when the batch carries it), never inside the critic copies."""

    def __init__(self, base_loss_cls: type[LossModule] = TD3Loss, **kwargs: Any) -> None:
        PotentialShapingLoss.__init__(self, base_loss_cls, **kwargs)

    def _critic_module(self) -> tuple[TensorDictModuleBase, tuple]:
        return self.qvalue_network.critic, ("critic",)

    def _input_keys(self) -> list:
        return list(self.qvalue_network.in_keys[:-1]) if (
            self.qvalue_network.in_keys[-1] == self.cache_key) else list(self.qvalue_network.in_keys)

    def _cached_phi(self, tensordict: TensorDictBase) -> torch.Tensor | None:
        return tensordict.get(self.cache_key, None)

    def _potential_at(self, inputs: dict, batch: torch.Size,
                      cached: torch.Tensor | None, scaled: bool = True) -> torch.Tensor:
        qvalue = self.qvalue_network
        if cached is not None:
            phi = check_potential_output(qvalue._shared.potential, cached, batch,
                                         f"cached under {self.cache_key!r}: got")
        elif isinstance(potential := qvalue._shared.potential, PotentialBase) and (
            type(potential).forward is PotentialBase.forward
        ):  # rlshape's potentials: Φ(s, a) straight from the tensors, no TensorDict
            sources = dict(qvalue.potential_sources())
            phi = check_potential_output(potential, potential.potential(
                inputs[sources["observation"]], inputs[sources[POTENTIAL_ACTION_KEY]]), batch)
        else:
            phi = qvalue.evaluate_potential(tensordict_of(inputs, list(batch)))
        return self._shared.scale * phi if scaled else phi


class ShapedSACLoss(SACProposal, PotentialShapingLoss, SACLoss):
    """SAC + shaping (eq 4.8–4.11), with :class:`~rlshape.objectives.SACProposal`;
    build it through :class:`PotentialShapingLoss`."""

    def __init__(self, base_loss_cls: type[LossModule] = SACLoss, **kwargs: Any) -> None:
        PotentialShapingLoss.__init__(self, base_loss_cls, **kwargs)

    def qvalue_v2_loss(self, tensordict: TensorDictBase):
        """The base critic loss (eq 4.8–4.10); a cached Φ is never read at s'."""
        return super().qvalue_v2_loss(_drop(tensordict, ("next", self.cache_key)))


__all__ = ["PotentialShapingLoss", "ShapedQValue", "ShapedTD3Loss", "ShapedSACLoss",
           "evaluate_potential", "VMAPPED_CRITIC_CALLS", "vmapped_critic_calls"]
