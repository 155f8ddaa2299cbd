"""PotentialShapingLoss against the thesis's equations 4.5-4.11, computed by hand."""
from __future__ import annotations

import pytest
import torch
from torchrl.data import Bounded
from torchrl.objectives import SACLoss, SoftUpdate, TD3Loss

from rlshape.data import add_potential
from rlshape.models import make_critic, make_sac_actor, make_td3_actor
from rlshape.objectives import PotentialShapingLoss
from rlshape.schedules import LinearDecaySchedule

from helpers import linear_potential, scaled_actor, transitions, zero_critic

W = [0.3, -0.2, 0.5, 0.1]  # Φ(s, a) = 0.3 s1 - 0.2 s2 + 0.5 a1 + 0.1 a2 + 0.25
C = 0.25
GAMMA = 0.9
SPEC = Bounded(-1.0, 1.0, (2,))


def phi(obs, act, k=1.0):
    w = torch.tensor(W)
    return k * ((torch.cat([obs, act], -1) * w).sum(-1) + C)


def td3_loss(scale=1.0, cache_key="potential"):
    loss = PotentialShapingLoss(
        TD3Loss, actor_network=scaled_actor(0.5), qvalue_network=zero_critic(),
        potential=linear_potential(W, C), action_spec=SPEC, policy_noise=0.0,
        noise_clip=0.0, loss_function="l2", num_qvalue_nets=2, scale=scale,
        cache_key=cache_key,
    )
    loss.make_value_estimator(gamma=GAMMA)
    return loss


@pytest.mark.parametrize("cached", [False, True])
@pytest.mark.parametrize("k", [1.0, 2.5])
def test_td3_critic_loss_matches_eq_4_5_4_6(cached, k):
    loss = td3_loss(scale=k)
    td = transitions()
    if cached:
        td = add_potential(loss.potential, td)
    loss_q, meta = loss.value_loss(td)
    s, a = td["observation"], td["action"]
    s2 = td["next", "observation"]
    r = td["next", "reward"].squeeze(-1)
    term = td["next", "terminated"].squeeze(-1).float()
    a2 = torch.tanh(0.5 * s2)  # target actor, no target noise
    # eq 4.5 with Q̃' = 0: ỹ = r − Φ(s,a) + γ(1 − term)·(0 + Φ(s',a'))
    y_tilde = r - phi(s, a, k) + GAMMA * (1 - term) * phi(s2, a2, k)
    expected = 2 * ((0.0 - y_tilde) ** 2).mean()  # eq 4.6, summed over the 2 critics
    torch.testing.assert_close(loss_q, expected)
    # the stock loss sees the total critic Q̃ + Φ: its target is ỹ + Φ(s,a)
    torch.testing.assert_close(meta["target_value"], y_tilde + phi(s, a, k))


def test_truncated_bootstraps_terminated_does_not():
    loss = td3_loss()
    td = transitions()
    _, meta = loss.value_loss(td)
    target = meta["target_value"]
    r = td["next", "reward"].squeeze(-1)
    # row 1 is terminated: target is r alone (total critic value: ỹ + Φ(s,a) = r)
    torch.testing.assert_close(target[1], r[1])
    # row 2 is truncated: it bootstraps from Φ(s', a')
    a2 = torch.tanh(0.5 * td["next", "observation"][2])
    torch.testing.assert_close(target[2], r[2] + GAMMA * phi(td["next", "observation"][2], a2))


def test_td3_actor_loss_matches_eq_4_7():
    loss = td3_loss(scale=1.5)
    td = transitions()
    loss_a, _ = loss.actor_loss(add_potential(loss.potential, td))  # the cache must be ignored
    s = td["observation"]
    expected = -(0.0 + phi(s, torch.tanh(0.5 * s), 1.5)).mean()
    torch.testing.assert_close(loss_a, expected)
    loss_a.backward()
    grad = loss.actor_network_params["module", "m"].grad
    # d/dm of -mean(Φ(s, tanh(m s))) = -mean(Σ_j w_a_j · s_j · (1 - tanh²(m s_j)))
    w_a = torch.tensor(W[2:])
    expected_grad = -(1.5 * w_a * s * (1 - torch.tanh(0.5 * s) ** 2)).sum(-1).mean()
    torch.testing.assert_close(grad, expected_grad)


def test_forward_has_the_base_loss_keys():
    loss = td3_loss()
    out = loss(transitions())
    stock = TD3Loss(actor_network=scaled_actor(), qvalue_network=zero_critic(), action_spec=SPEC)
    stock.make_value_estimator(gamma=GAMMA)
    assert set(out.keys()) == set(stock(transitions()).keys())
    assert isinstance(loss, TD3Loss) and isinstance(loss, PotentialShapingLoss)


def test_time_varying_scale_is_read_at_each_call():
    schedule = LinearDecaySchedule(1.0, start=100, window=100)
    loss = td3_loss(scale=schedule)
    td = transitions()
    s = td["observation"]
    for step, k in [(0, 1.0), (150, 0.5), (250, 0.0)]:
        loss.set_step(step)
        assert loss.scale == pytest.approx(k)
        loss_a, _ = loss.actor_loss(td)
        torch.testing.assert_close(loss_a, -phi(s, torch.tanh(0.5 * s), k).mean())


def test_potential_is_untouched_by_the_loss_and_its_optimizer():
    torch.manual_seed(0)
    obs_dim, act_dim = 3, 2
    spec = Bounded(-1.0, 1.0, (act_dim,))
    potential = linear_potential([0.1, 0.2, -0.3, 0.4, 0.5], 0.1)
    probe = transitions(32, seed=1, obs_dim=obs_dim, act_dim=act_dim)
    before = potential(probe.clone())["potential"].clone()
    state_before = {k: v.clone() for k, v in potential.state_dict().items()}
    loss = PotentialShapingLoss(
        TD3Loss, actor_network=make_td3_actor(obs_dim, spec, (32, 32)),
        qvalue_network=make_critic(obs_dim, act_dim, (32, 32)), potential=potential,
        action_spec=spec, num_qvalue_nets=2,
    )
    loss.make_value_estimator(gamma=0.95)
    assert not any(p is q for p in loss.parameters() for q in potential.parameters())
    assert all(not k.startswith("potential") for k, _ in loss.named_parameters())
    optim = torch.optim.Adam(loss.parameters(), lr=1e-2, weight_decay=1e-2)
    updater = SoftUpdate(loss, tau=0.5)
    for i in range(50):
        out = loss(transitions(32, seed=i, obs_dim=obs_dim, act_dim=act_dim))
        optim.zero_grad()
        (out["loss_actor"] + out["loss_qvalue"]).backward()
        optim.step()
        updater.step()
    after = potential(probe.clone())["potential"]
    assert torch.equal(before, after)
    for k, v in potential.state_dict().items():
        assert torch.equal(v, state_before[k])
        assert not v.requires_grad


def test_phi_once_for_all_critic_copies_gives_the_same_losses():
    """The once-outside-vmap evaluation equals evaluating Φ inside every copy."""
    torch.manual_seed(0)
    spec = Bounded(-1.0, 1.0, (2,))
    actor, critic = make_td3_actor(2, spec, (16,)), make_critic(2, 2, (16,))
    loss = PotentialShapingLoss(TD3Loss, actor_network=actor, qvalue_network=critic,
                                potential=linear_potential(W, C), action_spec=spec)
    loss.make_value_estimator(gamma=GAMMA)
    td = transitions(16)
    torch.manual_seed(1)
    fast = loss(td.clone())
    # drop the wrappers: ShapedQValue then evaluates Φ inside the vmap
    for name in ("_vmap_qvalue_network00",):
        object.__setattr__(loss, name, loss.__dict__[name].fn)
    torch.manual_seed(1)
    slow = loss(td.clone())
    for key in ("loss_actor", "loss_qvalue"):
        torch.testing.assert_close(fast[key], slow[key])


def test_freezes_a_trainable_potential_and_rejects_a_non_loss_class():
    potential = linear_potential(W, C)
    potential.module.w.requires_grad_(True)
    potential.train()
    with pytest.warns(UserWarning, match="freezes"):
        PotentialShapingLoss(TD3Loss, actor_network=scaled_actor(), qvalue_network=zero_critic(),
                             potential=potential, action_spec=SPEC)
    assert not potential.module.w.requires_grad and not potential.training
    with pytest.raises(TypeError, match="TorchRL loss class"):
        PotentialShapingLoss(object, actor_network=scaled_actor(), qvalue_network=zero_critic(),
                             potential=linear_potential(W, C))


class _TotalCritic(torch.nn.Module):
    """Q̃ + Φ written out by hand (Φ's weights as a buffer), for the SAC identity."""

    def __init__(self, critic_module, k):
        super().__init__()
        self.critic = critic_module
        self.register_buffer("w", torch.tensor(W))
        self.k = k

    def forward(self, observation, action):
        x = torch.cat([observation, action], -1)
        return self.critic(observation, action) + self.k * ((x * self.w).sum(-1, keepdim=True) + C)


@pytest.mark.parametrize("k", [1.0, 3.0])
def test_sac_shaped_losses_equal_sac_on_the_total_critic(k):
    """eq 4.8-4.11: shaped SAC is stock SAC on Q̃ + Φ, with the entropy term."""
    from tensordict.nn import TensorDictModule

    torch.manual_seed(0)
    spec = Bounded(-1.0, 1.0, (2,))
    actor = make_sac_actor(2, spec, (16,))
    critic = make_critic(2, 2, (16,))
    shaped = PotentialShapingLoss(SACLoss, actor_network=actor, qvalue_network=critic,
                                  potential=linear_potential(W, C), scale=k,
                                  alpha_init=0.3, fixed_alpha=True)
    total = TensorDictModule(_TotalCritic(critic.module, k), ["observation", "action"],
                             ["state_action_value"])
    stock = SACLoss(actor_network=actor, qvalue_network=total, alpha_init=0.3, fixed_alpha=True)
    # same critic weights in both (stock re-samples copies when it expands them)
    stock.qvalue_network_params.update(_as_total(shaped.qvalue_network_params))
    stock.target_qvalue_network_params.update(_as_total(shaped.target_qvalue_network_params))
    for loss in (shaped, stock):
        loss.make_value_estimator(gamma=GAMMA)
    td = transitions(8)
    torch.manual_seed(3)
    out_shaped = shaped(add_potential(shaped.potential, td.clone()))
    torch.manual_seed(3)
    out_stock = stock(td.clone())
    for key in ("loss_actor", "loss_qvalue", "loss_alpha"):
        torch.testing.assert_close(out_shaped[key], out_stock[key])


def _as_total(params):
    """ShapedQValue's params live under ``critic.module``; _TotalCritic's under ``module.critic``."""
    from tensordict import TensorDict

    inner = params["critic", "module"]
    return TensorDict({"module": {"critic": inner.to_dict()}}, batch_size=params.batch_size)


@pytest.mark.parametrize("q_filter", [False, True])
def test_td3_bc_hybrid_matches_eq_5_1(q_filter):
    from tensordict import TensorDict

    from rlshape.objectives import td3_bc_actor_loss

    stock = TD3Loss(actor_network=scaled_actor(0.5), qvalue_network=zero_critic(),
                    action_spec=SPEC, loss_function="l2")
    # critic Q(s, a) = a1: the filter keeps demo pairs whose a1 beats π(s)_1
    for copy in range(2):
        stock.qvalue_network_params["module", "lin", "weight"].data[copy] = torch.tensor([[0.0, 0.0, 1.0, 0.0]])
    states = transitions(4)
    demo_s = torch.tensor([[0.5, 0.5], [-0.5, 0.2], [0.9, -0.9]])
    demo_a = torch.tensor([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0]])
    demos = TensorDict({"observation": demo_s, "action": demo_a}, [3])
    out, meta = td3_bc_actor_loss(stock, states, demos, bc_lambda=0.1, q_filter=q_filter)
    pi_states = torch.tanh(0.5 * states["observation"])
    j_td3 = -pi_states[:, 0].mean()
    pi_demo = torch.tanh(0.5 * demo_s)
    err = ((pi_demo - demo_a) ** 2).sum(-1)
    if q_filter:
        err = err * (demo_a[:, 0] > pi_demo[:, 0]).float()
    torch.testing.assert_close(out, 0.1 * j_td3 + err.mean())
    # π(s_d)_1 = tanh(0.25), tanh(-0.25), tanh(0.45): only the first demo's a1 = 1 beats it
    assert meta["q_filter_fraction"].item() == pytest.approx(1 / 3 if q_filter else 1.0)
