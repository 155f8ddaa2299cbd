"""The update variants timed by ``update_throughput.py`` (one object per variant
with ``.step()`` = one update, on fixed batches).

* ``torchrl_*``: stock TorchRL losses, written the way TorchRL's
  ``sota-implementations/td3`` and ``sac`` write the update (``value_loss`` /
  ``actor_loss`` every ``policy_delay``, ``SoftUpdate`` after each actor step; SAC:
  ``loss_module(batch)``, the summed losses backward, grouped Adam, soft update);
* ``plain_*``: a hand-written PyTorch update (CleanRL style: ``nn.Sequential``
  nets, two critics, ``torch.optim.Adam`` defaults, ``lerp_`` soft updates);
* ``rlshape_*``: the library's path as the recipes' steppers run it
  (``rlshape.trainers.steppers``): ``FusedTD3Loss`` / ``FusedSACLoss`` /
  ``PotentialShapingLoss`` with
  Φ cached at insertion, ``rlshape.optim.make_adam``, ``rlshape.optim.SoftUpdate``
  (TorchRL's update with one foreach kernel call) once per epoch or after every actor
  update (here: after every actor update, like the references, so the work is the same).
"""
from __future__ import annotations

import copy
import math

import torch
from tensordict import TensorDict
from torch import nn
from torchrl.data import Bounded
from torchrl.objectives import SACLoss, SoftUpdate, TD3Loss, group_optimizers

from rlshape.data import actor_states
from rlshape.models import make_critic, make_sac_actor, make_td3_actor
from rlshape.objectives import FusedSACLoss, FusedTD3Loss, PotentialShapingLoss
from rlshape.optim import SoftUpdate as RlshapeSoftUpdate, make_adam

HIDDEN = (256, 256, 256)
POLICY_DELAY = 2


def fake_batch(n: int, obs_dim: int, act_dim: int, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    done = torch.rand(n, 1, generator=g) < 0.05
    return TensorDict({
        "observation": torch.randn(n, obs_dim, generator=g),
        "action": torch.rand(n, act_dim, generator=g) * 2 - 1,
        "next": {"observation": torch.randn(n, obs_dim, generator=g),
                 "reward": -torch.ones(n, 1), "done": done, "terminated": done.clone(),
                 "truncated": torch.zeros_like(done)},
    }, [n])


def td3_kwargs(obs_dim: int, act_dim: int) -> dict:
    """The TD3 loss arguments every TD3 variant shares: the recipes' actor and twin
    critic (built now, from the global RNG), action bounds ±1, l2 loss."""
    spec = Bounded(-1.0, 1.0, (act_dim,))
    return dict(actor_network=make_td3_actor(obs_dim, spec, HIDDEN),
                qvalue_network=make_critic(obs_dim, act_dim, HIDDEN), action_spec=spec,
                loss_function="l2", num_qvalue_nets=2)


class TorchRLTD3:
    """Stock ``TD3Loss``, updated as ``sota-implementations/td3/td3.py`` does."""

    def __init__(self, obs_dim: int, act_dim: int, batch: TensorDict, loss=None) -> None:
        torch.manual_seed(0)
        self.loss = loss or TD3Loss(**td3_kwargs(obs_dim, act_dim))
        self.loss.make_value_estimator(gamma=0.95)
        self.optim_critic = torch.optim.Adam(self.loss.qvalue_network_params.values(True, True), lr=1e-3)
        self.optim_actor = torch.optim.Adam(self.loss.actor_network_params.values(True, True), lr=1e-3)
        self.updater = SoftUpdate(self.loss, tau=0.05)
        self.batch, self.actor_batch, self.n = batch, batch, 0

    def step(self) -> None:
        q_loss, _ = self.loss.value_loss(self.batch)
        q_loss.backward()
        self.optim_critic.step()
        self.optim_critic.zero_grad(set_to_none=True)
        self.n += 1
        if self.n % POLICY_DELAY == 0:
            actor_loss, _ = self.loss.actor_loss(self.actor_batch)
            actor_loss.backward()
            self.optim_actor.step()
            self.optim_actor.zero_grad(set_to_none=True)
            self.updater.step()


class ShapedStockStepTD3(TorchRLTD3):
    """``PotentialShapingLoss(TD3Loss, ...)`` stepped exactly as the stock reference
    (``torch.optim.Adam``, TorchRL's ``SoftUpdate``, the actor on the RL states only):
    only the loss differs from ``torchrl_td3``."""

    def __init__(self, obs_dim: int, act_dim: int, batch: TensorDict, *, potential) -> None:
        torch.manual_seed(0)
        loss = PotentialShapingLoss(TD3Loss, potential=potential, **td3_kwargs(obs_dim, act_dim))
        super().__init__(obs_dim, act_dim, batch, loss=loss)


class RlshapeTD3(TorchRLTD3):
    """rlshape's TD3 path: fused loss (with or without Φ), ``make_adam``, the
    recipe stepper's order (zero_grad, backward, step); the actor sees the RL
    states plus ``demo_states`` when a potential is used (§4.4.2)."""

    def __init__(self, obs_dim: int, act_dim: int, batch: TensorDict, *, potential=None,
                 demo_states: TensorDict | None = None, fused: bool = True,
                 fused_adam: bool = True) -> None:
        torch.manual_seed(0)
        kwargs = td3_kwargs(obs_dim, act_dim)
        if potential is None:
            loss = FusedTD3Loss(fused=fused, **kwargs)
        else:
            loss = PotentialShapingLoss(TD3Loss, potential=potential, fused=fused, **kwargs)
        super().__init__(obs_dim, act_dim, batch, loss=loss)
        self.updater = RlshapeSoftUpdate(self.loss, tau=0.05)
        adam = make_adam if fused_adam else (lambda p, lr: torch.optim.Adam(p, lr=lr))
        self.optim_critic = adam(self.loss.qvalue_network_params.values(True, True), lr=1e-3)
        self.optim_actor = adam(self.loss.actor_network_params.values(True, True), lr=1e-3)
        if demo_states is not None:
            self.actor_batch = actor_states(batch, demo_states, ["observation"])

    def step(self) -> None:
        q_loss, _ = self.loss.value_loss(self.batch)
        self.optim_critic.zero_grad()
        q_loss.backward()
        self.optim_critic.step()
        self.n += 1
        if self.n % POLICY_DELAY == 0:
            actor_loss, _ = self.loss.actor_loss(self.actor_batch)
            self.optim_actor.zero_grad()
            actor_loss.backward()
            self.optim_actor.step()
            self.updater.step()


def _mlp(i: int, o: int) -> nn.Sequential:
    layers, d = [], i
    for h in HIDDEN:
        layers += [nn.Linear(d, h), nn.ReLU()]
        d = h
    return nn.Sequential(*layers, nn.Linear(d, o))


class PlainTD3:
    """A hand-written PyTorch TD3 update (no TensorDict, no vmap)."""

    def __init__(self, obs_dim: int, act_dim: int, batch: TensorDict) -> None:
        torch.manual_seed(0)
        self.actor, self.q1, self.q2 = _mlp(obs_dim, act_dim), _mlp(obs_dim + act_dim, 1), _mlp(obs_dim + act_dim, 1)
        self.targets = [copy.deepcopy(m).requires_grad_(False) for m in (self.actor, self.q1, self.q2)]
        self.optim_actor = torch.optim.Adam(self.actor.parameters(), lr=1e-3)
        self.optim_critic = torch.optim.Adam([*self.q1.parameters(), *self.q2.parameters()], lr=1e-3)
        self.s, self.a = batch["observation"], batch["action"]
        self.r, self.s2 = batch["next", "reward"], batch["next", "observation"]
        self.notdone = 1 - batch["next", "terminated"].float()
        self.n = 0

    def step(self) -> None:
        actor_t, q1_t, q2_t = self.targets
        with torch.no_grad():
            noise = (torch.randn_like(self.a) * 0.2).clamp(-0.5, 0.5)
            a2 = (actor_t(self.s2).tanh() + noise).clamp(-1, 1)
            x2 = torch.cat([self.s2, a2], -1)
            y = self.r + 0.95 * self.notdone * torch.min(q1_t(x2), q2_t(x2))
        x = torch.cat([self.s, self.a], -1)
        q_loss = (self.q1(x) - y).pow(2).mean() + (self.q2(x) - y).pow(2).mean()
        self.optim_critic.zero_grad()
        q_loss.backward()
        self.optim_critic.step()
        self.n += 1
        if self.n % POLICY_DELAY == 0:
            actor_loss = -self.q1(torch.cat([self.s, self.actor(self.s).tanh()], -1)).mean()
            self.optim_actor.zero_grad()
            actor_loss.backward()
            self.optim_actor.step()
            with torch.no_grad():
                for net, tgt in zip((self.actor, self.q1, self.q2), self.targets):
                    torch._foreach_lerp_(list(tgt.parameters()), list(net.parameters()), 0.05)


class TorchRLSAC:
    """Stock ``SACLoss`` (v2), updated as ``sota-implementations/sac/sac.py`` does."""

    def __init__(self, obs_dim: int, act_dim: int, batch: TensorDict) -> None:
        torch.manual_seed(0)
        spec = Bounded(-1.0, 1.0, (act_dim,))
        self.loss = SACLoss(actor_network=make_sac_actor(obs_dim, spec, HIDDEN),
                            qvalue_network=make_critic(obs_dim, act_dim, HIDDEN),
                            loss_function="l2", num_qvalue_nets=2, action_spec=spec)
        self.loss.make_value_estimator(gamma=0.95)
        self.optim = group_optimizers(
            torch.optim.Adam(self.loss.qvalue_network_params.values(True, True), lr=1e-3),
            torch.optim.Adam(self.loss.actor_network_params.values(True, True), lr=1e-3),
            torch.optim.Adam([self.loss.log_alpha], lr=3e-4))
        self.updater = SoftUpdate(self.loss, tau=0.05)
        self.batch = batch

    def step(self) -> None:
        out = self.loss(self.batch.clone(False))
        (out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]).sum().backward()
        self.optim.step()
        self.optim.zero_grad(set_to_none=True)
        self.updater.step()


class RlshapeSAC:
    """rlshape's SAC path as ``ShapingSACStepper`` runs it: critic, actor (RL +
    demo states with a potential), temperature, soft update."""

    def __init__(self, obs_dim: int, act_dim: int, batch: TensorDict, *, potential=None,
                 demo_states: TensorDict | None = None, fused: bool = True) -> None:
        torch.manual_seed(0)
        spec = Bounded(-1.0, 1.0, (act_dim,))
        kwargs = dict(actor_network=make_sac_actor(obs_dim, spec, HIDDEN),
                      qvalue_network=make_critic(obs_dim, act_dim, HIDDEN),
                      loss_function="l2", num_qvalue_nets=2, action_spec=spec, fused=fused)
        self.loss = (FusedSACLoss(**kwargs) if potential is None
                     else PotentialShapingLoss(SACLoss, potential=potential, **kwargs))
        self.loss.make_value_estimator(gamma=0.95)
        self.optim_critic = make_adam(self.loss.qvalue_network_params.values(True, True), lr=1e-3)
        self.optim_actor = make_adam(self.loss.actor_network_params.values(True, True), lr=1e-3)
        self.optim_alpha = make_adam([self.loss.log_alpha], lr=3e-4)
        self.updater = RlshapeSoftUpdate(self.loss, tau=0.05)
        self.batch = batch
        self.actor_batch = (batch if demo_states is None
                            else actor_states(batch, demo_states, ["observation"]))

    def step(self) -> None:
        for optim, (value, meta) in ((self.optim_critic, self.loss.qvalue_v2_loss(self.batch)),):
            optim.zero_grad()
            value.backward()
            optim.step()
        loss_actor, meta = self.loss.actor_loss(self.actor_batch)
        self.optim_actor.zero_grad()
        loss_actor.backward()
        self.optim_actor.step()
        loss_alpha = self.loss.alpha_loss(meta["log_prob"]).mean()
        self.optim_alpha.zero_grad()
        loss_alpha.backward()
        self.optim_alpha.step()
        self.updater.step()


class PlainSAC:
    """A hand-written PyTorch SAC update (tanh-Gaussian actor, twin critics, α)."""

    def __init__(self, obs_dim: int, act_dim: int, batch: TensorDict) -> None:
        torch.manual_seed(0)
        self.actor, self.q1, self.q2 = (_mlp(obs_dim, 2 * act_dim), _mlp(obs_dim + act_dim, 1),
                                        _mlp(obs_dim + act_dim, 1))
        self.targets = [copy.deepcopy(m).requires_grad_(False) for m in (self.q1, self.q2)]
        self.log_alpha = torch.zeros((), requires_grad=True)
        self.optim_actor = torch.optim.Adam(self.actor.parameters(), lr=1e-3)
        self.optim_critic = torch.optim.Adam([*self.q1.parameters(), *self.q2.parameters()], lr=1e-3)
        self.optim_alpha = torch.optim.Adam([self.log_alpha], lr=3e-4)
        self.s, self.a = batch["observation"], batch["action"]
        self.r, self.s2 = batch["next", "reward"], batch["next", "observation"]
        self.notdone = 1 - batch["next", "terminated"].float()
        self.target_entropy = -float(act_dim)

    def _sample(self, s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        loc, scale = self.actor(s).chunk(2, -1)
        scale = nn.functional.softplus(scale + math.log(math.e - 1)) + 1e-4
        u = loc + scale * torch.randn_like(loc)
        a = u.tanh()
        log_p = (-0.5 * ((u - loc) / scale).pow(2) - scale.log() - 0.5 * math.log(2 * math.pi)
                 - 2 * (math.log(2) - u - nn.functional.softplus(-2 * u))).sum(-1, keepdim=True)
        return a, log_p

    def step(self) -> None:
        alpha = self.log_alpha.exp().detach()
        with torch.no_grad():
            a2, logp2 = self._sample(self.s2)
            x2 = torch.cat([self.s2, a2], -1)
            y = self.r + 0.95 * self.notdone * (torch.min(*(q(x2) for q in self.targets)) - alpha * logp2)
        x = torch.cat([self.s, self.a], -1)
        q_loss = (self.q1(x) - y).pow(2).mean() + (self.q2(x) - y).pow(2).mean()
        self.optim_critic.zero_grad()
        q_loss.backward()
        self.optim_critic.step()
        a, logp = self._sample(self.s)
        xa = torch.cat([self.s, a], -1)
        actor_loss = (alpha * logp - torch.min(self.q1(xa), self.q2(xa))).mean()
        self.optim_actor.zero_grad()
        actor_loss.backward()
        self.optim_actor.step()
        alpha_loss = -(self.log_alpha * (logp.detach() + self.target_entropy)).mean()
        self.optim_alpha.zero_grad()
        alpha_loss.backward()
        self.optim_alpha.step()
        with torch.no_grad():
            for net, tgt in zip((self.q1, self.q2), self.targets):
                torch._foreach_lerp_(list(tgt.parameters()), list(net.parameters()), 0.05)
