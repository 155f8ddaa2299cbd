"""Scale schedules (§4.4.5) and BC pre-training (eq 4.13, 4.14)."""
from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from rlshape.envs import expert_demos, make_env
from rlshape.models import make_sac_actor, make_td3_actor
from rlshape.objectives import bc_mse_loss, bc_nll_loss, pretrain_bc
from rlshape.schedules import ConstantSchedule, LinearDecaySchedule, make_schedule

from helpers import scaled_actor


def test_schedules():
    s = LinearDecaySchedule(2.0, start=10, window=20)
    assert [s(t) for t in (0, 10, 20, 30, 100)] == [2.0, 2.0, 1.0, 0.0, 0.0]
    assert make_schedule(3)(5) == 3.0 and make_schedule(None)(5) == 1.0
    assert make_schedule(lambda t: t / 10)(5) == 0.5
    assert isinstance(make_schedule(0.5), ConstantSchedule)
    with pytest.raises(ValueError, match="window"):
        LinearDecaySchedule(1.0, 0, 0)


def test_bc_losses_by_hand():
    td = TensorDict({"observation": torch.tensor([[1.0, -2.0]]), "action": torch.tensor([[0.1, 0.2]])}, [1])
    actor = scaled_actor(0.5)
    pred = torch.tanh(0.5 * torch.tensor([1.0, -2.0]))
    expected = ((pred - torch.tensor([0.1, 0.2])) ** 2).sum()  # eq 4.13
    torch.testing.assert_close(bc_mse_loss(actor, td), expected)
    sac = make_sac_actor(2, make_env("reach2d").action_spec, (8,))
    dist = sac.get_dist(td.exclude("action"))
    torch.testing.assert_close(bc_nll_loss(sac, td), -dist.log_prob(td["action"]).mean())  # eq 4.14


class _FixedTanhNormal:
    """A stand-in stochastic actor: π(·|s) = tanh(N(loc, scale)), the same for every state."""

    def __init__(self, loc, scale, low=-1.0, high=1.0):
        from torchrl.modules import TanhNormal

        self.loc, self.scale = loc, scale
        self.dist = lambda: TanhNormal(self.loc, self.scale, low=low, high=high, event_dims=1)

    def get_dist(self, td):
        return self.dist()


def test_beta_nll_by_hand():
    """β = 0 is eq 4.14 itself; β > 0 weights each dimension's NLL by sg(σ²ᵝ):
    at β = 1 the gradient in μ is (μ − atanh a), whatever σ (Seitzer et al.)."""
    td = TensorDict({"observation": torch.zeros(2, 3),
                     "action": torch.tensor([[0.5, -0.25], [0.0, 0.75]])}, [2])
    loc = torch.tensor([0.2, -0.1], requires_grad=True)
    scale = torch.tensor([0.5, 2.0], requires_grad=True)
    actor = _FixedTanhNormal(loc, scale)
    a = td["action"]
    u = torch.atanh(a)
    per_dim = (0.5 * ((u - loc) / scale) ** 2 + torch.log(scale) + 0.5 * torch.log(torch.tensor(2 * torch.pi))
               + torch.log(1 - a ** 2))  # −log N(atanh a; μ, σ) + log(1 − a²)
    torch.testing.assert_close(bc_nll_loss(actor, td), per_dim.sum(-1).mean())
    torch.testing.assert_close(bc_nll_loss(actor, td, beta=0.5),
                               (scale.detach() * per_dim).sum(-1).mean())
    loss = bc_nll_loss(actor, td, beta=1.0)
    grad_loc, grad_scale = torch.autograd.grad(loss, (loc, scale))
    torch.testing.assert_close(grad_loc, (loc - u).mean(0).detach())
    # ∂/∂σ of σ²·(−log N) with σ² held: σ²·(1/σ − (u−μ)²/σ³)
    expected = (scale ** 2 * (1 / scale - (u - loc) ** 2 / scale ** 3)).mean(0).detach()
    torch.testing.assert_close(grad_scale, expected)
    # a box other than [−1, 1]: the same terms on the rescaled action, plus log(half)
    boxed = _FixedTanhNormal(loc, scale, low=torch.tensor([0.0, -2.0]), high=torch.tensor([2.0, 2.0]))
    td2 = td.clone().set("action", torch.tensor([[1.5, -0.5], [1.0, 1.5]]))
    dist = boxed.get_dist(td2)
    torch.testing.assert_close(
        bc_nll_loss(boxed, td2, low=torch.tensor([0.0, -2.0]), high=torch.tensor([2.0, 2.0]), beta=1e-30),
        -dist.log_prob(td2["action"]).mean())
    with pytest.raises(ValueError, match="beta must be >= 0"):
        bc_nll_loss(actor, td, beta=-0.5)
    with pytest.raises(ValueError, match="nll_beta must be >= 0"):
        pretrain_bc(make_sac_actor(2, make_env("reach2d").action_spec, (8,)),
                    expert_demos("reach2d", 1), nll_beta=float("nan"), progress=False)


def test_bc_pretraining_clones_the_reach_expert():
    torch.manual_seed(0)
    demos = expert_demos("reach2d", 5)
    env = make_env("reach2d")
    actor = make_td3_actor(2, env.action_spec, (64, 64))
    history = pretrain_bc(actor, demos, epochs=150, batch_size=64, progress=False)
    assert history[-1] < 0.05 * history[0]
    with torch.no_grad():
        ret = env.rollout(20, actor)["next", "reward"].sum().item()
    assert ret == -7.0


def test_bc_nll_for_a_stochastic_actor_decreases():
    torch.manual_seed(0)
    demos = expert_demos("reach2d", 5)
    actor = make_sac_actor(2, make_env("reach2d").action_spec, (64, 64))
    history = pretrain_bc(actor, demos, epochs=40, batch_size=64, progress=False)
    assert history[-1] < history[0] - 1.0


def test_bc_bad_inputs():
    actor = scaled_actor()
    empty = TensorDict({"observation": torch.zeros(0, 2), "action": torch.zeros(0, 2)}, [0])
    with pytest.raises(ValueError, match="empty"):
        pretrain_bc(actor, empty, progress=False)
    nan = TensorDict({"observation": torch.full((3, 2), float("nan")), "action": torch.zeros(3, 2)}, [3])
    with pytest.raises(ValueError, match="NaN"):
        pretrain_bc(actor, nan, progress=False)
    with pytest.raises(ValueError, match="criterion"):
        pretrain_bc(actor, expert_demos("reach2d", 1), criterion="l1", progress=False)
