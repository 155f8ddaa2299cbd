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
"""
from __future__ import annotations

from typing import Sequence

import torch
from torch import nn, Tensor

from .base import PotentialBase
from .stacked import StackedMLP, StackedTrainer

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

    ``fit`` defaults: 300 epochs (an epoch is one pass of the training split through
    the critic, at least ``n_critic`` mini-batches), batch 128, **lr 1e-3** (Appendix A
    uses 1e-4 for 10 000 epochs; with 1e-4 and a budget of seconds the critic is still
    untrained — Φ can even rise away from the demos — so the default is 1e-3),
    20 % held out, ``patience=None``: adversarial losses are not monotone, so early
    stopping is off by default; the held-out critic loss is still recorded, and
    ``patience=n`` turns early stopping (with best-state restore) on.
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
    ) -> None:
        super().__init__(observation_dim, action_dim, scale=scale, clip=clip,
                         action_smoothing=action_smoothing,
                         observation_smoothing=observation_smoothing,
                         obs_std_floor=obs_std_floor, action_std_floor=action_std_floor)
        if grad_penalty < 0 or n_critic < 1:
            raise ValueError(f"need grad_penalty >= 0 and n_critic >= 1, got {grad_penalty}, {n_critic}")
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
        return self.critic(x) - self.offset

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


class _GANTrainer(StackedTrainer):
    """K WGAN-GPs trained as one batched network (Algorithm 1 per member)."""

    def __init__(self, members: Sequence[GANPotential], lr: float) -> None:
        m0 = members[0]
        self.members = list(members)
        self.eta, self.gp_target, self.n_critic = m0.grad_penalty, m0.gp_target, m0.n_critic
        self.latent_dim = m0.latent_dim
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
        eps = torch.rand(k, b, 1, generator=gen).to(real)
        x_hat = (eps * real + (1 - eps) * fake).requires_grad_(True)
        (g,) = torch.autograd.grad(self.critic(x_hat).sum(), x_hat, create_graph=create_graph)
        norm = g.pow(2).sum(-1).add(1e-12).sqrt()
        gp = (norm - self.gp_target).pow(2).mean(-1)
        w = self.critic(real).squeeze(-1).mean(-1) - self.critic(fake).squeeze(-1).mean(-1)
        return {"train_loss": -w + self.eta * gp, "wasserstein": w, "grad_penalty": gp}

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
