"""The demos' discounted returns as a lower bound on the TD3 target
(rlshape.data.returns, FusedTD3.set_return_bound), checked by hand."""
from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.objectives import TD3Loss

from rlshape.data import RETURN_BOUND_KEY, ShapingReplay, discounted_returns
from rlshape.objectives import FusedTD3Loss, PotentialShapingLoss

from helpers import linear_potential
from test_torchrl_parity import ACT, OBS, SPEC, make_data, make_nets


def _episodes(shuffle: bool = True) -> TensorDict:
    # episode 0: rewards -1, -1, 0, 0, truncated after its 4th step; episode 1: -1, 0,
    # terminated at its 2nd step
    episode = torch.tensor([0, 0, 0, 0, 1, 1])
    step = torch.tensor([0, 1, 2, 3, 0, 1])
    reward = torch.tensor([-1.0, -1.0, 0.0, 0.0, -1.0, 0.0]).unsqueeze(-1)
    terminated = torch.tensor([0, 0, 0, 0, 0, 1], dtype=torch.bool).unsqueeze(-1)
    done = torch.tensor([0, 0, 0, 1, 0, 1], dtype=torch.bool).unsqueeze(-1)
    td = TensorDict({"episode": episode, "step": step,
                     "observation": torch.randn(6, OBS), "action": torch.rand(6, ACT) * 2 - 1,
                     "next": {"reward": reward, "terminated": terminated, "done": done,
                              "observation": torch.randn(6, OBS)}}, [6])
    return td[torch.tensor([3, 5, 0, 2, 4, 1])] if shuffle else td


# γ = 0.5, tail −2: G3 = 0 + 0.5·(−2) = −1, G2 = 0 + 0.5·G3 = −0.5,
# G1 = −1 + 0.5·G2 = −1.25, G0 = −1 + 0.5·G1 = −1.625; episode 1: G1 = 0 (terminated),
# G0 = −1 + 0.5·0 = −1
EXPECTED = torch.tensor([-1.625, -1.25, -0.5, -1.0, -1.0, 0.0])


def test_discounted_returns_by_hand_in_any_row_order():
    td = _episodes(shuffle=False)
    torch.testing.assert_close(discounted_returns(td, 0.5, tail_value=-2.0).squeeze(-1), EXPECTED)
    shuffled = _episodes(shuffle=True)
    out = discounted_returns(shuffled, 0.5, tail_value=-2.0).squeeze(-1)
    torch.testing.assert_close(out, EXPECTED[torch.tensor([3, 5, 0, 2, 4, 1])])
    # without episode ids: rows in order, an episode ends at done
    plain = td.exclude("episode", "step")
    torch.testing.assert_close(discounted_returns(plain, 0.5, tail_value=-2.0).squeeze(-1),
                               EXPECTED)
    # every return is a lower bound on Q* whenever each reward is >= r_min = -1:
    # >= the worst case -1/(1-γ) = -2
    assert bool((out >= -2.0).all())


def test_discounted_returns_refuses_bad_input():
    td = _episodes()
    with pytest.raises(ValueError, match="gamma=1.0 must be in"):
        discounted_returns(td, 1.0, tail_value=-2.0)
    with pytest.raises(ValueError, match="non-empty 1-D batch"):
        discounted_returns(td[:0], 0.5, tail_value=-2.0)
    bad = td.clone()
    bad["next", "reward"][0] = float("nan")
    with pytest.raises(ValueError, match="NaN or inf"):
        discounted_returns(bad, 0.5, tail_value=-2.0)


@pytest.mark.parametrize("shaped", [True, False], ids=["shaped", "stock"])
def test_target_is_raised_to_the_bound_and_nowhere_else(shaped):
    actor, critic = make_nets("td3")
    kw = dict(actor_network=actor, qvalue_network=critic, action_spec=SPEC,
              loss_function="l2", num_qvalue_nets=2)
    loss = (PotentialShapingLoss(TD3Loss, potential=linear_potential([0.2] * (OBS + ACT)),
                                 scale=0.5, **kw) if shaped else FusedTD3Loss(**kw))
    loss.make_value_estimator(gamma=0.9)
    data = make_data((16,))
    torch.manual_seed(0)
    plain_loss, plain = loss.value_loss(data.clone())
    target = plain["target_value"]
    bound = target.clone()
    bound[:8] += 1.0  # above the TD target on 8 rows, below it on the others
    bound[8:] -= 1.0
    data.set(RETURN_BOUND_KEY, bound.unsqueeze(-1))
    loss.set_return_bound(RETURN_BOUND_KEY)
    torch.manual_seed(0)
    bounded_loss, meta = loss.value_loss(data.clone())
    torch.testing.assert_close(meta["target_value"], torch.maximum(target, bound))
    assert bounded_loss.item() != pytest.approx(plain_loss.item())
    torch.manual_seed(0)  # a batch without the entry: TD3's own target
    torch.testing.assert_close(loss.value_loss(data.exclude(RETURN_BOUND_KEY))[1]["target_value"],
                               target)
    loss.set_return_bound(None)
    torch.manual_seed(0)
    torch.testing.assert_close(loss.value_loss(data.clone())[1]["target_value"], target)


def test_shaping_replay_carries_the_bound_in_every_critic_row():
    demos = _episodes()
    replay = ShapingReplay(100, 16, gamma=0.5, demos=demos, demo_batch_size=4,
                           demo_critic_fraction=0.5, return_floor=-2.0)
    rl = make_data((10,)).exclude("next").update({"next": {
        "observation": torch.randn(10, OBS), "reward": -torch.ones(10, 1),
        "done": torch.zeros(10, 1, dtype=torch.bool),
        "terminated": torch.zeros(10, 1, dtype=torch.bool)}})
    replay.extend(rl)
    batch = replay.sample_critic()
    assert RETURN_BOUND_KEY in batch.keys() and batch.shape == (16,)
    bound = batch[RETURN_BOUND_KEY].squeeze(-1)
    rl_rows, demo_rows = bound[:8], bound[8:]
    assert bool((rl_rows == -2.0).all())  # RL transitions: the trivial floor
    assert set(demo_rows.tolist()) <= set(EXPECTED.tolist())
    plain = ShapingReplay(100, 16, gamma=0.5, demos=demos, demo_batch_size=4,
                          demo_critic_fraction=0.5)
    plain.extend(rl)
    assert RETURN_BOUND_KEY not in plain.sample_critic().keys()

