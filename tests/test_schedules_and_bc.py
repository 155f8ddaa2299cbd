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
