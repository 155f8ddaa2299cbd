"""Normalizing-flow shaping potential (thesis §3.3, §4.2.1).

Φ^NF(s, a) = k · log(p_ψ(s, a) + b)                                   (eq 4.1)

p_ψ is a masked autoregressive flow (zuko ``MAF``; eq 3.25–3.27) over the
*normalised* input x = concat((s − μ_s)/σ_s, (a − μ_a)/σ_a), clipped to ±5 std
(see :class:`~rlshape.potentials.inputs.InputNormalizer`). **The density p is the
density of x in that normalised space**; it differs from the density in the raw
(s, a) space by the constant Jacobian factor Π σ (``normalizer.log_abs_det()``)
inside the clip box, i.e. Φ is shifted by a constant only through b's relative size.
log(p + b) is computed as ``logaddexp(log p, log b)``, which is finite for every
(finite or infinite) input because x is clipped and b > 0.

Training minimises (eq 3.28–3.30) the mean over demo pairs of

    −log p_ψ(x) + η · ‖∇_x log p_ψ(x)‖²

(per-sample means, so η does not depend on the batch size), with Adam.

Frozen members evaluate as one stacked network (:meth:`FlowPotential.stack_frozen`,
:meth:`FlowPotential.stacked_raw`): per MAF transform the MADE gives (shift, a), the
monotonic affine map is ``z ← z·exp(ℓ) + shift`` with ``ℓ = a / (1 + |a / log(slope)|)``
(zuko's ``MonotonicAffineTransform``, whose default ``slope`` is read from zuko),
``log p = log N(z; 0, I) + Σ ℓ`` and ``raw = logaddexp(log p, log b)``.
"""
from __future__ import annotations

import copy
import inspect
import math
from typing import Callable, Sequence

import torch
import zuko
from torch import Tensor

from .base import ACTION_SMOOTHING, OBSERVATION_SMOOTHING, PotentialBase
from .stacked import StackedMLP, StackedTrainer, stack_frozen_layers

__all__ = ["FlowPotential"]


class FlowPotential(PotentialBase):
    """Shaping potential Φ = k · log(p_ψ(s, a) + b) from a MAF density (eq 4.1).

    Args:
        observation_dim: size of the observation vector s.
        action_dim: size of the action vector a.

    Keyword Args:
        scale: k in eq 4.1 (settable later through ``.scale``). Default 1.0.
        offset: b > 0 in eq 4.1, added to the normalised-space density, or
            ``"auto"`` (the default): after fitting, ``log b = median over the demos
            of log p − offset_margin``, so Φ saturates at the floor only
            ``offset_margin`` nats below the demos' typical density, wherever that
            is. A fixed b (the thesis's original code used e⁻⁵) saturates wherever
            p < b — with a smoothed density in 10-d that is everywhere — so its
            useful region depends on the data's dimension and spread.
        offset_margin: the height of Φ's decreasing region, in nats of log p
            (``offset="auto"`` only).
        num_transforms: number of MAF bijectors. Default 2 (Appendix A: 4): the
            frozen flow's cost in a shaped update is mostly its number of small
            ops, which grows with the bijectors, not its FLOPs; two keep Φ's
            ordering (demos > noisy actions > random actions) on every task's
            demos and the learning of the recipes (``benchmarks/results/flow2t``).
        hidden_features: hidden sizes of each bijector's MADE. Default [64, 64]
            (Appendix A: [256, 256]): a demo set of a few thousand pairs needs no
            more, and the frozen flow is evaluated in every shaped update (at s'
            and, with a backward pass, at the actor's actions), where [256, 256]
            made a shaped TD3 update with K = 2 members cost 1.4–1.8× a stock
            TorchRL one (measured on two CPUs; [64, 64]: 0.93×).
        grad_penalty: η^NF, weight of the mean squared input-gradient norm of
            log p (eq 3.29–3.30). Larger η gives a smoother, wider potential.
        clip: inputs are clipped at ±clip std after normalisation.

    ``fit`` defaults: 150 epochs (an epoch is one pass over the training split),
    batch 128, **lr 1e-3** (Appendix A uses 1e-4 with 10 000 epochs; 1e-3 reaches
    the same plateau in a few hundred steps, so small demo sets fit in seconds),
    nothing held out (``val_fraction=0``), patience 10 on the training loss.

    Examples:
        >>> import torch
        >>> from rlshape.envs import expert_demos
        >>> demos = expert_demos("reach2d", 5)
        >>> phi = FlowPotential(2, 2, scale=1.0)
        >>> history = phi.fit(demos, epochs=5, progress=False)
        >>> sorted(history)
        ['epoch', 'nll', 'train_loss', 'val_loss']
        >>> phi(demos[:3])["potential"].shape
        torch.Size([3, 1])
        >>> obs, act = demos["observation"][:3], demos["action"][:3]
        >>> phi.scale = 3.0  # k of eq 4.1, settable after fitting
        >>> torch.allclose(phi.potential(obs, act), 3.0 * phi.raw(obs, act))
        True
    """

    _fit_defaults = dict(epochs=150, batch_size=128, lr=1e-3, val_fraction=0.0, patience=10)

    def __init__(
        self,
        observation_dim: int,
        action_dim: int,
        *,
        scale: float = 1.0,
        offset: float | str = "auto",
        offset_margin: float = 8.0,
        num_transforms: int = 2,
        hidden_features: Sequence[int] = (64, 64),
        grad_penalty: float = 0.0,
        clip: float = 5.0,
        action_smoothing: float = ACTION_SMOOTHING,
        observation_smoothing: float = OBSERVATION_SMOOTHING,
        obs_std_floor: float = 0.01,
        action_std_floor: float = 0.1,
    ) -> None:
        super().__init__(observation_dim, action_dim, scale=scale, clip=clip,
                         action_smoothing=action_smoothing,
                         observation_smoothing=observation_smoothing,
                         obs_std_floor=obs_std_floor, action_std_floor=action_std_floor)
        if offset != "auto" and not (isinstance(offset, (int, float)) and offset > 0):
            raise ValueError(f"offset b must be > 0 (or 'auto') so that Φ stays finite, got {offset!r}")
        if not offset_margin > 0:
            raise ValueError(f"offset_margin must be > 0, got {offset_margin}")
        if grad_penalty < 0:
            raise ValueError(f"grad_penalty must be >= 0, got {grad_penalty}")
        if int(num_transforms) < 1:
            raise ValueError(f"num_transforms must be >= 1, got {num_transforms}")
        self.auto_offset = offset == "auto"
        self.offset_margin = float(offset_margin)
        # log b: a buffer, so a fitted "auto" b travels with state_dict
        self.register_buffer("log_offset", torch.tensor(
            -5.0 if self.auto_offset else math.log(float(offset))))
        self.grad_penalty = float(grad_penalty)
        self.flow = zuko.flows.MAF(
            self.input_dim, transforms=int(num_transforms),
            hidden_features=tuple(int(h) for h in hidden_features),
        )

    def log_prob(self, observation: Tensor, action: Tensor) -> Tensor:
        """log p_ψ of the normalised (s, a), shape ``[*batch]`` (may be very negative)."""
        batch = torch.broadcast_shapes(observation.shape[:-1], action.shape[:-1])
        x = self.normalizer(observation.expand(*batch, -1), action.expand(*batch, -1))
        return self.flow().log_prob(x)

    def _raw(self, x: Tensor) -> Tensor:
        log_p = self.flow().log_prob(x)
        log_b = self.log_offset.to(log_p).expand_as(log_p)
        return torch.logaddexp(log_p, log_b).unsqueeze(-1)

    @property
    def offset(self) -> float:
        """b of eq 4.1 (after fitting when ``offset="auto"``)."""
        return float(self.log_offset.exp())

    def _after_fit(self, x: Tensor) -> None:
        if self.auto_offset:
            self.log_offset.copy_(self.flow().log_prob(x).median() - self.offset_margin)

    @classmethod
    def _make_trainer(cls, members: Sequence["FlowPotential"], lr: float) -> "_FlowTrainer":
        return _FlowTrainer(members, lr)

    # ------------------------------------------------- stacked evaluation (frozen)
    @classmethod
    def stack_frozen(cls, members: Sequence["FlowPotential"],
                     compute_dtype: torch.dtype | None = None) -> dict:
        """The K frozen members' MAFs as stacked tensors for :meth:`stacked_raw`
        (matmul weights in ``compute_dtype`` when given); ``TypeError`` unless each
        flow is a plain zuko MAF (affine MADE transforms, no context, N(0, I) base)."""
        if not all(_plain_maf(m.flow) for m in members):
            raise TypeError("not a plain zuko MAF")
        transforms = []
        for i in range(len(members[0].flow.transform.transforms)):
            layers = stack_frozen_layers([m.flow.transform.transforms[i].hyper for m in members],
                                         compute_dtype)
            # the MADE's outputs interleave (shift_j, a_j); reorder the last layer's
            # columns to [shift_1..d | a_1..d] so both are contiguous halves
            w, b = layers[-1]
            d = w.shape[-1] // 2
            order = torch.cat([torch.arange(0, 2 * d, 2), torch.arange(1, 2 * d, 2)])
            layers[-1] = (w[..., order].contiguous(), b[..., order].contiguous())
            transforms.append(layers)
        return {"transforms": transforms, "inv_log_slope": 1 / abs(math.log(_zuko_slope())),
                "log_offset": torch.stack([m.log_offset for m in members]).view(-1, 1)}

    def stacked_raw(self, form: dict, x: Tensor, mlp: Callable[[list, Tensor], Tensor]) -> Tensor:
        """``[K, N, 1]`` unscaled potentials of the stacked members at the
        normalised ``x [K, N, D]``; ``mlp(layers, x)`` runs one stacked MADE."""
        z, d, log_scales = x, x.shape[-1], None
        for layers in form["transforms"]:
            h = mlp(layers, z)
            shift, a = h[..., :d], h[..., d:]
            log_scale = a / a.abs().mul_(form["inv_log_slope"]).add_(1)
            z = torch.addcmul(shift, z, log_scale.exp())
            log_scales = log_scale if log_scales is None else log_scales + log_scale
        # log p = log N(z; 0, I) + Σ ℓ (the log-det of the affine maps), summed once
        log_p = torch.addcmul(log_scales, z, z, value=-0.5).sum(-1) - 0.5 * d * math.log(2 * math.pi)
        return torch.logaddexp(log_p, form["log_offset"]).unsqueeze(-1)


def _zuko_slope() -> float:
    """The minimum slope of zuko's ``MonotonicAffineTransform`` (its default, which
    the MAF's transforms use)."""
    from zuko.transforms import MonotonicAffineTransform

    return float(inspect.signature(MonotonicAffineTransform).parameters["slope"].default)


def _plain_maf(flow: torch.nn.Module) -> bool:
    """A zuko MAF without context: affine MADE transforms over a standard normal."""
    from zuko.flows.autoregressive import MaskedAutoregressiveTransform
    from zuko.transforms import MonotonicAffineTransform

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


class _FlowTrainer(StackedTrainer):
    """K MAFs trained as one: zuko's transforms with stacked (bmm) hyper-networks."""

    def __init__(self, members: Sequence[FlowPotential], lr: float) -> None:
        self.members = list(members)
        self.eta = members[0].grad_penalty
        self.flow = copy.deepcopy(members[0].flow)
        for i, t in enumerate(self.flow.transform.transforms):
            t.hyper = StackedMLP([m.flow.transform.transforms[i].hyper for m in members])
        self.params = list(self.flow.parameters())
        self.optim = torch.optim.Adam(self.params, lr=lr)

    def _losses(self, x: Tensor, create_graph: bool) -> dict[str, Tensor]:
        x = x.detach().requires_grad_(self.eta > 0)
        log_p = self.flow().log_prob(x)  # [K, B]
        nll = -log_p.mean(-1)
        out = {"nll": nll}
        if self.eta > 0:
            (g,) = torch.autograd.grad(log_p.sum(), x, create_graph=create_graph)
            out["grad_penalty"] = g.pow(2).sum(-1).mean(-1)
            out["train_loss"] = nll + self.eta * out["grad_penalty"]
        else:
            out["train_loss"] = nll
        return out

    def step(self, x: Tensor, gen: torch.Generator) -> dict[str, Tensor]:
        losses = self._losses(x, create_graph=True)
        self.optim.zero_grad(set_to_none=True)
        losses["train_loss"].sum().backward()
        self.optim.step()
        return {k: v.detach() for k, v in losses.items()}

    def val_loss(self, x: Tensor, gen: torch.Generator) -> Tensor:
        with torch.enable_grad():
            x = x.expand(len(self.members), *x.shape)
            return self._losses(x, create_graph=False)["train_loss"].detach()

    def write_back(self) -> None:
        for i, t in enumerate(self.flow.transform.transforms):
            t.hyper.write_back([m.flow.transform.transforms[i].hyper for m in self.members])
