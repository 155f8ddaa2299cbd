"""n-step targets (eq 4.12) by hand, the terminal-inside-window fix, demo buffer."""
from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded
from torchrl.envs.transforms import MultiStepTransform
from torchrl.objectives import TD3Loss

from rlshape.data import (
    ShapingReplay,
    TerminalAwareMultiStep,
    make_demo_buffer,
    make_replay_buffer,
    mix_batches,
)
from rlshape.objectives import PotentialShapingLoss

from helpers import linear_potential, scaled_actor, zero_critic

GAMMA = 0.5


def episode_data(T=8, end=4, terminated=True):
    """One trajectory of T steps, the episode ending at step ``end``; r_t = t + 1."""
    done = torch.zeros(T, 1, dtype=torch.bool)
    done[end] = True
    term = done.clone() if terminated else torch.zeros_like(done)
    return TensorDict({
        "observation": torch.arange(T).float().unsqueeze(-1).expand(T, 2).clone(),
        "action": torch.zeros(T, 2),
        "next": {
            "observation": torch.arange(1, T + 1).float().unsqueeze(-1).expand(T, 2).clone(),
            "reward": torch.arange(1.0, T + 1).unsqueeze(-1),
            "done": done, "terminated": term, "truncated": done & ~term,
        },
    }, [T])


def nstep_rb(n, transform_cls=TerminalAwareMultiStep):
    rb = make_replay_buffer(100, 4, transform=transform_cls(n, GAMMA))
    rb.extend(episode_data())
    return rb[:]


def test_discounted_sums_and_bootstrap_states_by_hand():
    d = nstep_rb(3)
    # windows: t=0: r1 + γ r2 + γ² r3 = 1 + 1 + 0.75; t=2 stops at the terminal step 4
    expected_reward = [1 + 0.5 * 2 + 0.25 * 3, 2 + 0.5 * 3 + 0.25 * 4,
                       3 + 0.5 * 4 + 0.25 * 5, 4 + 0.5 * 5, 5.0]
    torch.testing.assert_close(d["next", "reward"].squeeze(-1), torch.tensor(expected_reward))
    assert d["steps_to_next_obs"].squeeze(-1).tolist() == [3, 3, 3, 2, 1]
    assert d["next", "observation"][:, 0].tolist() == [3.0, 4.0, 5.0, 5.0, 5.0]


def test_terminal_inside_the_window_stops_bootstrapping():
    fixed = nstep_rb(3)
    assert fixed["next", "terminated"].squeeze(-1).tolist() == [False, False, True, True, True]
    stock = nstep_rb(3, MultiStepTransform)  # the TorchRL bug this class fixes
    assert stock["next", "terminated"].squeeze(-1).tolist() == [False, False, False, False, True]


def test_batched_extend_stores_one_row_per_transition():
    """A [B, T] batch (B envs, time last) gives B·(T − n) n-step rows, each equal to the
    row the same env's [T] trajectory gives alone."""
    single = nstep_rb(3)
    both = torch.stack([episode_data(), episode_data(end=6)], 0)  # [2, 8]
    rb = make_replay_buffer(100, 4, transform=TerminalAwareMultiStep(3, GAMMA))
    rb.extend(both)
    d = rb[:]
    assert d.shape == (2 * 5,)
    torch.testing.assert_close(d[:5]["next", "reward"], single["next", "reward"])
    replay = ShapingReplay(100, 8, gamma=GAMMA, nstep=3)
    replay.extend(both)
    assert len(replay) == 16 and len(replay.nstep_buffer) == 10
    assert replay.sample_critic().shape == (8,)


def test_truncation_inside_the_window_still_bootstraps():
    rb = make_replay_buffer(100, 4, transform=TerminalAwareMultiStep(3, GAMMA))
    rb.extend(episode_data(terminated=False))
    d = rb[:]
    assert d["next", "terminated"].squeeze(-1).tolist() == [False] * 5
    assert d["next", "done"].squeeze(-1).tolist() == [False, False, True, True, True]


def test_nstep_shaped_target_matches_eq_4_12():
    """ỹⁿ = Σ γ^i r − Φ(s_t,a_t) + γ^k (1 − term)(min Q̃' + Φ)(s_{t+k}, a')."""
    w, c = [0.2, -0.1, 0.3, 0.4], 0.5
    loss = PotentialShapingLoss(
        TD3Loss, actor_network=scaled_actor(0.5), qvalue_network=zero_critic(),
        potential=linear_potential(w, c), action_spec=Bounded(-1.0, 1.0, (2,)),
        policy_noise=0.0, noise_clip=0.0, loss_function="l2",
    )
    loss.make_value_estimator(gamma=GAMMA)
    batch = nstep_rb(3)
    _, meta = loss.value_loss(batch)

    def phi(s, a):
        return (torch.cat([s, a], -1) * torch.tensor(w)).sum(-1) + c

    s, a = batch["observation"], batch["action"]
    s_n = batch["next", "observation"]
    k = batch["steps_to_next_obs"].squeeze(-1).float()
    term = batch["next", "terminated"].squeeze(-1).float()
    y_n = (batch["next", "reward"].squeeze(-1) - phi(s, a)
           + GAMMA ** k * (1 - term) * phi(s_n, torch.tanh(0.5 * s_n)))
    torch.testing.assert_close(meta["target_value"] - phi(s, a), y_n)


def test_mix_batches_marks_one_step_and_keeps_common_keys():
    one = episode_data()[:4]
    n = nstep_rb(3)[:4]
    mixed = mix_batches(one, n)
    assert mixed.shape == (8,)
    assert mixed["steps_to_next_obs"][:4].eq(1).all()
    assert ("next", "original_reward") not in mixed.keys(True)


def test_demo_buffer_and_errors():
    demos = TensorDict({"observation": torch.randn(10, 2), "action": torch.randn(10, 2)}, [10])
    buf = make_demo_buffer(demos, 4)
    assert buf.sample().shape == (4,) and len(buf) == 10
    with pytest.raises(ValueError, match="empty"):
        make_demo_buffer(demos[:0], 4)
    with pytest.raises(ValueError, match="lack"):
        make_demo_buffer(demos.exclude("action"), 4)


def test_shaping_replay_actor_states_mix_rl_and_demo_states_and_cache_phi():
    demos = TensorDict({"observation": torch.full((10, 2), 7.0), "action": torch.zeros(10, 2)}, [10])
    potential = linear_potential([1.0, 0.0, 0.0, 0.0])
    replay = ShapingReplay(100, 8, gamma=GAMMA, nstep=3, demos=demos, demo_batch_size=5,
                           potential=potential)
    replay.extend(episode_data())
    batch = replay.sample_critic()
    assert batch.shape == (8,)
    torch.testing.assert_close(batch["potential"].squeeze(-1), batch["observation"][:, 0])
    states = replay.sample_actor(batch, ["observation"])
    assert states.shape == (13,)
    assert (states["observation"][8:] == 7.0).all()  # the demo states
    assert list(states.keys()) == ["observation"]
