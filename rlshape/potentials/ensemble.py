"""Ensembles of shaping potentials (thesis §4.4.4).

Φ_ens(s, a) = (1/K) Σ_k Φ_k(s, a), the exact mean of the members' (scaled)
potentials; K independently initialised members smooth out the spurious bumps of
any single generative model (Appendix A: K = 2).

K members of the same class and configuration can be trained *batched*: their
networks are stacked into one network with weights ``[K, …]`` (batched matmuls),
each member keeping its own mini-batch order, noise, early stopping and
best-state restore (:func:`~rlshape.potentials.base.fit_stacked`). Because the
parameter slices are disjoint and Adam is element-wise, this is K independent
trainings run in one pass, not a coupled model.
"""
from __future__ import annotations

from typing import Any, Callable, Sequence

import torch
from tensordict import TensorDictBase
from torch import nn, Tensor

from .base import _DEFAULT, PotentialBase, fit_stacked
from .fused import fused_raw
from .stacked import same_config

__all__ = ["EnsemblePotential"]


class EnsemblePotential(PotentialBase):
    """Mean of K potentials: Φ = (1/K) Σ_k Φ_k (§4.4.4).

    Args:
        members: the potentials (any :class:`PotentialBase`, e.g. ``FlowPotential``
            or ``GANPotential``), all with the same observation/action sizes.

    ``potential(obs, act)`` (and calling on a TensorDict) returns the mean of the
    members' ``potential`` outputs, each with its own ``scale``; ``raw`` is the mean
    of the members' unscaled outputs and ``potential(obs, act, scale=k)`` is
    ``k · raw``. Setting ``ensemble.scale = k`` sets every member's scale.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from rlshape.potentials import FlowPotential
        >>> demos = TensorDict({"observation": torch.randn(64, 2),
        ...                     "action": torch.rand(64, 2) * 2 - 1}, [64])
        >>> ens = EnsemblePotential.fit_members(lambda: FlowPotential(2, 2), demos,
        ...                                     num_members=2, epochs=2, progress=False)
        >>> ens(demos[:4])["potential"].shape
        torch.Size([4, 1])
    """

    def __init__(self, members: Sequence[PotentialBase]) -> None:
        members = list(members)
        if not members:
            raise ValueError("EnsemblePotential needs at least one member")
        dims = {(m.observation_dim, m.action_dim) for m in members}
        if len(dims) != 1:
            raise ValueError(f"ensemble members disagree on (observation_dim, action_dim): {dims}")
        obs_dim, act_dim = dims.pop()
        super(PotentialBase, self).__init__()  # no own normaliser: members own theirs
        self.observation_dim, self.action_dim = obs_dim, act_dim
        self.members = nn.ModuleList(members)
        self.history = None

    # scale: one value shared by all members
    @property
    def scale(self) -> Any:
        scales = [m.scale for m in self.members]
        return scales[0] if all(s == scales[0] for s in scales) else scales

    @scale.setter
    def scale(self, value: Any) -> None:
        for m in self.members:
            m.scale = value

    @property
    def is_fitted(self) -> bool:
        return all(m.is_fitted for m in self.members)

    def __len__(self) -> int:
        return len(self.members)

    def raw(self, observation: Tensor, action: Tensor) -> Tensor:
        """Mean of the members' unscaled potentials, shape ``[*batch, 1]``."""
        return self._member_raws(observation, action).mean(0)

    def _member_raws(self, observation: Tensor, action: Tensor) -> Tensor:
        """``[K, *batch, 1]``: one batched pass when the members are fusable
        (:mod:`~rlshape.potentials.fused`), else member by member."""
        out = fused_raw(self, list(self.members), observation, action)
        if out is None:
            out = torch.stack([m.raw(observation, action) for m in self.members])
        return out

    def potential(self, observation: Tensor, action: Tensor, scale: Any = _DEFAULT) -> Tensor:
        """Mean of members' Φ_k (own scales); ``scale=k`` → k·raw, ``None`` → raw."""
        if scale is _DEFAULT:
            scales = [m.scale for m in self.members]
            if all(isinstance(k, (int, float)) for k in scales):  # Σ_k k_k·raw_k / K
                raws = self._member_raws(observation, action)
                return torch.stack([r * k for r, k in zip(raws.unbind(0), scales)]).mean(0)
            return torch.stack([m.potential(observation, action) for m in self.members]).mean(0)
        out = self.raw(observation, action)
        return out if scale is None else out * scale

    def fit(
        self,
        demos: TensorDictBase,
        *,
        batched: bool = True,
        seed: int = 0,
        **fit_kwargs: Any,
    ) -> dict[str, list]:
        """Fit every member on ``demos``.

        ``batched=True`` (default) trains all members in one stacked network when
        they share class and configuration (otherwise falls back to one after the
        other); member k draws its batches from the stream seeded ``seed`` (batched)
        or ``seed + k`` (sequential). ``fit_kwargs`` are the members' ``fit``
        arguments (epochs, batch_size, lr, val_fraction, patience, progress).
        Returns ``{"train_loss", "val_loss"}`` averaged over members per epoch
        (over the members still training) and ``"members"``: their histories.
        """
        members = list(self.members)
        if batched and same_config(members):
            histories = fit_stacked(members, demos, seed=seed, **fit_kwargs)
        else:
            histories = [m.fit(demos, seed=seed + k, **fit_kwargs) for k, m in enumerate(members)]
        longest = max(len(h["epoch"]) for h in histories)
        summary: dict[str, list] = {"epoch": list(range(longest)), "members": histories}
        for key in ("train_loss", "val_loss"):
            summary[key] = [
                sum(h[key][e] for h in histories if e < len(h[key]))
                / sum(1 for h in histories if e < len(h[key]))
                for e in range(longest)
            ]
        self.history = summary
        self.freeze()
        return summary

    @classmethod
    def fit_members(
        cls,
        factory: Callable[[], PotentialBase] | Sequence[PotentialBase],
        demos: TensorDictBase,
        *,
        num_members: int = 2,
        batched: bool = True,
        **fit_kwargs: Any,
    ) -> "EnsemblePotential":
        """Build ``num_members`` independently initialised members with ``factory()``
        (or take the given sequence), fit them (batched by default) and return the
        ensemble; its history is in ``ensemble.history``."""
        if callable(factory):
            members = [factory() for _ in range(num_members)]
        else:
            members = list(factory)
        ensemble = cls(members)
        ensemble.fit(demos, batched=batched, **fit_kwargs)
        return ensemble
