"""Fused evaluation of frozen potentials: K members as one batched computation.

During RL the potential is frozen and evaluated at every update, at (s', a') for
the critic target and with its input gradient at (s, π(s)) for the actor (eq 4.5,
4.7). Evaluated member by member through zuko's lazy distribution objects, an
ensemble of K MAFs costs K × (number of transforms) × (number of layers) small
matmuls plus the Python overhead of building a flow per call. :class:`FusedPotential`
evaluates the same function with the members' weights stacked ``[K, out, in]``
(masks applied once), one ``baddbmm`` per layer for all members:

* flow (eq 4.1): per MAF transform, the MADE gives (shift, a); the monotonic
  affine map is ``z ← z·exp(ℓ) + shift`` with ``ℓ = a / (1 + |a / log(slope)|)``
  (zuko's ``MonotonicAffineTransform``), ``log p = log N(z; 0, I) + Σ ℓ``, and
  ``raw = logaddexp(log p, log b)``;
* GAN (eq 4.2): ``raw = D_ψ(x) − b``.

It is built only for members of the exact classes :class:`FlowPotential` /
:class:`GANPotential` with one configuration and frozen parameters, and only
after a probe shows it matches the members' own evaluation (else ``build``
returns ``None`` and the members are evaluated one by one, as before). The
stacked copies are rebuilt whenever a member's parameters or buffers change
(``load_state_dict``, re-fitting), detected through tensor version counters.

``compute_dtype`` (opt-in, e.g. ``torch.bfloat16``): the stacked weights are kept in
that dtype and every matmul runs in it, while the normalisation, the affine maps,
log p and the output stay in the members' dtype (mixed precision, as for a frozen
reward model). On CPUs with AMX (Sapphire Rapids and later) or on GPUs with bf16
tensor cores the matmuls run several times faster; Φ then differs from the fp32
evaluation by about 1e-2 (relative), but it is still one fixed function of (s, a),
so eq 3.20's policy invariance holds for it exactly. The probe allows that error.
"""
from __future__ import annotations

import math
import warnings
from typing import Sequence

import torch
from torch import nn, Tensor

from .inputs import _check_sizes
from .stacked import same_config

__all__ = ["FusedPotential", "fused_raw"]

_ACTIVATIONS = (nn.ReLU, nn.Tanh, nn.ELU, nn.LeakyReLU, nn.SiLU, nn.GELU)


def _stack_mlp(mlps: Sequence[nn.Sequential], dtype: torch.dtype | None = None) -> list | None:
    """``[(W [K,out,in], b [K,1,out]) or activation module, ...]`` or None; weights
    cast to ``dtype`` when given."""
    layers: list = []
    for i, layer in enumerate(mlps[0]):
        if isinstance(layer, nn.Linear):
            ws = []
            for m in mlps:
                w = m[i].weight.detach()
                mask = getattr(m[i], "mask", None)
                ws.append(w * mask if mask is not None else w)
            if mlps[0][i].bias is None:
                return None
            b = torch.stack([m[i].bias.detach() for m in mlps]).unsqueeze(1)
            w = torch.stack(ws).transpose(1, 2).contiguous()
            layers.append((w.to(dtype), b.to(dtype)) if dtype is not None else (w, b))
        elif isinstance(layer, _ACTIVATIONS):
            layers.append(layer)
        else:
            return None
    return layers


def _run_mlp(layers: list, x: Tensor) -> Tensor:
    for layer in layers:
        if isinstance(layer, tuple):
            w, b = layer
            x = torch.baddbmm(b, x, w)
        elif isinstance(layer, nn.ReLU):  # in place: baddbmm's output is not saved
            x = torch.relu_(x)
        else:
            x = layer(x)
    return x


class FusedPotential:
    """The unscaled potentials of K frozen members, ``[K, N, 1]``, in one pass.

    Use :meth:`build`; call with ``observation [N, obs_dim]`` and ``action
    [N, act_dim]`` (already in the members' dtype and device).
    """

    def __init__(self, members: Sequence[nn.Module], kind: str,
                 compute_dtype: torch.dtype | None = None) -> None:
        self.members = list(members)
        self.kind = kind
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
        # the class's own FUSED_KIND, not an inherited one: a subclass may change Φ
        kind = type(members[0]).__dict__.get("FUSED_KIND")
        if kind is None or any(p.requires_grad for m in members for p in m.parameters()):
            return None
        if kind == "flow" and not all(_plain_maf(m.flow) for m in members):
            return None
        try:
            fused = cls(members, kind, compute_dtype)
        except (TypeError, ValueError, AttributeError, RuntimeError):
            return None
        return fused if fused._probe() else None

    def _tensors(self) -> list[Tensor]:
        """Every parameter and buffer of the members, read from the submodules' own
        dicts: a replaced or updated tensor changes :meth:`_version`."""
        return [t for mod in self._modules for d in (mod._parameters, mod._buffers)
                for t in d.values() if t is not None]

    def trainable(self) -> bool:
        """Whether any member's parameter requires grad (then it must not be fused)."""
        return any(t.requires_grad for mod in self._modules for t in mod._parameters.values()
                   if t is not None)

    def _version(self) -> tuple:
        return tuple((id(t), t._version) for t in self._tensors())

    @torch.no_grad()
    def _refresh(self) -> None:
        ms = self.members
        n = [m.normalizer for m in ms]
        self.clip = n[0].clip
        # (s, a) normalised in one step: x ← clamp((x − loc) · (1/scale)), [K, 1, D]
        self.loc = torch.stack([torch.cat([x.obs_loc, x.act_loc], -1) for x in n]).unsqueeze(1)
        self.inv_scale = 1 / torch.stack([torch.cat([x.obs_scale, x.act_scale], -1)
                                          for x in n]).unsqueeze(1)
        if self.kind == "flow":
            self.transforms = []
            for i, t in enumerate(ms[0].flow.transform.transforms):
                layers = _stack_mlp([m.flow.transform.transforms[i].hyper for m in ms],
                                    self.compute_dtype)
                if layers is None:
                    raise TypeError("MADE layer not fusable")
                # the MADE's outputs interleave (shift_j, a_j); reorder the last layer's
                # columns to [shift_1..d | a_1..d] so both are contiguous halves
                w, b = layers[-1]
                d = w.shape[-1] // 2
                order = torch.cat([torch.arange(0, 2 * d, 2), torch.arange(1, 2 * d, 2)])
                layers[-1] = (w[..., order].contiguous(), b[..., order].contiguous())
                self.transforms.append(layers)
            # zuko's MonotonicAffineTransform: ℓ = a / (1 + |a / log(slope)|), slope = 1e-3
            self.inv_log_slope = 1 / abs(math.log(1e-3))
            self.log_offset = torch.stack([m.log_offset for m in ms]).view(-1, 1)
        else:
            self.critic = _stack_mlp([m.critic for m in ms], self.compute_dtype)
            if self.critic is None:
                raise TypeError("critic layer not fusable")
            self.offset = torch.stack([m.offset for m in ms]).view(-1, 1, 1)
        self._key = self._version()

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
            return _run_mlp(layers, x)
        return _run_mlp(layers, x.to(low)).to(x.dtype)

    # ---------------------------------------------------------------- evaluation
    def __call__(self, observation: Tensor, action: Tensor) -> Tensor:
        if self._version() != self._key:
            self._refresh()
        x = torch.cat([observation, action], -1)  # [N, D]
        x = ((x - self.loc) * self.inv_scale).clamp_(-self.clip, self.clip)  # [K, N, D]
        if self.kind == "gan":
            return self.members[0].floored(self._mlp(self.critic, x) - self.offset)
        z, d, log_scales = x, x.shape[-1], None
        for layers in self.transforms:
            h = self._mlp(layers, z)
            shift, a = h[..., :d], h[..., d:]
            log_scale = a / a.abs().mul_(self.inv_log_slope).add_(1)
            z = torch.addcmul(shift, z, log_scale.exp())
            log_scales = log_scale if log_scales is None else log_scales + log_scale
        # log p = log N(z; 0, I) + Σ ℓ (the log-det of the affine maps), summed once
        log_p = torch.addcmul(log_scales, z, z, value=-0.5).sum(-1) - 0.5 * d * math.log(2 * math.pi)
        return torch.logaddexp(log_p, self.log_offset).unsqueeze(-1)


def _plain_maf(flow: nn.Module) -> bool:
    """A zuko MAF without context: affine MADE transforms over a standard normal."""
    try:
        from zuko.flows.autoregressive import MaskedAutoregressiveTransform
        from zuko.transforms import MonotonicAffineTransform
    except ImportError:  # pragma: no cover
        return False
    transforms = getattr(getattr(flow, "transform", None), "transforms", None)
    if not transforms:
        return False
    for t in transforms:
        if not isinstance(t, MaskedAutoregressiveTransform) or t.univariate is not MonotonicAffineTransform:
            return False
        if tuple(tuple(x) for x in t.shapes) != ((), ()) or (
            t.hyper.in_features * 2 != t.hyper.out_features
        ):  # a context or another univariate parameterisation
            return False
    base = list(flow.base.buffers())
    return len(base) == 2 and bool((base[0] == 0).all()) and bool((base[1] == 1).all())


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
        if cache[0].trainable():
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
    batch = torch.broadcast_shapes(observation.shape[:-1], action.shape[:-1])
    ref = m0.normalizer.obs_loc
    obs = observation.to(ref).expand(*batch, m0.observation_dim).reshape(-1, m0.observation_dim)
    act = action.to(ref).expand(*batch, m0.action_dim).reshape(-1, m0.action_dim)
    return fused(obs, act).reshape(len(members), *batch, 1)


def _versions(members: Sequence[nn.Module]) -> tuple:
    return tuple((id(t), t._version) for m in members for t in (*m.parameters(), *m.buffers()))
