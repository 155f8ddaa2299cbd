"""Action proposals from a frozen BC actor (IBRL; rlshape.models.proposals).

Checked against the definitions directly, with the networks' own modules:
* acting: a = argmax over {π(s), π_ref(s)} of min_i (Q̃_i + k·Φ)(s, a);
* bootstrap: ỹ = r − k·Φ(s,a) + γ(1−term)·max(min_i Q'_tot,i(s', π'(s')+ε),
  min_i Q'_tot,i(s', π_ref(s'))) (eq 4.6 with the second candidate).
"""
from __future__ import annotations

import pytest
import torch
from omegaconf import OmegaConf
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.modules import MLP
from torchrl.objectives import TD3Loss

from rlshape.models import ProposalPolicy, ReferenceProposal
from rlshape.objectives import FusedTD3Loss, PotentialShapingLoss
from rlshape.runs import validate_config
from rlshape.trainers.options import critic_start, use_proposal
from rlshape.trainers.hooks import ReferenceProposalHook

from helpers import linear_potential, point_latest_at
from test_torchrl_parity import ACT, OBS, SPEC, make_data, make_nets

GAMMA, K = 0.9, 0.5
W_PHI = [0.3, -0.2, 0.1, 0.7, -0.4]


def shaped_loss(potential: bool = True):
    actor, critic = make_nets("td3")
    kw = dict(actor_network=actor, qvalue_network=critic, action_spec=SPEC,
              loss_function="l2", num_qvalue_nets=2, policy_noise=0.2, noise_clip=0.5)
    loss = (PotentialShapingLoss(TD3Loss, potential=linear_potential(W_PHI), scale=K, **kw)
            if potential else FusedTD3Loss(**kw))
    loss.make_value_estimator(gamma=GAMMA)
    assert loss.fused_plan() is not None
    return loss, actor, critic


def other_actor(seed: int = 5) -> TensorDictModule:
    torch.manual_seed(seed)
    return TensorDictModule(nn.Sequential(MLP(OBS, ACT, num_cells=[8]), nn.Tanh()),
                            ["observation"], ["action"])


def phi(obs, act):
    return (torch.cat([obs, act], -1) * torch.tensor(W_PHI)).sum(-1)


def min_q_total(loss, critic, params, obs, act, with_phi=True):
    """min_i (Q̃_i + k·Φ)(s, a) from the critic module itself, copy by copy."""
    values = []
    for i in range(loss.num_qvalue_nets):
        with params[i].to_module(critic):
            q = critic(TensorDict({"observation": obs, "action": act}, obs.shape[:1])).get(
                "state_action_value").squeeze(-1)
        values.append(q + (K * phi(obs, act) if with_phi else 0.0))
    return torch.stack(values).min(0)[0]


def test_reference_proposal_is_a_frozen_copy():
    actor = other_actor(1)
    ref = ReferenceProposal(actor)
    obs = torch.randn(7, OBS)
    expected = actor(TensorDict({"observation": obs}, [7])).get("action")
    torch.testing.assert_close(ref(obs), expected)
    assert not any(p.requires_grad for p in ref.parameters())
    with torch.no_grad():  # the actor moves on; the copy does not follow until copy_from
        for p in actor.parameters():
            p.add_(1.0)
    torch.testing.assert_close(ref(obs), expected)
    ref.copy_from(actor)
    torch.testing.assert_close(ref(obs), actor(TensorDict({"observation": obs}, [7])).get("action"))
    with pytest.raises(ValueError, match="one in_key"):
        ReferenceProposal(TensorDictModule(nn.Identity(), ["a", "b"], ["action"]))


@pytest.mark.parametrize("potential", [True, False], ids=["shaped", "stock"])
def test_action_values_are_the_min_over_copies_of_q_total(potential):
    loss, _, critic = shaped_loss(potential)
    qcritic = loss.qvalue_network.critic if potential else loss.qvalue_network
    params = loss.qvalue_network_params.get("critic") if potential else loss.qvalue_network_params
    obs, a1, a2 = torch.randn(9, OBS), torch.rand(9, ACT) * 2 - 1, torch.rand(9, ACT) * 2 - 1
    values = loss.action_values(TensorDict({"observation": obs}, [9]), [a1, a2])
    assert values.shape == (2, 9)
    for i, a in enumerate((a1, a2)):
        torch.testing.assert_close(values[i], min_q_total(loss, qcritic, params, obs, a, potential))


def test_bootstrap_takes_the_better_of_the_two_candidates():
    loss, actor, _ = shaped_loss()
    data = make_data((16,))
    torch.manual_seed(3)
    _, plain = loss.value_loss(data.clone())
    ref = ReferenceProposal(other_actor(8))  # wins on 11 of the 16 rows
    loss.set_bootstrap_proposal(ref)
    torch.manual_seed(3)  # the same target-policy noise
    _, meta = loss.value_loss(data.clone())

    critic = loss.qvalue_network.critic
    target = loss.target_qvalue_network_params.get("critic")
    next_obs = data["next", "observation"]
    ref_value = min_q_total(loss, critic, target, next_obs, ref(next_obs).clamp(-1, 1))
    next_value = torch.maximum(plain["next_state_value"], ref_value)
    torch.testing.assert_close(meta["next_state_value"], next_value)
    assert (ref_value > plain["next_state_value"]).any() and (ref_value < plain["next_state_value"]).any()
    # eq 4.6: ỹ = r − k·Φ(s,a) + γ(1−term)(min Q̃' + kΦ)(s', a*); the loss compares
    # Q̃ + kΦ(s,a) with ỹ + kΦ(s,a), which is the target it reports
    not_term = 1.0 - data["next", "terminated"].float().squeeze(-1)
    y_tilde = (data["next", "reward"].squeeze(-1) - K * phi(data["observation"], data["action"])
               + GAMMA * not_term * next_value)
    torch.testing.assert_close(meta["target_value"] - K * phi(data["observation"], data["action"]),
                               y_tilde)
    loss.set_bootstrap_proposal(None)
    torch.manual_seed(3)
    torch.testing.assert_close(loss.value_loss(data.clone())[1]["next_state_value"],
                               plain["next_state_value"])


@pytest.mark.parametrize("potential", [True, False], ids=["shaped", "stock"])
def test_cached_bootstrap_proposal_gives_the_same_target(potential):
    """π_ref(s') and Φ(s', π_ref(s')) stored with a transition (bootstrap_cache) give
    the value loss it computes without them; the cached Φ is unscaled (k_t at use)."""
    from rlshape.objectives.fused_td3 import NEXT_PROPOSAL_ACTION_KEY, NEXT_PROPOSAL_POTENTIAL_KEY

    loss, _, _ = shaped_loss(potential)
    ref = ReferenceProposal(other_actor(8))
    loss.set_bootstrap_proposal(ref)
    data = make_data((16,))
    cache = loss.bootstrap_cache(data)
    next_obs = data["next", "observation"]
    torch.testing.assert_close(cache[NEXT_PROPOSAL_ACTION_KEY], ref(next_obs).clamp(-1, 1))
    if potential:
        torch.testing.assert_close(cache[NEXT_PROPOSAL_POTENTIAL_KEY].squeeze(-1),
                                   phi(next_obs, cache[NEXT_PROPOSAL_ACTION_KEY]))
    else:
        assert NEXT_PROPOSAL_POTENTIAL_KEY not in cache
    torch.manual_seed(3)
    computed_loss, computed = loss.value_loss(data.clone())
    torch.manual_seed(3)
    cached_loss, cached = loss.value_loss(data.clone().update(cache))
    torch.testing.assert_close(cached["next_state_value"], computed["next_state_value"])
    torch.testing.assert_close(cached_loss, computed_loss)
    wrong = {k: v + 0.5 for k, v in cache.items()}  # the batch's entries are what is read
    torch.manual_seed(3)
    assert not torch.allclose(loss.value_loss(data.clone().update(wrong))[1]["next_state_value"],
                              computed["next_state_value"])
    loss.set_bootstrap_proposal(None)
    with pytest.raises(ValueError, match="bootstrap proposal"):
        loss.bootstrap_cache(data)


@pytest.mark.parametrize("nstep", [1, 3])
def test_replay_stores_the_bootstrap_cache_with_one_step_rows_only(nstep):
    """1-step rows and the demo transitions carry the cache; n-step rows (s' is n
    steps on) do not, so a mixed batch has none of it; rows stored without it
    (a resumed buffer) switch it off."""
    from rlshape.data import ShapingReplay
    from rlshape.objectives.fused_td3 import NEXT_PROPOSAL_ACTION_KEY, NEXT_PROPOSAL_POTENTIAL_KEY

    loss, _, _ = shaped_loss()
    loss.set_bootstrap_proposal(ReferenceProposal(other_actor(8)))
    demos = make_data((20,))
    replay = ShapingReplay(100, 8, gamma=GAMMA, nstep=nstep, nstep_capacity=50, demos=demos,
                           demo_batch_size=4, demo_critic_fraction=0.25)
    replay.set_bootstrap_cache(loss.bootstrap_cache)
    keys = {NEXT_PROPOSAL_ACTION_KEY, NEXT_PROPOSAL_POTENTIAL_KEY}
    assert keys <= set(replay.demo_transitions[:20].keys(True, True))
    data = make_data((1, 12))  # one env, 12 steps
    replay.extend(data)
    rows = replay.buffer[:12]
    torch.testing.assert_close(rows.select(*keys), TensorDict(loss.bootstrap_cache(rows), [12]))
    batch = replay.sample_critic()
    if nstep == 1:
        assert keys <= set(batch.keys(True, True))
    else:
        assert not keys & set(replay.nstep_buffer.sample().keys(True, True))
        assert not keys & set(batch.keys(True, True))  # the loss computes them for all rows

    old = ShapingReplay(100, 8, gamma=GAMMA)
    old.extend(data)  # stored before the cache existed
    old.set_bootstrap_cache(loss.bootstrap_cache)
    old.extend(data)
    assert not keys & set(old.buffer[:24].keys(True, True))


def test_bootstrap_proposal_needs_the_fused_update():
    actor, critic = make_nets("td3")
    loss = FusedTD3Loss(actor_network=actor, qvalue_network=critic, action_spec=SPEC, fused=False)
    with pytest.raises(ValueError, match="fused TD3 update"):
        loss.set_bootstrap_proposal(ReferenceProposal(actor))


def test_proposal_policy_acts_greedily_in_q_total():
    loss, actor, _ = shaped_loss()
    ref = ReferenceProposal(other_actor(11))
    policy = ProposalPolicy(actor, ref, loss, rule="greedy")
    obs = torch.randn(32, OBS)
    td = policy(TensorDict({"observation": obs}, [32]))
    rl = actor(TensorDict({"observation": obs}, [32])).get("action")
    values = loss.action_values(TensorDict({"observation": obs}, [32]), [rl, ref(obs)])
    take = values[1] > values[0]
    assert 0 < int(take.sum()) < 32  # both candidates win somewhere
    torch.testing.assert_close(td["action"], torch.where(take.unsqueeze(-1), ref(obs), rl))
    assert policy.reference_share == pytest.approx(take.float().mean().item())
    policy.reset_share()
    one = policy(TensorDict({"observation": obs[0]}, []))  # an unbatched env step
    assert one["action"].shape == (ACT,) and policy.reference_share in (0.0, 1.0)
    assert not any(n.startswith("_loss") for n, _ in policy.named_parameters())
    with pytest.raises(TypeError, match="action_values"):
        ProposalPolicy(actor, ref, nn.Linear(2, 2))


def test_reference_hook_copies_once_and_checkpoints_the_reference():
    actor = other_actor(2)
    ref = ReferenceProposal(other_actor(3))
    hook = ReferenceProposalHook(ref, actor)
    hook()  # Trainer setup, after BC
    obs = torch.randn(4, OBS)
    bc_action = actor(TensorDict({"observation": obs}, [4])).get("action")
    torch.testing.assert_close(ref(obs), bc_action)
    state = hook.state_dict()
    with torch.no_grad():
        for p in actor.parameters():
            p.mul_(-2.0)
    hook()  # done: not copied again
    torch.testing.assert_close(ref(obs), bc_action)
    fresh = ReferenceProposalHook(ReferenceProposal(other_actor(4)), actor)
    fresh.load_state_dict(state)  # resume: the checkpointed reference, no new copy
    fresh()
    torch.testing.assert_close(fresh.reference(obs), bc_action)


def _cfg(kind="nf", proposal="auto", bc_epochs=10, bc_lambda=None, only=False,
         init="auto", fraction=0.25, until=None, rule="confident"):
    return OmegaConf.create({
        "env": {"name": "reach2d", "horizon": 20},
        "potential": {"kind": kind},
        "bc": {"epochs": bc_epochs, "only": only},
        "method": {"bc_lambda": bc_lambda},
        "td3": {"proposal": proposal, "nstep": 1, "gamma": 0.95, "demo_batch_size": 8,
                "critic_init": init, "demo_critic_fraction": fraction,
                "proposal_until": until, "proposal_rule": rule},
    })


def test_recipe_proposal_choice():
    assert use_proposal(_cfg())  # auto: on for shaped + BC-init
    assert not use_proposal(_cfg(kind="none"))  # TD3+BC-init stays the thesis baseline
    assert not use_proposal(_cfg(bc_epochs=0))
    assert not use_proposal(_cfg(kind="none", bc_lambda=1e-4))
    assert not use_proposal(_cfg(proposal="none"))  # the thesis's behaviour, one override away
    assert use_proposal(_cfg(kind="none", proposal="bc"))  # IBRL without a potential
    assert not use_proposal(OmegaConf.create({"sac": {}, "potential": {"kind": "nf"}}))
    with pytest.raises(ValueError, match="td3.proposal='best' must be one of auto, bc, none"):
        validate_config(_cfg(proposal="best"), 100)
    with pytest.raises(ValueError, match="td3.proposal=bc needs bc.epochs > 0"):
        validate_config(_cfg(proposal="bc", bc_epochs=0), 100)
    validate_config(_cfg(), 100)


def test_pessimistic_critic_starts_at_the_value_of_never_succeeding():
    from rlshape.models import make_critic, pessimistic_value

    assert pessimistic_value(0.95) == pytest.approx(-20.0)
    assert pessimistic_value(0.975, reward_min=-2.0) == pytest.approx(-80.0)
    with pytest.raises(ValueError, match="gamma=1.0 must be in"):
        pessimistic_value(1.0)
    critic = make_critic(OBS, ACT, [16, 16], initial_value=-20.0)
    loss = FusedTD3Loss(actor_network=other_actor(), qvalue_network=critic, action_spec=SPEC,
                        num_qvalue_nets=2)
    # both critic copies keep the floor (TorchRL re-samples each parameter between its
    # min and max to decorrelate the copies; a one-element bias stays where it is)
    obs, act = torch.randn(64, OBS), torch.rand(64, ACT) * 2 - 1
    for i in range(2):
        with loss.qvalue_network_params[i].to_module(critic):
            q = critic(TensorDict({"observation": obs, "action": act}, [64]))["state_action_value"]
        assert abs(q.mean().item() + 20.0) < 1.0 and q.std().item() < 1.0
    default = make_critic(OBS, ACT, [16, 16])
    q0 = default(TensorDict({"observation": obs, "action": act}, [64]))["state_action_value"]
    assert abs(q0.mean().item()) < 1.0
    with pytest.raises(ValueError, match="td3.critic_init='low' must be"):
        cfg = _cfg()
        cfg.td3.critic_init = "low"
        validate_config(cfg, 100)


def candidate_values(rows: int):
    """A shaped loss, π, a reference, states and both candidates' values per critic copy
    (``[candidate, copy, rows]``)."""
    loss, actor, _ = shaped_loss()
    ref = ReferenceProposal(other_actor(11))
    obs = torch.randn(rows, OBS)
    td = TensorDict({"observation": obs}, [rows])
    rl = actor(td.clone()).get("action")
    return loss, actor, ref, obs, td, rl, loss.action_values(td, [rl, ref(obs)], copies=True)


def test_confident_rule_hands_over_only_where_both_critics_agree():
    loss, actor, ref, obs, td, rl, per_copy = candidate_values(64)
    assert per_copy.shape == (2, 2, 64)
    torch.testing.assert_close(per_copy.min(1)[0], loss.action_values(td, [rl, ref(obs)]))
    confident = ProposalPolicy(actor, ref, loss)  # the default rule
    assert confident.rule == "confident"
    take_rl = per_copy[0].min(0)[0] > per_copy[1].max(0)[0]
    greedy_rl = per_copy[0].min(0)[0] >= per_copy[1].min(0)[0]
    assert 0 < int(take_rl.sum()) < int(greedy_rl.sum())  # stricter than greedy, not empty
    out = confident(td.clone())["action"]
    torch.testing.assert_close(out, torch.where(take_rl.unsqueeze(-1), rl, ref(obs)))
    same = ProposalPolicy(actor, ReferenceProposal(actor), loss)  # π = π_ref: π_ref acts
    same(td.clone())
    assert same.reference_share == 1.0
    with pytest.raises(ValueError, match="rule='best' must be one of confident, greedy"):
        ProposalPolicy(actor, ref, loss, rule="best")


def test_recipe_critic_init_choice():
    assert critic_start(_cfg(), _cfg().td3) == pytest.approx(-20.0)  # shaped + BC-init
    for cfg in (_cfg(kind="none"), _cfg(bc_epochs=0), _cfg(init="default")):
        assert critic_start(cfg, cfg.td3) is None  # the baselines keep PyTorch's init
    cfg = _cfg(kind="none", init="pessimistic")
    assert critic_start(cfg, cfg.td3) == pytest.approx(-20.0)


def test_shipped_recipe_config_uses_the_reference_and_keeps_the_thesis_one_override_away():
    from rlshape.trainers.options import actor_learning_rate, target_update_mode
    from test_trainers import compose

    cfg = compose()  # the default: shaped NF potential on a BC-initialised actor
    assert use_proposal(cfg) and cfg.td3.proposal_rule == "confident"
    assert cfg.td3.proposal_until == 120000  # π alone for the robot tasks' last 40k steps
    assert critic_start(cfg, cfg.td3) == pytest.approx(-1.0 / (1.0 - cfg.td3.gamma))
    assert actor_learning_rate(cfg, cfg.td3) == pytest.approx(1e-4)
    assert target_update_mode(cfg, cfg.td3) == "step"
    for thesis in (compose("td3.proposal=none"), compose("method=shaping_nf_thesis"),
                   compose("method=shaping_gan_thesis")):  # Algorithm 2 / Appendix A
        assert not use_proposal(thesis) and critic_start(thesis, thesis.td3) is None
        assert actor_learning_rate(thesis, thesis.td3) == pytest.approx(1e-3)
        assert target_update_mode(thesis, thesis.td3) == "epoch"
    for method in ("td3", "td3_bc_init", "td3_bc_1e-4", "td3_bc_qfilter", "bc"):
        baseline = compose(f"method={method}")  # the baselines never get the reference
        assert not use_proposal(baseline) and critic_start(baseline, baseline.td3) is None
        assert actor_learning_rate(baseline, baseline.td3) == pytest.approx(1e-3)


def test_recipe_with_the_options_trains_checkpoints_and_resumes_its_reference(tmp_path):
    from test_trainers import build, metrics

    opts = ("td3.proposal=auto", "td3.critic_init=auto", "checkpoint.every=400")
    run = build(tmp_path, *opts)
    assert isinstance(run.policy, ProposalPolicy)
    assert run.loss.__dict__["bootstrap_proposal"] is run.policy.proposal
    run.train()
    rows = metrics(tmp_path)
    shares = [float(r["proposal/reference_share"]) for r in rows[1:]]
    assert shares and all(0.0 <= v <= 1.0 for v in shares)
    reference = {k: v.clone() for k, v in run.policy.proposal.state_dict().items()}
    actor = run.actor.state_dict()
    assert any(not torch.equal(reference[f"reference.{k}"], v) for k, v in actor.items()
               if f"reference.{k}" in reference)  # the RL actor moved on, the copy did not
    (tmp_path / "summary.json").unlink()
    resumed = build(tmp_path, *opts, "resume=true")
    assert resumed.resumed_from.name == "step_000000400"
    for k, v in resumed.policy.proposal.state_dict().items():
        torch.testing.assert_close(v, reference[k])  # restored, not re-copied or re-drawn
    assert resumed.train()["env_steps"] == 600
    from rlshape.objectives.fused_td3 import NEXT_PROPOSAL_ACTION_KEY
    for r in (run, resumed):  # the proposal's next-state action is stored, not recomputed
        assert NEXT_PROPOSAL_ACTION_KEY in r.replay.buffer[:1].keys(True, True)
        assert NEXT_PROPOSAL_ACTION_KEY in r.replay.sample_critic().keys(True, True)


@pytest.mark.parametrize("kind", ["nf", "gan"])
def test_reference_presets_bundle_the_measured_options(kind):
    from test_trainers import compose

    cfg = compose(f"method=shaping_{kind}_ref")
    assert cfg.method_name == f"shaping_{kind}_ref" and cfg.potential.kind == kind
    assert use_proposal(cfg) and cfg.td3.proposal_rule == "confident"
    assert cfg.td3.proposal_until == 120000  # π alone for the robot tasks' last 40k steps
    assert critic_start(cfg, cfg.td3) == pytest.approx(-1.0 / (1.0 - cfg.td3.gamma))
    assert cfg.td3.actor_lr == pytest.approx(1e-4) and cfg.td3.target_update == "step"
    validate_config(cfg, 1000)


def test_auto_companions_follow_the_reference_proposal():
    from rlshape.trainers.options import (REFERENCE_ACTOR_LR, THESIS_ACTOR_LR,
                                          actor_learning_rate, target_update_mode)

    def cfg(**kw):
        c = _cfg(**kw)
        c.td3.actor_lr, c.td3.target_update = "auto", "auto"
        return c

    shaped = cfg()
    assert actor_learning_rate(shaped, shaped.td3) == REFERENCE_ACTOR_LR == 1e-4
    assert target_update_mode(shaped, shaped.td3) == "step"
    assert critic_start(shaped, shaped.td3) == pytest.approx(-1 / (1 - 0.95))
    for base in (cfg(proposal="none"), cfg(kind="none"), cfg(bc_epochs=0),
                 cfg(kind="none", bc_lambda=1e-4)):  # the thesis's TD3 and the baselines
        assert actor_learning_rate(base, base.td3) == THESIS_ACTOR_LR == 1e-3
        assert target_update_mode(base, base.td3) == "epoch"
        assert critic_start(base, base.td3) is None
    explicit = cfg()
    explicit.td3.actor_lr, explicit.td3.target_update = 3e-4, "epoch"
    assert actor_learning_rate(explicit, explicit.td3) == 3e-4
    assert target_update_mode(explicit, explicit.td3) == "epoch"
    validate_config(shaped, 100)
    bad = cfg()
    bad.td3.actor_lr, bad.td3.target_update = -1, "sometimes"
    with pytest.raises(ValueError) as err:
        validate_config(bad, 100)
    assert "td3.actor_lr=-1 must be a number > 0 or auto" in str(err.value)
    assert "td3.target_update='sometimes' must be 'epoch', 'step' or 'auto'" in str(err.value)


def test_acting_on_plain_tensors_matches_the_modules(tmp_path):
    """The policy computes π(s) and π_ref(s) through the loss's actor plan (plain
    tensors); it gives the modules' actions and follows the actor's weight updates."""
    from test_trainers import build

    run = build(tmp_path)
    policy = run.policy
    obs = torch.randn(5, 2)
    td = TensorDict({"observation": obs}, [5])

    def both():
        plain = policy._plain_actions(obs)
        assert plain is not None  # the plan applies to the recipe's actor
        return plain, (policy.actor(td.clone())["action"], policy.proposal(obs))

    for got, want in zip(*both()):
        torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-6)
    with torch.no_grad():
        for p in policy.actor.parameters():
            p.add_(0.05 * torch.randn_like(p))  # the RL actor moves, the reference does not
    (rl, ref), (rl_mod, ref_mod) = both()
    torch.testing.assert_close(rl, rl_mod, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(ref, ref_mod, rtol=1e-5, atol=1e-6)
    assert not torch.allclose(rl, ref)
    out = policy(td.clone())["action"]
    policy.__dict__["_plain_ok"] = False  # the modules' path: the same choice
    torch.testing.assert_close(policy(td.clone())["action"], out, rtol=1e-5, atol=1e-6)


def test_hand_over_lets_pi_act_alone_and_counts_its_states():
    loss, actor, _ = shaped_loss()
    ref = ReferenceProposal(other_actor(11))
    obs = torch.randn(64, OBS)
    td = TensorDict({"observation": obs}, [64])
    policy = ProposalPolicy(actor, ref, loss)
    mixed = policy(td.clone())["action"]
    rl = actor(td.clone())["action"]
    assert policy.reference_acts and 0.0 < policy.reference_share < 1.0
    assert not torch.equal(mixed, rl)  # π_ref acts on some states
    policy.reset_share()
    policy.hand_over()
    out = policy(td.clone())
    torch.testing.assert_close(out["action"], rl, rtol=0, atol=0)
    assert set(out.keys()) == {"observation", "action"}  # nothing but the action is written
    assert policy.reference_share == 0.0 and policy._seen == 64


def test_handover_hook_fires_once_at_its_frame_count_and_recipe_wires_it(tmp_path):
    from types import SimpleNamespace
    from rlshape.trainers.hooks import ProposalHandoverHook
    from test_trainers import build, metrics

    calls = []
    trainer = SimpleNamespace(collected_frames=0, register_op=lambda *a: None)
    hook = ProposalHandoverHook(SimpleNamespace(hand_over=lambda: calls.append(1)),
                                at_frames=400)
    hook.register(trainer)
    for frames in (0, 200, 399, 400, 600, 800):
        trainer.collected_frames = frames
        hook()
    assert calls == [1]
    for bad in (0, -5, 0.5, True, "later"):
        with pytest.raises(ValueError, match="td3.proposal_until=.* must be a number of env "
                                             "steps > 0 or null"):
            validate_config(_cfg(until=bad), 100)
    validate_config(_cfg(until=120000), 100)
    run = build(tmp_path, "td3.proposal=auto", "td3.proposal_until=400")
    assert run.policy.reference_acts
    run.train()
    assert not run.policy.reference_acts  # handed over after 400 of the run's 600 env steps
    shares = [float(r["proposal/reference_share"]) for r in metrics(tmp_path)]
    assert shares[-1] == 0.0, shares  # the last evaluation row: π alone since the hand-over


def test_a_checkpoint_from_before_the_handover_key_resumes_only_without_it():
    """A run recorded before ``td3.proposal_until`` existed never handed over: resuming
    it under today's default (120000) is refused, naming the key; with the old
    behaviour asked for (``null``) it is accepted."""
    from omegaconf import OmegaConf
    from rlshape.trainers.run_folder import _current_layout, config_differences
    from test_trainers import compose

    current = OmegaConf.to_container(compose(), resolve=True)
    saved = OmegaConf.to_container(compose(), resolve=True)
    del saved["td3"]["proposal_until"]
    diffs = config_differences(_current_layout(saved, current), current)
    assert diffs == [("td3.proposal_until", None, 120000)]
    old = OmegaConf.to_container(compose("td3.proposal_until=null"), resolve=True)
    assert config_differences(_current_layout(saved, old), old) == []


def test_turns_rule_acts_whole_batches_by_one_policy_and_evaluates_pi(tmp_path):
    """``rule="turns"``: while it is π_ref's turn every state gets π_ref(s) (and counts
    as π_ref's), in π's turn every state gets π(s); after the hand-over π acts whatever
    the turn. The recipe flips the turn after each collected batch and evaluates π."""
    from rlshape.trainers.hooks import ProposalTurnsHook
    from test_trainers import build, metrics

    loss, actor, _ = shaped_loss()
    ref = ReferenceProposal(other_actor(11))
    policy = ProposalPolicy(actor, ref, loss, rule="turns")
    obs = torch.randn(6, OBS)
    rl = actor(TensorDict({"observation": obs}, [6])).get("action")
    assert policy.reference_turn and not torch.allclose(rl, ref(obs))
    torch.testing.assert_close(policy(TensorDict({"observation": obs}, [6]))["action"], ref(obs),
                               rtol=0, atol=0)
    assert policy.reference_share == 1.0
    hook = ProposalTurnsHook(policy)
    hook()
    out = policy(TensorDict({"observation": obs}, [6]))
    torch.testing.assert_close(out["action"], rl, rtol=0, atol=0)
    assert set(out.keys()) == {"observation", "action"} and policy.reference_share == 0.5
    saved = hook.state_dict()
    hook()
    assert policy.reference_turn and saved == {"reference_turn": False}
    hook.load_state_dict(saved)
    assert not policy.reference_turn
    hook()
    policy.hand_over()
    torch.testing.assert_close(policy(TensorDict({"observation": obs}, [6]))["action"], rl,
                               rtol=0, atol=0)
    with pytest.raises(ValueError, match="td3.proposal_rule='turn' must be one of "
                                         "confident, greedy, turns"):
        validate_config(_cfg(rule="turn"), 100)

    opts = ("td3.proposal=auto", "td3.proposal_rule=turns", "checkpoint.every=200")
    run = build(tmp_path, *opts)
    assert run.policy.rule == "turns" and run.evaluation.evaluate.args[1] is run.actor
    run.train()
    shares = [float(r["proposal/reference_share"]) for r in metrics(tmp_path)]
    # each row counts the batch it is evaluated before: π_ref's, π's, π_ref's
    assert shares[:3] == [1.0, 0.0, 1.0], shares
    # resumed after the first batch, the run goes on with π's turn
    point_latest_at(tmp_path / "checkpoints", 200)
    (tmp_path / "summary.json").unlink()
    resumed = build(tmp_path, *opts, "resume=true")
    assert resumed.resumed_from.name == "step_000000200"
    resumed.train()
    assert [float(r["proposal/reference_share"]) for r in metrics(tmp_path)][:3] == shares[:3]
