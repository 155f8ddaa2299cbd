"""A fitted potential distilled into a small MLP — an explicit speed option.

An NF ensemble of Appendix A's size (K=2 × 4 MAF transforms [256, 256]) costs about
as much per update as the whole TD3 update it shapes
(``benchmarks/results/update_throughput``); the default flows ([64, 64]) cost about
as much as a [256, 256] student, so distilling them saves little.
:class:`DistilledPotential` regresses a small ReLU MLP ``Φ_d`` on the teacher's
*scaled* output ``Φ(s, a)`` where RL queries it — demo pairs, demo states with the
exploration noise on the action (and a little on the state), and demo states with
uniformly random actions in the demos' action box — and is then used in its place.

Φ_d is a different potential: it is only as close to Φ as the reported held-out
error says. Potential-based shaping keeps the optimal policy for *any* potential
(eq 3.19–3.21), so this changes what the shaping suggests, never what is optimal;
it is never a default (``make_potential`` and the recipes build it only when asked).
"""
from __future__ import annotations

from typing import Any, Sequence

import torch
from tensordict import TensorDictBase
from torch import nn, Tensor

from .base import PotentialBase, check_demos

__all__ = ["DistilledPotential"]


class DistilledPotential(PotentialBase):
    """Φ_d(s, a) = MLP(x) fitted to a teacher's Φ(s, a) (see the module docstring).

    Args:
        observation_dim: size of s.
        action_dim: size of a.

    Keyword Args:
        hidden_features: the student's hidden sizes (default [256, 256]).
        scale: multiplier on the student's output (default 1: it learns the
            teacher's already scaled Φ).
        clip: inputs are clipped at ±clip demo std after normalisation.

    Use :meth:`distill` (``fit`` is ``distill`` without a teacher: refused).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from rlshape.potentials import FlowPotential
        >>> demos = TensorDict({"observation": torch.randn(64, 2),
        ...                     "action": torch.rand(64, 2) * 2 - 1}, [64])
        >>> teacher = FlowPotential(2, 2)
        >>> _ = teacher.fit(demos, epochs=2, progress=False)
        >>> student = DistilledPotential.distill(teacher, demos, exploration_noise=0.2,
        ...                                      samples=300, epochs=2)
        >>> student.potential(demos["observation"], demos["action"]).shape
        torch.Size([64, 1])
        >>> sorted(student.history)
        ['epoch', 'teacher_std', 'train_mse', 'val_rmse']
    """

    def __init__(self, observation_dim: int, action_dim: int, *,
                 hidden_features: Sequence[int] = (256, 256), scale: float = 1.0,
                 clip: float = 5.0) -> None:
        super().__init__(observation_dim, action_dim, scale=scale, clip=clip)
        sizes = [self.input_dim, *(int(h) for h in hidden_features), 1]
        if any(s < 1 for s in sizes):
            raise ValueError(f"hidden_features must be positive, got {hidden_features}")
        layers: list[nn.Module] = []
        for a, b in zip(sizes[:-1], sizes[1:]):
            layers += [nn.Linear(a, b), nn.ReLU()]
        self.net = nn.Sequential(*layers[:-1])

    def _raw(self, x: Tensor) -> Tensor:
        return self.net(x)

    def fit(self, demos: TensorDictBase, **kwargs: Any) -> dict:  # noqa: D401
        raise TypeError("DistilledPotential learns from a teacher: use "
                        "DistilledPotential.distill(teacher, demos, ...)")

    @classmethod
    def distill(
        cls,
        teacher: PotentialBase,
        demos: TensorDictBase,
        *,
        exploration_noise: float = 0.2,
        observation_noise: float = 0.1,
        samples: int = 20_000,
        epochs: int = 30,
        batch_size: int = 256,
        lr: float = 1e-3,
        val_fraction: float = 0.1,
        hidden_features: Sequence[int] = (256, 256),
        seed: int = 0,
    ) -> "DistilledPotential":
        """Fit a student to ``teacher.potential`` and return it frozen.

        The ``samples`` query points are a third each: demo pairs; demo states
        (+ ``observation_noise`` demo stds) with the demo action + Gaussian noise of
        std ``exploration_noise`` × max|a|; demo states with uniform actions in
        ±max|a| of the demos. ``history``: per-epoch ``train_mse``, ``val_rmse``, and
        ``teacher_std`` (the spread of Φ over the query points, for scale).
        """
        if not isinstance(teacher, PotentialBase):
            raise TypeError(f"teacher must be an rlshape potential, got {type(teacher).__name__}")
        if not teacher.is_fitted:
            raise ValueError("the teacher potential must be fitted before distilling it")
        if samples < 10 or epochs < 1 or batch_size < 1 or not 0 < val_fraction < 1:
            raise ValueError("need samples >= 10, epochs >= 1, batch_size >= 1, 0 < val_fraction < 1")
        obs, act = check_demos(demos, teacher.observation_dim, teacher.action_dim)
        norm = getattr(teacher, "normalizer", None)  # an ensemble's members own theirs
        norm = norm if norm is not None else teacher.members[0].normalizer
        ref = norm.obs_loc
        obs, act = obs.to(ref), act.to(ref)
        student = cls(teacher.observation_dim, teacher.action_dim,
                      hidden_features=hidden_features, clip=norm.clip).to(ref)
        student.normalizer.fit(obs, act)
        g = torch.Generator().manual_seed(seed)
        idx = torch.randint(obs.shape[0], (samples,), generator=g)
        s, a = obs[idx], act[idx]
        high = act.abs().max().clamp_min(1e-6)
        third = samples // 3
        noise_s = torch.randn(s.shape, generator=g).to(ref) * student.normalizer.obs_scale
        s = torch.cat([s[:third], s[third:] + observation_noise * noise_s[third:]])
        noisy = a + exploration_noise * high * torch.randn(a.shape, generator=g).to(ref)
        uniform = (torch.rand(a.shape, generator=g).to(ref) * 2 - 1) * high
        a = torch.cat([a[:third], noisy[third:2 * third], uniform[2 * third:]])
        with torch.no_grad():
            y = torch.cat([teacher.potential(s[i:i + 4096], a[i:i + 4096])
                           for i in range(0, samples, 4096)])
        perm = torch.randperm(samples, generator=g)
        n_val = max(1, int(val_fraction * samples))
        val, train = perm[:n_val], perm[n_val:]
        optim = torch.optim.Adam(student.parameters(), lr=lr)
        history: dict[str, Any] = {"epoch": [], "train_mse": [], "val_rmse": [],
                                   "teacher_std": float(y.std())}
        for epoch in range(epochs):
            order = train[torch.randperm(train.numel(), generator=g)]
            total = 0.0
            for i in range(0, order.numel(), batch_size):
                b = order[i:i + batch_size]
                loss = (student.raw(s[b], a[b]) - y[b]).pow(2).mean()
                optim.zero_grad()
                loss.backward()
                optim.step()
                total += float(loss.detach()) * b.numel()
            with torch.no_grad():
                rmse = float((student.raw(s[val], a[val]) - y[val]).pow(2).mean().sqrt())
            history["epoch"].append(epoch)
            history["train_mse"].append(total / train.numel())
            history["val_rmse"].append(rmse)
        student.history = history
        return student.freeze()
