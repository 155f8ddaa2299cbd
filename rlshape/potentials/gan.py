"""WGAN-GP shaping potential (thesis §3.4, §4.2.2, Algorithm 1).

Φ^GAN(s, a) = k · (D_ψ(s, a) − b)                                     (eq 4.2)

D_ψ is the critic of a Wasserstein GAN with gradient penalty trained on the
normalised demo pairs x = concat(s̄, ā) (same normaliser as the flow: demo
mean/std, clipped to ±5 std). Per Algorithm 1, each critic step minimises

    D(x̃) − D(x) + η · (‖∇_x̂ D(x̂)‖₂ − gp)²,   x̃ = G(z), x̂ = εx + (1−ε)x̃   (eq 3.33)

with z ~ N(0, I) (eq 3.31), ε ~ U[0, 1], and the generator takes one step on
−D(G(z)) after every ``n_critic`` critic steps. b is the mean of D over all demos,
computed once training is over and stored as the buffer ``offset`` (the thesis's
definition; the original code used b = 0), so Φ averages 0 on the demos.

Two opt-in changes to that shape (not in the thesis; their defaults are Algorithm 1
and eq 4.2 as written). A WGAN critic is only shaped between the data and G's
samples, so nothing makes D(s, ·) peak at the demonstrated action or flatten far
from it. On PegInsertion-2D (sub-optimal demos, ``benchmarks/ad_hoc/potential_peaks.py``)
the recipe's GAN potentials of seeds 0–3 peak near the demo action at 80 % of the demo
states but have no flat region: k·Φ keeps falling out to the box's edge (−1.2 within
0.15 of the demo action, −9.7 beyond 1.0), where the flow's is flat at its floor; one
unseeded fit peaked a median 1.37 away from the demo actions, 3.7 above k·Φ there.

* ``negatives=ρ``: a share ρ of each critic step's fake batch is replaced by random
  pairs — actions uniform on ``action_bounds``, states the demo states for the first
  half and uniform on the normaliser's ±clip box for the second. The gradient
  penalty then acts on the segments from the demos to those pairs, so D falls with
  slope ≈ gp^GAN away from the demos in every direction (argmax at a median 0.02
  from the demo action on the same data). The generator's step is unchanged.
* ``floor_margin=m``: Φ/k = m/4 · logaddexp(4(D − b)/m, −4), i.e. D − b above −m and
  a flat floor at −m below it: the "flat region" of the thesis's Φ–σ² plot (§5.4),
  which a Lipschitz critic does not have by itself.

With the default ``action_std_floor=0.1`` the gradient penalty (taken in the
normalised inputs) makes Φ up to 10× steeper along an action the demos never vary
(peg2d's y and gripper channels) than in raw units; ``action_std_floor=1.0`` keeps
the actions in raw units, as the thesis's original code. What these options did
to TD3+Shaping(GAN) on PegInsertion-2D: ``benchmarks/results/levers/README.md``,
"GAN potential".
"""
from __future__ import annotations

import math
from typing import Callable, Sequence

import torch
from torch import nn, Tensor

from .base import PotentialBase
from .stacked import StackedMLP, StackedTrainer, stack_frozen_layers

__all__ = ["GANPotential"]


def _mlp(in_features: int, hidden: Sequence[int], out_features: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    for a, b in zip((in_features, *hidden), (*hidden, out_features)):
        layers += [nn.Linear(a, b), nn.ReLU()]
    return nn.Sequential(*layers[:-1])


class GANPotential(PotentialBase):
    """Shaping potential Φ = k · (D_ψ(s, a) − b) from a WGAN-GP critic (eq 4.2).

    Args:
        observation_dim: size of the observation vector s.
        action_dim: size of the action vector a.

    Keyword Args:
        scale: k in eq 4.2 (settable later through ``.scale``). Default 1.0.
        latent_dim: generator latent size; default ``observation_dim + action_dim``
            (Appendix A).
        hidden_features: hidden sizes of the critic D (ReLU MLP); default
            [256, 256, 256] (the original code; [256, 256] on Reach-2D).
        generator_hidden_features: hidden sizes of G; default ``hidden_features``.
        grad_penalty: η^GAN, the gradient-penalty weight (eq 3.33). Default 1.0.
        gp_target: gp^GAN, the target gradient norm (Appendix A: 1.0).
        n_critic: critic steps per generator step (Appendix A: 5).
        betas: Adam betas for both networks (Appendix A: (0.5, 0.9)).
        clip: inputs are clipped at ±clip std after normalisation.
        negatives: share ρ ∈ [0, 1] of each critic step's fake samples replaced by
            random pairs (see the module docstring). Default 0: Algorithm 1.
        action_bounds: (low, high) of the action box the negatives' actions are drawn
            from, in raw action units (every rlshape task: (−1, 1)).
        floor_margin: m > 0, the depth of Φ/k's decreasing region below b, after
            which Φ is flat (see the module docstring). Default None (or inf): no
            floor, eq 4.2.
        obs_std_floor, action_std_floor: floors on the demo spreads in the input
            normaliser (:class:`~rlshape.potentials.inputs.InputNormalizer`);
            ``action_std_floor=1.0`` gives raw action units.

    ``fit`` defaults: 300 epochs (an epoch is one pass of the training split through
    the critic, at least ``n_critic`` mini-batches), batch 128, **lr 1e-3** (Appendix A
    uses 1e-4 for 10 000 epochs; with 1e-4 and a budget of seconds the critic is still
    untrained — Φ can even rise away from the demos — so the default is 1e-3),
    20 % held out, ``patience=None``: adversarial losses are not monotone, so early
    stopping is off by default; the held-out critic loss is still recorded, and
    ``patience=n`` turns early stopping (with best-state restore) on.

    Examples:
        >>> from rlshape.envs import expert_demos
        >>> demos = expert_demos("reach2d", 4)
        >>> phi = GANPotential(2, 2, hidden_features=[16, 16], scale=2.0)
        >>> history = phi.fit(demos, epochs=3, progress=False)
        >>> sorted(history)
        ['epoch', 'generator_loss', 'grad_penalty', 'train_loss', 'val_loss', 'wasserstein']
        >>> phi(demos[:3])["potential"].shape
        torch.Size([3, 1])

        b is the mean of D over the demos (eq 4.2), so the unscaled Φ averages 0 there:

        >>> raw = phi.potential(demos["observation"], demos["action"], scale=None)
        >>> abs(float(raw.mean())) < 1e-5
        True
    """

    _fit_defaults = dict(epochs=300, batch_size=128, lr=1e-3, val_fraction=0.2, patience=None)

    def __init__(
        self,
        observation_dim: int,
        action_dim: int,
        *,
        scale: float = 1.0,
        latent_dim: int | None = None,
        hidden_features: Sequence[int] = (256, 256, 256),
        generator_hidden_features: Sequence[int] | None = None,
        grad_penalty: float = 1.0,
        gp_target: float = 1.0,
        n_critic: int = 5,
        betas: tuple[float, float] = (0.5, 0.9),
        clip: float = 5.0,
        action_smoothing: float = 0.0,
        observation_smoothing: float = 0.0,
        obs_std_floor: float = 0.01,
        action_std_floor: float = 0.1,
        negatives: float = 0.0,
        action_bounds: tuple[float, float] = (-1.0, 1.0),
        floor_margin: float | None = None,
    ) -> None:
        super().__init__(observation_dim, action_dim, scale=scale, clip=clip,
                         action_smoothing=action_smoothing,
                         observation_smoothing=observation_smoothing,
                         obs_std_floor=obs_std_floor, action_std_floor=action_std_floor)
        if grad_penalty < 0 or n_critic < 1:
            raise ValueError(f"need grad_penalty >= 0 and n_critic >= 1, got {grad_penalty}, {n_critic}")
        if not 0.0 <= negatives <= 1.0:
            raise ValueError(f"negatives must be in [0, 1], got {negatives}")
        low, high = (float(v) for v in action_bounds)
        if not low < high:
            raise ValueError(f"action_bounds must be (low, high) with low < high, got {action_bounds}")
        if floor_margin is not None and not floor_margin > 0:
            raise ValueError(f"floor_margin must be > 0 (None or inf: no floor), got {floor_margin}")
        self.floor_margin = None if floor_margin is None or math.isinf(floor_margin) \
            else float(floor_margin)
        self.negatives = float(negatives)
        self.action_bounds = (low, high)
        self.latent_dim = int(latent_dim or self.input_dim)
        self.grad_penalty = float(grad_penalty)
        self.gp_target = float(gp_target)
        self.n_critic = int(n_critic)
        self.betas = tuple(betas)
        hidden = tuple(int(h) for h in hidden_features)
        g_hidden = hidden if generator_hidden_features is None else tuple(generator_hidden_features)
        self.critic = _mlp(self.input_dim, hidden, 1)
        self.generator = _mlp(self.latent_dim, g_hidden, self.input_dim)
        self.register_buffer("offset", torch.zeros(()))

    @property
    def _min_steps_per_epoch(self) -> int:
        return self.n_critic

    def _raw(self, x: Tensor) -> Tensor:
        return self.floored(self.critic(x) - self.offset)

    def floored(self, u: Tensor) -> Tensor:
        """u = D − b with its soft floor at −m (``floor_margin``): m/4 · logaddexp(4u/m, −4),
        ≈ u above −m and ≈ −m below (identity when ``floor_margin`` is None)."""
        if self.floor_margin is None:
            return u
        s = 4.0 / self.floor_margin
        return torch.logaddexp(u * s, torch.full_like(u, -4.0)) / s

    @torch.no_grad()
    def sample(self, num_samples: int, generator: torch.Generator | None = None) -> Tensor:
        """Draw ``num_samples`` normalised pairs x̃ = G(z) (for inspection)."""
        z = torch.randn(num_samples, self.latent_dim, generator=generator)
        return self.generator(z.to(self.offset))

    def _after_fit(self, x: Tensor) -> None:
        # b^GAN = mean of D over the demonstrations (eq 4.2)
        self.offset.copy_(self.critic(x).mean())

    @classmethod
    def _make_trainer(cls, members: Sequence["GANPotential"], lr: float) -> "_GANTrainer":
        return _GANTrainer(members, lr)

    # ------------------------------------------------- stacked evaluation (frozen)
    @classmethod
    def stack_frozen(cls, members: Sequence["GANPotential"],
                     compute_dtype: torch.dtype | None = None) -> dict:
        """The K frozen members' critics D_ψ and offsets b as stacked tensors for
        :meth:`stacked_raw` (matmul weights in ``compute_dtype`` when given)."""
        return {"critic": stack_frozen_layers([m.critic for m in members], compute_dtype),
                "offset": torch.stack([m.offset for m in members]).view(-1, 1, 1)}

    def stacked_raw(self, form: dict, x: Tensor, mlp: Callable[[list, Tensor], Tensor]) -> Tensor:
        """``[K, N, 1]`` unscaled potentials D_ψ(x) − b (eq 4.2, floored as
        :meth:`floored`) of the stacked members at the normalised ``x [K, N, D]``."""
        return self.floored(mlp(form["critic"], x) - form["offset"])


class _GANTrainer(StackedTrainer):
    """K WGAN-GPs trained as one batched network (Algorithm 1 per member)."""

    def __init__(self, members: Sequence[GANPotential], lr: float) -> None:
        m0 = members[0]
        self.members = list(members)
        self.eta, self.gp_target, self.n_critic = m0.grad_penalty, m0.gp_target, m0.n_critic
        self.latent_dim = m0.latent_dim
        n = m0.normalizer  # fitted before the trainer is built
        self.obs_dim, self.neg_frac, self.bounds = m0.observation_dim, m0.negatives, m0.action_bounds
        self.act_loc, self.act_scale, self.clip = n.act_loc, n.act_scale, n.clip
        self.critic = StackedMLP([m.critic for m in members])
        self.generator = StackedMLP([m.generator for m in members])
        self.params = list(self.critic.parameters()) + list(self.generator.parameters())
        self.opt_d = torch.optim.Adam(self.critic.parameters(), lr=lr, betas=m0.betas)
        self.opt_g = torch.optim.Adam(self.generator.parameters(), lr=lr, betas=m0.betas)
        self.critic_steps = 0
        self.last_g_loss = torch.zeros(len(members))

    def _critic_loss(self, real: Tensor, gen: torch.Generator, create_graph: bool) -> dict[str, Tensor]:
        k, b, _ = real.shape
        z = torch.randn(k, b, self.latent_dim, generator=gen).to(real)  # CPU RNG stream
        with torch.no_grad():
            fake = self.generator(z)
            if (n_neg := int(round(self.neg_frac * b))) > 0:
                fake = torch.cat([self._negatives(real[:, :n_neg], gen), fake[:, n_neg:]], 1)
        eps = torch.rand(k, b, 1, generator=gen).to(real)
        x_hat = (eps * real + (1 - eps) * fake).requires_grad_(True)
        (g,) = torch.autograd.grad(self.critic(x_hat).sum(), x_hat, create_graph=create_graph)
        norm = g.pow(2).sum(-1).add(1e-12).sqrt()
        gp = (norm - self.gp_target).pow(2).mean(-1)
        w = self.critic(real).squeeze(-1).mean(-1) - self.critic(fake).squeeze(-1).mean(-1)
        return {"train_loss": -w + self.eta * gp, "wasserstein": w, "grad_penalty": gp}

    def _negatives(self, real: Tensor, gen: torch.Generator) -> Tensor:
        """Random pairs for the fake batch: actions uniform on the action box
        (normalised like the demo actions); states those of ``real`` for the first
        half, uniform on the normaliser's ±clip box for the second."""
        low, high = self.bounds
        u = torch.rand(*real.shape[:-1], real.shape[-1] - self.obs_dim, generator=gen).to(real)
        act = ((low + (high - low) * u - self.act_loc) / self.act_scale).clamp(-self.clip, self.clip)
        obs = real[..., :self.obs_dim].clone()
        half = obs.shape[-2] // 2
        box = torch.rand(*obs.shape[:-2], obs.shape[-2] - half, self.obs_dim, generator=gen)
        obs[..., half:, :] = (2 * box.to(real) - 1) * self.clip
        return torch.cat([obs, act], -1)

    def step(self, x: Tensor, gen: torch.Generator) -> dict[str, Tensor]:
        losses = self._critic_loss(x, gen, create_graph=True)
        self.opt_d.zero_grad(set_to_none=True)
        losses["train_loss"].sum().backward()
        self.opt_d.step()
        self.critic_steps += 1
        if self.critic_steps % self.n_critic == 0:
            z = torch.randn(x.shape[0], x.shape[1], self.latent_dim, generator=gen).to(x)
            g_loss = -self.critic(self.generator(z)).squeeze(-1).mean(-1)
            self.opt_g.zero_grad(set_to_none=True)
            g_loss.sum().backward()
            self.opt_g.step()
            self.last_g_loss = g_loss.detach()
        out = {k: v.detach() for k, v in losses.items()}
        out["generator_loss"] = self.last_g_loss
        return out

    def val_loss(self, x: Tensor, gen: torch.Generator) -> Tensor:
        # held-out critic objective, with latents from a fixed stream to cut noise
        fixed = torch.Generator().manual_seed(12345)
        with torch.enable_grad():
            x = x.expand(len(self.members), *x.shape)
            return self._critic_loss(x, fixed, create_graph=False)["train_loss"].detach()

    def write_back(self) -> None:
        self.critic.write_back([m.critic for m in self.members])
        self.generator.write_back([m.generator for m in self.members])
