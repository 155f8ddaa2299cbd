"""The learning-system fixes of the PegInsertion-2D collapse: demo
variety, push-away demos, success = reach and stay, n-step clearing, BC early
stopping, normaliser floors, smoothed potentials with an automatic b, run-folder
resume helpers and the actor diagnostics."""
from __future__ import annotations

import json
import math

import pytest
import torch
from tensordict import TensorDict

from rlshape.data import ShapingReplay
from rlshape.envs import expert_demos
from rlshape.envs.peg import START_2D, START_NOISE
from rlshape.evaluation import reached_and_stayed
from rlshape.models import make_critic, make_td3_actor
from rlshape.objectives import PotentialShapingLoss, actor_diagnostics, pretrain_bc
from rlshape.potentials import FlowPotential
from rlshape.potentials.base import InputNormalizer
from rlshape.runs import RunRecorder, clear_partial_run, finished_summary
from torchrl.data import Bounded
from torchrl.objectives import TD3Loss


# -- success: reach the goal set and stay there until the end (§5.2) ------------
@pytest.mark.parametrize("flags, expected", [
    ([0, 0, 1, 1], True),     # reached, stayed
    ([0, 1, 0, 1], False),    # left the goal set after reaching it
    ([0, 0, 0, 0], False),    # never reached
    ([1, 1, 1, 0], False),    # left at the very end
    ([0, 0, 0, 1], True),
])
def test_reached_and_stayed(flags, expected):
    assert reached_and_stayed(torch.tensor(flags, dtype=torch.bool).unsqueeze(-1)) is expected


# -- demonstrations ---------------------------------------------------------------
def test_reach2d_demo_episodes_differ_by_default():
    demos = expert_demos("reach2d", 6, quality="optimal", seed=0)
    starts = demos["observation"][demos["step"] == 0]
    assert starts.shape[0] == 6
    assert torch.unique(starts, dim=0).shape[0] == 6          # start noise is on
    assert (starts + 0.8).abs().max() <= 0.02 + 1e-6           # ±0.02 around (−0.8, −0.8)
    returns = torch.zeros(6).index_add_(0, demos["episode"], demos["next", "reward"].reshape(-1))
    assert torch.all(returns == -7.0)                          # the optimum is still −7


@pytest.mark.parametrize("quality", ["suboptimal", "suboptimal-lift", "optimal"])
def test_peg2d_demos_differ_and_push_away(quality):
    demos = expert_demos("peg2d", 12, quality=quality, seed=0)
    episodes = demos["episode"].unique()
    assert episodes.numel() == 12
    first = torch.stack([demos["observation"][demos["episode"] == e][0] for e in episodes])
    assert torch.unique(first[:, [0, 2]], dim=0).shape[0] == 12  # no two episodes alike
    # push-away pairs: episodes whose first kept step is not step 0 (their optimal
    # prefix is dropped); they sit low, near the optimal path, and point up
    starts = torch.stack([demos["step"][demos["episode"] == e][0] for e in episodes])
    pushed = episodes[starts > 0]
    if quality == "suboptimal":
        assert pushed.numel() >= 1
        for e in pushed:
            pair = demos[(demos["episode"] == e)][0]
            assert pair["action"][2] > 0.9                     # straight up
            assert pair["action"][0].abs() < 0.1               # not across
            assert pair["observation"][0] > START_2D[0] + START_NOISE  # on the way to the hole
    else:
        assert pushed.numel() == 0
    assert "demo_keep" not in demos.keys()


def test_unknown_quality_names_the_options():
    with pytest.raises(ValueError, match="suboptimal-lift"):
        expert_demos("peg2d", 1, quality="bad")
    with pytest.raises(ValueError, match="reach2d"):
        expert_demos("reach2d", 1, quality="suboptimal-lift")


# -- n-step buffer cleared once per epoch (Algorithm 2 line 23) ----------------------
def test_clear_nstep_empties_only_the_nstep_buffer():
    replay = ShapingReplay(100, 8, gamma=0.9, nstep=3, nstep_capacity=100)
    T = 6
    data = TensorDict({
        "observation": torch.randn(T, 2), "action": torch.randn(T, 2),
        "next": TensorDict({"observation": torch.randn(T, 2), "reward": -torch.ones(T, 1),
                            "done": torch.zeros(T, 1, dtype=torch.bool),
                            "terminated": torch.zeros(T, 1, dtype=torch.bool),
                            "truncated": torch.zeros(T, 1, dtype=torch.bool)}, [T]),
    }, [T])
    replay.extend(data)
    assert len(replay.nstep_buffer) > 0
    replay.clear_nstep()
    assert len(replay.nstep_buffer) == 0 and len(replay) == T
    replay.extend(data)  # usable again after clearing
    assert len(replay.nstep_buffer) > 0
    ShapingReplay(10, 4, gamma=0.9).clear_nstep()  # no n-step buffer: a no-op


# -- BC pre-training with early stopping on held-out pairs ---------------------------
def test_pretrain_bc_early_stopping_restores_the_best_epoch():
    torch.manual_seed(0)
    spec = Bounded(-1.0, 1.0, shape=(2,))
    actor = make_td3_actor(2, spec, hidden=(32, 32))
    obs = torch.randn(64, 2)
    demos = TensorDict({"observation": obs, "action": torch.tanh(obs * 0.7)}, [64])
    history = pretrain_bc(actor, demos, epochs=3000, batch_size=16, val_fraction=0.25,
                          patience=5, progress=False)
    assert 5 < len(history) < 3000              # stopped early
    with torch.no_grad():
        err = (actor(demos.exclude("action"))["action"] - demos["action"]).pow(2).sum(-1).mean()
    assert err < 0.05
    with pytest.raises(ValueError, match="val_fraction"):
        pretrain_bc(actor, demos, epochs=1, val_fraction=1.0, progress=False)


# -- potential inputs: floors, smoothing, automatic b ---------------------------------
def test_input_normalizer_floors_the_spread():
    norm = InputNormalizer(2, 2, obs_std_floor=0.01, action_std_floor=0.1)
    obs = torch.stack([torch.linspace(0, 1, 11), torch.full((11,), 0.75) + 1e-4 * torch.randn(11)], -1)
    act = torch.stack([torch.linspace(-1, 1, 11), torch.zeros(11)], -1)
    norm.fit(obs, act)
    assert norm.obs_scale[1] == pytest.approx(0.01)   # a 0.1 mm sway is not a unit
    assert norm.act_scale[1] == pytest.approx(0.1)    # an unused action channel
    assert norm.obs_scale[0] == pytest.approx(obs[:, 0].std(unbiased=False).item())
    x = norm(torch.tensor([[0.5, 0.751]]), torch.tensor([[0.0, 0.2]]))
    assert x[0, 1].abs() < 0.2 and x[0, 3] == pytest.approx(2.0)  # not on the clip box


def test_smoothing_std_units():
    phi = FlowPotential(2, 2, action_smoothing=0.2, observation_smoothing=0.1,
                        hidden_features=(16, 16), num_transforms=1)
    phi.normalizer.act_scale.copy_(torch.tensor([0.5, 0.1]))
    torch.testing.assert_close(phi.smoothing_std(), torch.tensor([0.1, 0.1, 0.4, 2.0]))
    with pytest.raises(ValueError, match="smoothing"):
        FlowPotential(2, 2, action_smoothing=-1.0)


def _curve(phi, demos, sigma, gen):
    act = (demos["action"] + sigma * torch.randn(demos["action"].shape, generator=gen))
    act = act.requires_grad_(True)
    v = phi.potential(demos["observation"], act)
    (g,) = torch.autograd.grad(v.sum(), act)
    return v.mean().item(), (g.norm(dim=-1) < 1e-6).float().mean().item()


def test_smoothed_flow_with_auto_offset_keeps_a_slope_at_the_exploration_noise():
    """Eq 4.1 with the defaults: at σ = 0.2 (the exploration noise) Φ is below its
    value at the demos but not saturated at log b, and b sits offset_margin nats
    below the demos' median log-density."""
    torch.manual_seed(0)
    demos = expert_demos("reach2d", 20, quality="optimal", seed=0)
    phi = FlowPotential(2, 2, hidden_features=(64, 64), num_transforms=2)
    phi.fit(demos, epochs=60, progress=False, seed=0)
    x = phi.normalizer(demos["observation"], demos["action"])
    with torch.no_grad():
        median = phi.flow().log_prob(x).median()
    assert math.log(phi.offset) == pytest.approx(median.item() - phi.offset_margin, abs=1e-4)
    gen = torch.Generator().manual_seed(1)
    at_demo, _ = _curve(phi, demos, 0.0, gen)
    at_noise, flat = _curve(phi, demos, 0.2, gen)
    floor = math.log(phi.offset)
    assert at_demo > at_noise > floor + 1.0
    assert flat < 0.05
    # a fixed b of e^-5 (the thesis's original code) is still available
    fixed = FlowPotential(2, 2, offset=math.exp(-5), hidden_features=(16, 16), num_transforms=1)
    assert fixed.offset == pytest.approx(math.exp(-5))


# -- run folders: finished / partial ---------------------------------------------------
def test_finished_summary_and_clear_partial_run(tmp_path):
    assert finished_summary(tmp_path) is None
    rec = RunRecorder(tmp_path, {"a": 1}, backends=["csv"])
    rec.log_eval({"step": 0, "eval_success": 0.0, "eval_return": -5.0})
    rec.log_eval({"step": 10, "eval_success": 1.0, "eval_return": -1.0, "diag/x": 0.5})
    header = (tmp_path / "metrics.csv").read_text().splitlines()[0]
    assert header.endswith("diag/x")  # a column that appears later is kept
    clear_partial_run(tmp_path)  # no summary: the partial run is removed
    assert not (tmp_path / "metrics.csv").exists()
    rec = RunRecorder(tmp_path, {"a": 1}, backends=["csv"])
    rec.log_eval({"step": 0, "eval_success": 1.0, "eval_return": -1.0})
    rec.finish({"env_steps": 0})
    assert finished_summary(tmp_path)["final_eval_return"] == -1.0
    clear_partial_run(tmp_path)  # finished: untouched
    assert (tmp_path / "metrics.csv").exists()
    (tmp_path / "summary.json").write_text("{trunc")
    assert finished_summary(tmp_path) is None  # unreadable = not finished
    json.loads((tmp_path / "metrics.csv").read_text().count(",").__str__())


# -- the actor diagnostics -------------------------------------------------------------
def test_actor_diagnostics_measure_the_gradients_of_eq_4_7():
    """Φ = 2·a₀ (a linear potential): ‖∇ₐ k·Φ‖ = 2k exactly; drift = ‖π(s) − a_d‖."""
    from helpers import linear_potential

    torch.manual_seed(0)
    spec = Bounded(-1.0, 1.0, shape=(2,))
    actor, critic = make_td3_actor(3, spec, hidden=(16,)), make_critic(3, 2, hidden=(16,))
    phi = linear_potential([0, 0, 0, 2.0, 0])
    loss = PotentialShapingLoss(TD3Loss, actor_network=actor, qvalue_network=critic,
                                potential=phi, action_spec=spec, scale=1.5)
    states = TensorDict({"observation": torch.randn(32, 3)}, [32])
    demos = TensorDict({"observation": torch.randn(16, 3), "action": torch.zeros(16, 2)}, [16])
    d = actor_diagnostics(loss, actor, states, demos)
    assert d["rl/grad_phi"] == pytest.approx(3.0) and d["rl/flat_phi"] == 0.0
    with torch.no_grad():
        pi = actor(demos.exclude("action"))["action"]
    assert d["demo/drift"] == pytest.approx(pi.norm(dim=-1).mean().item(), rel=1e-5)
    assert d["demo/phi_demo_action"] == pytest.approx(0.0)
    stock = TD3Loss(actor_network=actor, qvalue_network=critic, action_spec=spec)
    plain = actor_diagnostics(stock, actor, states)
    assert "rl/grad_phi" not in plain and plain["rl/grad_q"] >= 0


# -- k from the Φ–σ² drop at the exploration noise --------------------------------------
class _Quadratic(torch.nn.Module):
    """Φ/k = −‖a‖² (2-d actions, 1-d states), with the ``potential(obs, act, scale)``
    method :func:`rlshape.potentials.auto_scale` reads."""
    observation_dim, action_dim, scale = 1, 2, 1.0

    def potential(self, obs, act, scale=None):
        out = -act.pow(2).sum(-1, keepdim=True)
        return out if scale is None else out * scale


class _Flat(_Quadratic):
    """Φ = 0 everywhere (it neither falls nor slopes), still differentiable in a."""

    def potential(self, obs, act, scale=None):
        return 0.0 * act.sum(-1, keepdim=True)


def _zero_action_demos() -> TensorDict:
    return TensorDict({"observation": torch.zeros(64, 1), "action": torch.zeros(64, 2)}, [64])


def test_auto_scale_sets_k_from_the_drop_at_the_exploration_noise():
    """Φ/k = −‖a‖² on demos with a = 0: Δ(σ) = E‖clip(σε)‖² ≈ 2σ² (2-d actions), so
    k = target / ((1 − γ)·2σ²)."""
    from rlshape.potentials import action_noise_drop, auto_scale

    phi, demos = _Quadratic(), _zero_action_demos()
    drop = action_noise_drop(phi, demos, 0.1, num_samples=20000)
    assert drop == pytest.approx(2 * 0.01, rel=0.05)
    k = auto_scale(phi, demos, exploration_noise=0.1, gamma=0.95, target=0.2, num_samples=20000)
    assert k == pytest.approx(0.2 / (0.05 * drop), rel=1e-6) and phi.scale == k

    with pytest.warns(UserWarning, match="does not fall"):
        assert auto_scale(_Flat(), demos, exploration_noise=0.1, gamma=0.95) == 1.0
    with pytest.raises(ValueError, match="gamma"):
        auto_scale(phi, demos, exploration_noise=0.1, gamma=1.0)


def test_auto_scale_gradient_rule_bounds_the_slope_at_the_exploration_noise():
    """Opt-in ``rule="gradient"``: k = c / G(σ), G the mean ‖∇ₐΦ/k‖. For Φ/k = −‖a‖² at
    a = 0: ∇ₐ = −2·clip(σε), so G = 2σ·E‖ε‖ = 2σ·√(π/2) for 2-d actions (χ₂ mean)."""
    import math

    from rlshape.potentials import action_noise_gradient, auto_scale

    phi, demos = _Quadratic(), _zero_action_demos()
    slope = action_noise_gradient(phi, demos, 0.1, num_samples=20000)
    assert slope == pytest.approx(2 * 0.1 * math.sqrt(math.pi / 2), rel=0.03)
    k = auto_scale(phi, demos, exploration_noise=0.1, gamma=0.95, rule="gradient",
                   gradient_target=0.5, num_samples=20000)
    assert k == pytest.approx(0.5 / slope, rel=1e-6) and phi.scale == k
    # a linear Φ/k = w·a has the same slope everywhere: k = c / ‖w‖ exactly
    class Linear(_Quadratic):
        def potential(self, obs, act, scale=None):
            return (act * torch.tensor([3.0, 4.0])).sum(-1, keepdim=True)

    assert auto_scale(Linear(), demos, exploration_noise=0.2, gamma=0.9,
                      rule="gradient") == pytest.approx(1.0 / 5.0)
    with pytest.warns(UserWarning, match="flat"):
        assert auto_scale(_Flat(), demos, exploration_noise=0.1, gamma=0.95,
                          rule="gradient") == 1.0
    with pytest.raises(ValueError, match="rule"):
        auto_scale(phi, demos, exploration_noise=0.1, gamma=0.95, rule="slope")
    with pytest.raises(ValueError, match="gradient_target"):
        auto_scale(phi, demos, exploration_noise=0.1, gamma=0.95, rule="gradient",
                   gradient_target=0.0)


# -- demo transitions in the critic batches (DDPGfD / RLPD style) -----------------------
def _transitions(n: int, reward: float) -> TensorDict:
    flags = torch.zeros(n, 1, dtype=torch.bool)
    return TensorDict({
        "observation": torch.randn(n, 2), "action": torch.randn(n, 2),
        "next": TensorDict({"observation": torch.randn(n, 2), "reward": torch.full((n, 1), reward),
                            "done": flags, "terminated": flags, "truncated": flags}, [n]),
    }, [n])


def test_demo_critic_fraction_mixes_demo_transitions_with_their_rewards():
    from helpers import linear_potential

    demos = _transitions(10, 0.0)  # demo rewards 0, RL rewards −1: the rows are told apart
    phi = linear_potential([1.0, 0, 0, 0])
    replay = ShapingReplay(100, 8, gamma=0.9, demos=demos, demo_critic_fraction=0.25,
                           potential=phi)
    replay.extend(_transitions(20, -1.0))
    batch = replay.sample_critic()
    assert batch.shape == (8,)
    assert int((batch["next", "reward"] == 0).sum()) == 2           # 25 % of 8
    torch.testing.assert_close(batch["potential"], batch["observation"][:, :1])  # Φ cached
    with pytest.raises(ValueError, match="needs demo transitions"):
        ShapingReplay(100, 8, gamma=0.9, demo_critic_fraction=0.5,
                      demos=demos.exclude(("next", "reward")))
    with pytest.raises(ValueError, match="demo_critic_fraction"):
        ShapingReplay(100, 8, gamma=0.9, demos=demos, demo_critic_fraction=1.0)


def test_layer_norm_critic_is_bounded_away_from_the_data():
    """make_critic(layer_norm=True): Linear → LayerNorm → ReLU per hidden layer, so its
    output stops growing with the input's scale (what keeps a BC-initialised actor
    from chasing the critic's extrapolation); the plain critic grows linearly."""
    torch.manual_seed(0)
    plain = make_critic(3, 2, hidden=(32, 32))
    normed = make_critic(3, 2, hidden=(32, 32), layer_norm=True)
    norms = [m for m in normed.module.modules() if isinstance(m, torch.nn.LayerNorm)]
    assert [m.normalized_shape for m in norms] == [(32,), (32,)]
    x = torch.randn(64, 5)

    def q(critic, scale):
        td = TensorDict({"observation": scale * x[:, :3], "action": scale * x[:, 3:]}, [64])
        return critic(td)["state_action_value"].abs().max().item()

    assert q(normed, 1e4) < 2 * q(normed, 1e2) + 1e-3      # bounded: scale-invariant far out
    assert q(plain, 1e4) > 50 * q(plain, 1e2)              # linear growth without it
    with pytest.raises(ValueError, match="hidden layer"):
        make_critic(3, 2, hidden=(), layer_norm=True)
