"""Fused evaluation of frozen potentials: K members as one batched computation.

During RL the potential is frozen and evaluated at every update, at (s', a') for
the critic target and with its input gradient at (s, π(s)) for the actor (eq 4.5,
4.7). Evaluated member by member through zuko's lazy distribution objects, an
ensemble of K MAFs costs K × (number of transforms) × (number of layers) small
matmuls plus the Python overhead of building a flow per call. :class:`FusedPotential`
evaluates the same function with the members' weights stacked ``[K, in, out]``
(masks applied once), one ``baddbmm`` per layer for all members.

What is stacked and how it is evaluated belongs to each potential kind: a class
that defines ``stack_frozen(members, compute_dtype)`` (the stacked tensors) and
``stacked_raw(form, x, mlp)`` (Φ/k of the normalised inputs ``[K, N, D]``) can be
fused — :class:`~rlshape.potentials.FlowPotential` (eq 4.1) and
:class:`~rlshape.potentials.GANPotential` (eq 4.2) do. This module holds what is
common: the stacked input normalisation, the probe, the matmul dtype and the cache.

It is built only for members of one class that defines ``stack_frozen`` itself (a
subclass that changes Φ without redefining it is not fused), with one configuration
and frozen parameters, and only after a probe shows it matches the members' own
evaluation (else ``build`` returns ``None`` and the members are evaluated one by
one, as before). **Why a cache:** the stacked tensors are copies, and building them
costs more than evaluating Φ on the acting policy's few rows, so they are kept and
rebuilt whenever a member's parameters or buffers change (``load_state_dict``,
re-fitting, an in-place edit), detected through the tensors' version counters.

``compute_dtype`` (opt-in, e.g. ``torch.bfloat16``): the stacked weights are kept in
that dtype and every matmul runs in it, while the normalisation, the affine maps,
log p and the output stay in the members' dtype (mixed precision, as for a frozen
reward model). On CPUs with AMX (Sapphire Rapids and later) or on GPUs with bf16
tensor cores the matmuls run several times faster; Φ then differs from the fp32
evaluation by about 1e-2 (relative), but it is still one fixed function of (s, a),
so eq 3.20's policy invariance holds for it exactly. The probe allows that error.
"""
from __future__ import annotations

import warnings
from typing import Sequence

import torch
from torch import nn, Tensor

from .inputs import _check_sizes
from .stacked import run_frozen_layers, same_config

__all__ = ["FusedPotential", "fused_raw"]


class FusedPotential:
    """The unscaled potentials of K frozen members, ``[K, N, 1]``, in one pass.

    Use :meth:`build`; call with ``observation [N, obs_dim]`` and ``action
    [N, act_dim]`` (already in the members' dtype and device).
    """

    def __init__(self, members: Sequence[nn.Module],
                 compute_dtype: torch.dtype | None = None) -> None:
        self.members = list(members)
        self.compute_dtype = compute_dtype
        # the members' submodules, listed once: walking ``parameters()`` on every call
        # cost more than the evaluation itself at the acting batch sizes (one state)
        self._modules = [mod for m in self.members for mod in m.modules()]
        self._key: tuple | None = None
        self._refresh()

    # ------------------------------------------------------------------ building
    @classmethod
    def build(cls, members: Sequence[nn.Module],
              compute_dtype: torch.dtype | None = None) -> "FusedPotential | None":
        """A fused evaluator of ``members`` (matmuls in ``compute_dtype`` when given),
        or ``None`` where it does not apply."""
        members = list(members)
        if not members or not same_config(members):
            return None
        # the class's own stack_frozen, not an inherited one: a subclass may change Φ
        if "stack_frozen" not in type(members[0]).__dict__ or any(
                p.requires_grad for m in members for p in m.parameters()):
            return None
        try:
            fused = cls(members, compute_dtype)
        except (TypeError, ValueError, AttributeError, RuntimeError):
            return None
        return fused if fused._probe() else None

    def _state(self) -> tuple[tuple, bool]:
        """``(version key, trainable)`` in one pass over every parameter and buffer of
        the members, read from the submodules' own dicts (a replaced or updated
        tensor changes the key); ``trainable``: a parameter requires grad (then the
        members must not be fused). One pass, because at the acting policy's one
        state per call this check costs as much as a layer."""
        key, trainable = [], False
        for mod in self._modules:
            for t in mod._parameters.values():
                if t is not None:
                    key.append((id(t), t._version))
                    trainable = trainable or t.requires_grad
            for t in mod._buffers.values():
                if t is not None:
                    key.append((id(t), t._version))
        return tuple(key), trainable

    def ready(self) -> bool:
        """``False`` while a member is trainable; else rebuild the stacked copies if a
        member's tensors changed since they were made, and ``True``."""
        key, trainable = self._state()
        if trainable:
            return False
        if key != self._key:
            self._refresh()
        return True

    @torch.no_grad()
    def _refresh(self) -> None:
        ms = self.members
        n = [m.normalizer for m in ms]
        self.clip = n[0].clip
        # (s, a) normalised in one step: x ← clamp((x − loc) · (1/scale)), [K, 1, D]
        self.loc = torch.stack([torch.cat([x.obs_loc, x.act_loc], -1) for x in n]).unsqueeze(1)
        self.inv_scale = 1 / torch.stack([torch.cat([x.obs_scale, x.act_scale], -1)
                                          for x in n]).unsqueeze(1)
        self.form = type(ms[0]).stack_frozen(ms, self.compute_dtype)
        self._key = self._state()[0]

    def _probe(self) -> bool:
        m0 = self.members[0]
        g = torch.Generator().manual_seed(0)
        ref = m0.normalizer.obs_loc
        obs = (torch.randn(7, m0.observation_dim, generator=g) * 2).to(ref)
        act = (torch.randn(7, m0.action_dim, generator=g) * 2).to(ref)
        with torch.no_grad():
            mine = self(obs, act)
            theirs = torch.stack([m._raw(m.normalizer(obs, act)) for m in self.members])
        tol = 1e-4 if self._low is None else 5e-2  # bf16 matmuls: ~1e-2 relative
        return bool(torch.allclose(mine, theirs, rtol=tol, atol=tol * (1 + theirs.abs().max())))

    @property
    def _low(self) -> torch.dtype | None:
        """The matmul dtype where it differs from the members' own, else None."""
        own = self.members[0].normalizer.obs_loc.dtype
        return None if self.compute_dtype in (None, own) else self.compute_dtype

    def _mlp(self, layers: list, x: Tensor) -> Tensor:
        low = self._low
        if low is None:
            return run_frozen_layers(layers, x)
        return run_frozen_layers(layers, x.to(low)).to(x.dtype)

    # ---------------------------------------------------------------- evaluation
    def __call__(self, observation: Tensor, action: Tensor) -> Tensor:
        if self._state()[0] != self._key:
            self._refresh()
        return self._evaluate(observation, action)

    def _evaluate(self, observation: Tensor, action: Tensor) -> Tensor:
        x = torch.cat([observation, action], -1)  # [N, D]
        x = ((x - self.loc) * self.inv_scale).clamp_(-self.clip, self.clip)  # [K, N, D]
        return self.members[0].stacked_raw(self.form, x, self._mlp)


def fused_raw(owner: nn.Module, members: Sequence[nn.Module], observation: Tensor,
              action: Tensor) -> Tensor | None:
    """The members' unscaled potentials ``[K, *batch, 1]`` through a cached
    :class:`FusedPotential`, or ``None`` (unfitted, trainable, or not fusable
    members: the caller evaluates them one by one). The evaluator is cached on
    ``owner``; a failed build is remembered until the members' tensors change."""
    if not all(getattr(m, "is_fitted", False) for m in members):
        return None
    dtype = getattr(owner, "compute_dtype", None)
    cache = owner.__dict__.get("_fused_cache")
    if cache is None or cache[2] != dtype or (
            cache[0] is not None and cache[0].members != list(members)):
        cache = None
    if cache is not None and cache[0] is not None:
        if not cache[0].ready():  # a member became trainable
            return None
    elif any(p.requires_grad for m in members for p in m.parameters()):
        return None
    if cache is not None and cache[0] is None and cache[1] != _versions(members):
        cache = None
    if cache is None:
        cache = (FusedPotential.build(members, dtype), _versions(members), dtype)
        owner.__dict__["_fused_cache"] = cache
        if cache[0] is None and dtype is not None:
            warnings.warn(f"compute_dtype={dtype} is ignored: these members cannot be evaluated "
                          "fused, so they run in their own dtype", UserWarning, stacklevel=4)
    fused = cache[0]
    if fused is None:
        return None
    m0 = members[0]
    _check_sizes(observation, action, m0.observation_dim, m0.action_dim)
    batch = observation.shape[:-1]
    if action.shape[:-1] != batch:  # torch.broadcast_shapes is slow for one state
        batch = torch.broadcast_shapes(batch, action.shape[:-1])
    ref = m0.normalizer.obs_loc
    obs = observation.to(ref).expand(*batch, m0.observation_dim).reshape(-1, m0.observation_dim)
    act = action.to(ref).expand(*batch, m0.action_dim).reshape(-1, m0.action_dim)
    return fused._evaluate(obs, act).reshape(len(members), *batch, 1)


def _versions(members: Sequence[nn.Module]) -> tuple:
    return tuple((id(t), t._version) for m in members for t in (*m.parameters(), *m.buffers()))
