"""Every private TorchRL / tensordict name rlshape relies on, in one place.

rlshape builds on TorchRL's public API (``TD3Loss``, ``SACLoss``,
``MultiStepTransform``, ``Trainer``, ``TanhModule``, …) but needs a few of their
internals to go faster or to fix a bug; the rest of the package reaches them only
through the functions and classes here. :data:`PRIVATE_NAMES` lists them, and
``tests/test_torchrl_private.py`` fails, naming the attribute, when an installed
TorchRL no longer has one (the pin is ``torchrl<0.15``):

* losses: the priority weight and loss reduction of ``LossModule``, the cached
  vmapped critic calls of ``TD3Loss`` / ``SACLoss`` (:data:`VMAPPED_CRITIC_CALLS`)
  the two construction steps a subclass hooks into (``_make_vmap``,
  ``_set_in_keys``; see :class:`LossHooks`) and SAC's critic target
  (``_compute_target_v2``; see :class:`SACTargetHook`);
* target updates: the source and target names of TorchRL's ``TargetNetUpdater``
  (:func:`target_pairs`, for :class:`rlshape.optim.SoftUpdate`);
* modules: ``MLP``'s output reshape flag and ``TanhModule``'s bounds (the fused
  actor evaluates ``TanhModule``'s map itself: :func:`tanh_squash`);
* parameters: a ``TensorDictParams``' own parameter and buffer dicts;
* n-step: ``MultiStepTransform``'s window (:class:`MultiStepWindow`);
* trainer: the optimisation step counter (:func:`optim_count`).
"""
from __future__ import annotations

from typing import Any, Callable

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data.postprocs.postprocs import _multi_step_func
from torchrl.envs.transforms import MultiStepTransform
from torchrl.objectives import LossModule, SACLoss, TD3Loss

#: (owner, private name, what rlshape uses it for)
PRIVATE_NAMES: tuple[tuple[str, str, str], ...] = (
    ("LossModule", "_maybe_get_priority_weight", "fused TD3 hands prioritised batches to TD3Loss"),
    ("LossModule", "_reduce_loss", "fused TD3 reduces its losses as TD3Loss does"),
    ("TD3Loss, SACLoss", "_make_vmap", "shaped losses wrap the vmapped critic calls (LossHooks)"),
    ("TD3Loss, SACLoss", "_set_in_keys", "shaped losses drop the Φ cache from in_keys (LossHooks)"),
    ("TD3Loss", "_vmap_qvalue_network00", "Φ evaluated once outside the vmap"),
    ("SACLoss", "_vmap_qnetworkN0", "Φ outside the vmap; fused SAC critic calls"),
    ("SACLoss", "_vmap_qnetwork00", "the same, SAC v1"),
    ("SACLoss", "_version", "which of the two SAC calls exist (vmapped_critic_calls)"),
    ("SACLoss", "_compute_target_v2", "the critic target with a bootstrap proposal (SACTargetHook)"),
    ("MLP", "_reshape_out", "fused networks skip MLPs that reshape their output"),
    ("TanhModule", "non_trivial, clamp, <out_key>_low/_high", "fused deterministic actor"),
    ("TensorDictParams", "_parameters, _buffers", "PlainParams reads weights without lookups"),
    ("MultiStepTransform", "_inv_call, _validated, _validate, _append_tensordict",
     "TerminalAwareMultiStep"),
    ("torchrl.data.postprocs.postprocs", "_multi_step_func", "TerminalAwareMultiStep"),
    ("Trainer", "_optim_count", "checkpoints and ScaleScheduleHook(unit='optim_steps')"),
    ("TargetNetUpdater", "_target_names, _source_names", "rlshape.optim.SoftUpdate's leaf pairs"),
)

# -- losses ---------------------------------------------------------------------------

def priority_weight(loss: LossModule, tensordict: TensorDictBase) -> torch.Tensor | None:
    """The batch's prioritised-replay weights as the loss would apply them, or ``None``."""
    return loss._maybe_get_priority_weight(tensordict)


def reduce_loss(loss: LossModule, value: torch.Tensor, tensordict: TensorDictBase) -> torch.Tensor:
    """``value`` reduced by the loss's ``reduction`` (no priority weights)."""
    return loss._reduce_loss(value, tensordict=tensordict, weights=None)


#: (cached vmapped critic call of the base loss, whether its input carries the copy dim)
VMAPPED_CRITIC_CALLS: dict[type, tuple[tuple[str, bool], ...]] = {
    TD3Loss: (("_vmap_qvalue_network00", True),),
    SACLoss: (("_vmap_qnetworkN0", False), ("_vmap_qnetwork00", True)),  # 00: SAC v1
}


def vmapped_critic_calls(loss: LossModule) -> list[tuple[str, bool]]:
    """The base loss's vmapped critic calls (:data:`VMAPPED_CRITIC_CALLS`)."""
    for base, calls in VMAPPED_CRITIC_CALLS.items():
        if isinstance(loss, base):
            if base is SACLoss and sac_version(loss) != 1:
                calls = calls[:1]
            return list(calls)
    return []


def critic_call(loss: LossModule, name: str) -> Callable | None:
    """The loss's cached vmapped call ``name``, or ``None`` where it has none."""
    fn = loss.__dict__.get(name)
    return fn if callable(fn) else None


def replace_critic_call(loss: LossModule, name: str, fn: Callable) -> None:
    """Replace the cached vmapped call ``name`` (set outside ``nn.Module.__setattr__``,
    as TorchRL sets it)."""
    object.__setattr__(loss, name, fn)


class LossHooks:
    """Mixin for subclasses of a TorchRL loss: public-named hooks into two private
    construction steps. :meth:`after_make_vmap` runs whenever the base loss (re)builds
    its vmapped calls (in ``__init__`` and ``set_vmap_randomness``);
    :meth:`filter_in_keys` edits the in_keys the base loss computed."""

    def _make_vmap(self) -> None:
        super()._make_vmap()
        self.after_make_vmap()

    def after_make_vmap(self) -> None:
        """Called after the base loss built its vmapped calls."""

    def _set_in_keys(self) -> None:
        super()._set_in_keys()
        self._in_keys = list(self.filter_in_keys(list(self._in_keys)))

    def filter_in_keys(self, keys: list) -> list:
        """The loss's in_keys from the base loss's ``keys``."""
        return keys

    def refresh_in_keys(self) -> None:
        """Recompute the in_keys (e.g. after the critic's in_keys changed)."""
        self._set_in_keys()


class SACTargetHook:
    """Mixin for subclasses of TorchRL's ``SACLoss`` (v2): a public-named hook on the
    critic target. :meth:`adjust_target` gets the batch and the target SAC computed
    (``r + γ(1−term)·(min_i Q'_i(s', a') − α log π(a'|s'))``, eq 4.9, ``[*B]``) and
    returns the target the critic loss regresses on."""

    def _compute_target_v2(self, tensordict: TensorDictBase) -> torch.Tensor:
        return self.adjust_target(tensordict, super()._compute_target_v2(tensordict))

    def adjust_target(self, tensordict: TensorDictBase, target: torch.Tensor) -> torch.Tensor:
        """The critic target from SAC's own ``target`` (default: unchanged)."""
        return target


def sac_critic_call(loss: SACLoss) -> Callable:
    """SACLoss's cached call of the critic over its copies, ``(tensordict, params) ->
    {state_action_value: [C, *B, 1]}`` (as wrapped by rlshape: fused, Φ added)."""
    return critic_call(loss, "_vmap_qnetworkN0")


def sac_version(loss: SACLoss) -> int:
    """1 for SAC with a state-value network, 2 for SAC without (TorchRL's default)."""
    return int(getattr(loss, "_version", 2))


def keys_as_properties_on_bases(cls: type) -> None:
    """Turn the list ``in_keys``/``out_keys`` of ``cls``'s bases into properties.

    ``TensorDictModuleBase.__new__`` turns a class's list ``in_keys``/``out_keys``
    (e.g. ``TD3Loss.out_keys``) into properties, but only for the class being
    instantiated; a subclass of a TorchRL loss then fails in ``select_out_keys``.
    Call this from the subclass's ``__new__`` before ``super().__new__(cls)``.
    """
    for klass in cls.__mro__[1:]:
        if any(isinstance(klass.__dict__.get(k), (list, tuple)) for k in ("in_keys", "out_keys")):
            TensorDictModuleBase.__new__(klass)


# -- modules and parameters -------------------------------------------------------------

def mlp_reshapes_output(net: Any) -> bool:
    """Whether a TorchRL ``MLP`` reshapes its output (``out_features`` a shape)."""
    return bool(getattr(net, "_reshape_out", False))


def tanh_squash(module: Any, out_name: str, x: torch.Tensor) -> torch.Tensor:
    """``TanhModule``'s map of its input ``x`` (tanh, the optional clamp, then the
    affine map onto ``[low, high]``), its bounds read from ``module`` at each call
    (``.to()`` moves them); ``out_name`` is its out_key joined by ``_``."""
    x = x.tanh()
    if module.clamp:
        eps = torch.finfo(x.dtype).resolution
        x = x.clamp(-1 + eps, 1 - eps)
    if module.non_trivial:
        low, high = getattr(module, f"{out_name}_low"), getattr(module, f"{out_name}_high")
        x = low + (high - low) * (x + 1) / 2
    return x


def own_tensor_dicts(owner: Any) -> tuple[dict, dict]:
    """The ``(parameters, buffers)`` dicts an ``nn.Module`` or ``TensorDictParams``
    holds its own leaves in (read directly: in-place updates and replaced leaves show)."""
    return owner._parameters, owner._buffers


def target_pairs(updater: Any) -> list[tuple[str, str]]:
    """``(source, target)`` attribute names of the loss a TorchRL target updater
    (``SoftUpdate``) pairs, e.g. ``("qvalue_network_params", "target_qvalue_network_params")``."""
    return list(zip(updater._source_names, updater._target_names))


# -- n-step ---------------------------------------------------------------------------

class MultiStepWindow(MultiStepTransform):
    """TorchRL's ``MultiStepTransform`` with a public hook on its output:
    :meth:`finish_window` gets the n-step sums of the concatenated window (the last
    ``n_steps`` frames of the previous ``extend`` and this one) and returns what is
    stored. Its default is the parent's (drop the last ``n_steps`` frames)."""

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase | None:
        # MultiStepTransform._inv_call, with finish_window in place of its last line
        if not self._validated:
            self._validate()
        total_cat = self._append_tensordict(tensordict)
        if total_cat.shape[-1] <= self.n_steps:
            return None
        out = _multi_step_func(
            total_cat,
            done_key=self.done_key,
            done_keys=self.done_keys,
            reward_keys=self.reward_keys,
            mask_key=self.mask_key,
            n_steps=self.n_steps,
            gamma=self.gamma,
        )
        return self.finish_window(out, total_cat)

    def finish_window(self, out: TensorDictBase, window: TensorDictBase) -> TensorDictBase:
        """What is stored from the window's n-step sums ``out`` (``window``: its frames)."""
        return out[..., : -self.n_steps]


# -- trainer --------------------------------------------------------------------------

def optim_count(trainer: Any) -> int:
    """The number of optimisation steps a TorchRL ``Trainer`` has taken."""
    return int(trainer._optim_count)


__all__ = ["LossHooks", "MultiStepWindow", "PRIVATE_NAMES", "SACTargetHook",
           "VMAPPED_CRITIC_CALLS", "critic_call", "keys_as_properties_on_bases",
           "mlp_reshapes_output", "optim_count", "own_tensor_dicts", "priority_weight",
           "reduce_loss", "replace_critic_call", "sac_critic_call", "sac_version",
           "tanh_squash", "target_pairs", "vmapped_critic_calls"]
