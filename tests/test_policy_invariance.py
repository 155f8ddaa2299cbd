"""Policy invariance (eq 3.20-3.21): a misleading potential does not move the optimum.

A one-step continuous bandit, s ~ U[-1, 1], reward r(s, a) = -(a - s/2)^2 and the
episode terminates, so Q*(s, a) = r(s, a) and the optimal action is a* = s/2. The
potential Φ(s, a) = 2·a (+0.5·s) pulls the actor towards a = 1 everywhere. TD3 with
PotentialShapingLoss learns Q̃ = Q* − Φ, and its actor maximises Q̃ + Φ = Q*: it must
still land on a* = s/2. Without the −Φ(s, a) correction of eq 4.5 (shaping the
actor only), the same potential drags the actor to the boundary.
"""
from __future__ import annotations

import torch
from tensordict import TensorDict
from torchrl.data import Bounded
from torchrl.objectives import SoftUpdate, TD3Loss

from rlshape.models import make_critic, make_td3_actor
from rlshape.objectives import PotentialShapingLoss

from helpers import linear_potential

SPEC = Bounded(-1.0, 1.0, (1,))


def bandit_batch(n: int, g: torch.Generator) -> TensorDict:
    s = torch.rand(n, 1, generator=g) * 2 - 1
    a = torch.rand(n, 1, generator=g) * 2 - 1
    done = torch.ones(n, 1, dtype=torch.bool)
    return TensorDict({
        "observation": s, "action": a,
        "next": {"observation": s.clone(), "reward": -(a - s / 2) ** 2,
                 "done": done, "terminated": done.clone(), "truncated": ~done},
    }, [n])


def train(loss, actor_loss_fn, steps: int = 1000, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    optim_c = torch.optim.Adam(loss.qvalue_network_params.values(True, True), lr=3e-3)
    optim_a = torch.optim.Adam(loss.actor_network_params.values(True, True), lr=3e-3)
    updater = SoftUpdate(loss, tau=0.1)
    for i in range(steps):
        batch = bandit_batch(128, g)
        lq, _ = loss.value_loss(batch)
        optim_c.zero_grad()
        lq.backward()
        optim_c.step()
        if i % 2 == 0:
            la = actor_loss_fn(batch)
            optim_a.zero_grad()
            la.backward()
            optim_a.step()
            updater.step()
    s = torch.linspace(-0.9, 0.9, 19).unsqueeze(-1)
    with torch.no_grad():
        return loss.actor_network(TensorDict({"observation": s}, [19]))["action"] - s / 2


def make(shaped: bool):
    torch.manual_seed(0)
    kwargs = dict(actor_network=make_td3_actor(1, SPEC, (32, 32)),
                  qvalue_network=make_critic(1, 1, (32, 32)), action_spec=SPEC,
                  loss_function="l2")
    potential = linear_potential([0.5, 2.0])  # Φ = 0.5 s + 2 a: "always push right"
    loss = (PotentialShapingLoss(TD3Loss, potential=potential, **kwargs) if shaped
            else TD3Loss(**kwargs))
    loss.make_value_estimator(gamma=0.9)
    return loss, potential


def test_misleading_potential_keeps_the_optimal_action():
    loss, _ = make(shaped=True)
    error = train(loss, lambda b: loss.actor_loss(b)[0])
    assert error.abs().mean() < 0.08 and error.abs().max() < 0.25, error.squeeze()


def test_the_same_potential_without_the_shaped_critic_biases_the_policy():
    loss, potential = make(shaped=False)

    def biased_actor_loss(batch):  # −(Q(s,π) + Φ(s,π)) with Q learned on r alone
        td = loss.actor_network(batch.select("observation").clone())
        with loss.qvalue_network_params[0].to_module(loss.qvalue_network):
            q = loss.qvalue_network(td.clone())["state_action_value"]
        return -(q + potential(td)["potential"]).mean()

    error = train(loss, biased_actor_loss)
    assert error.mean() > 0.3, error.squeeze()  # pulled towards a = 1
