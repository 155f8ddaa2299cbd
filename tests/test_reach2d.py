"""Reach-2D env (thesis §5.4) and its scripted experts."""
from __future__ import annotations

import pytest
import torch
from torchrl.envs.utils import check_env_specs

from rlshape.envs import TASK_NAMES, expert_demos, make_env


@pytest.mark.parametrize("batch_size", [(), (3,)])
def test_specs(batch_size):
    check_env_specs(make_env("reach2d", batch_size=batch_size))


def test_dynamics_reward_and_success_by_hand():
    env = make_env("reach2d", start_noise=0.0)  # the nominal start, no reset noise
    td = env.reset()
    torch.testing.assert_close(td["observation"], torch.tensor([-0.8, -0.8]))
    td["action"] = torch.tensor([3.0, -0.5])  # clipped to [-1, 1]
    out = env.step(td)["next"]
    torch.testing.assert_close(out["observation"], torch.tensor([-0.7, -0.85]))
    assert out["reward"].item() == -1.0 and not out["is_success"].item()


def test_optimal_expert_scores_minus_seven_in_eight_moves():
    demos = expert_demos("reach2d", 3)
    rewards = demos["next", "reward"].view(3, 20)
    assert rewards.sum(1).tolist() == [-7.0] * 3
    assert demos["next", "is_success"].view(3, 20)[:, 7:].all()  # stays in the goal set
    assert demos["next", "is_success"].view(3, 20)[:, :7].logical_not().all()
    fixed = expert_demos("reach2d", 1, start_noise=0.0)  # from (−0.8, −0.8) exactly
    torch.testing.assert_close(fixed["action"][:8], torch.ones(8, 2))


def test_suboptimal_expert_is_slower_and_noise_is_applied():
    sub = expert_demos("reach2d", 2, quality="suboptimal")
    assert (sub["next", "reward"].view(2, 20).sum(1) == -15.0).all()
    noisy = expert_demos("reach2d", 2, noise=0.1, seed=1)
    assert not torch.equal(noisy["action"], expert_demos("reach2d", 2)["action"])


def test_truncation_at_the_horizon():
    env = make_env("reach2d")
    rollout = env.rollout(50, break_when_any_done=True)
    assert rollout.shape == (20,)
    assert rollout["next", "truncated"][-1].item() and not rollout["next", "terminated"].any()


def test_bad_inputs():
    with pytest.raises(ValueError, match="unknown task name 'reach3d'"):
        make_env("reach3d")
    with pytest.raises(ValueError, match="quality"):
        expert_demos("reach2d", 2, quality="great")
    with pytest.raises(ValueError, match="num_episodes"):
        expert_demos("reach2d", 0)
    env = make_env("reach2d")
    td = env.reset()
    td["action"] = torch.tensor([float("nan"), 0.0])
    with pytest.raises(ValueError, match="non-finite"):
        env.step(td)
    assert "reach2d" in TASK_NAMES
