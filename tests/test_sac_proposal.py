"""The BC reference proposal for SAC: the critic target is the larger of SAC's soft
target (eq 4.9) and the reference's ``r + γ(1−term)·min_i Q'_tot,i(s', π_ref(s'))``,
checked against the critics evaluated copy by copy; the critics score candidate
actions for acting; the SAC recipe wires it (``sac.proposal``)."""
from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.objectives import SACLoss, ValueEstimators

from rlshape import _torchrl
from rlshape.models import ProposalPolicy
from rlshape.objectives import FusedSACLoss, PotentialShapingLoss

from helpers import linear_potential
from test_torchrl_parity import ACT, OBS, SPEC, make_data, make_nets

GAMMA, K = 0.9, 0.5
W_PHI = [0.3, -0.2, 0.1, 0.7, -0.4]


class FixedProposal:
    """π_ref(s') = tanh(s'·W): deterministic, with the ``in_key`` proposals carry."""

    in_key = "observation"

    def __init__(self, seed: int = 3) -> None:
        self.w = torch.randn(OBS, ACT, generator=torch.Generator().manual_seed(seed))

    def __call__(self, observation: torch.Tensor) -> torch.Tensor:
        return torch.tanh(observation @ self.w)


def phi(obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
    return (torch.cat([obs, act], -1) * torch.tensor(W_PHI)).sum(-1)


def sac_loss(potential: bool, fused: bool = True):
    actor, critic = make_nets("sac")
    kw = dict(actor_network=actor, qvalue_network=critic, action_spec=SPEC,
              loss_function="l2", num_qvalue_nets=2, fused=fused)
    if potential:
        loss = PotentialShapingLoss(SACLoss, potential=linear_potential(W_PHI), scale=K, **kw)
    else:
        loss = FusedSACLoss(**kw)
    loss.make_value_estimator(gamma=GAMMA)
    with torch.no_grad():  # targets unlike the online critics, so the two are told apart
        for p in loss.target_qvalue_network_params.values(True, True):
            p.add_(0.1 * torch.randn_like(p))
    return loss, critic


def copy_values(loss, critic, params, obs, act, with_phi):
    """Q̃_i (+ k·Φ) at (s, a) from the critic module itself, copy by copy: [C, B]."""
    values = []
    for i in range(loss.num_qvalue_nets):
        copy = params[i]["critic"] if "critic" in params.keys() else params[i]  # shaped: Q̃'s
        with copy.to_module(critic):
            q = critic(TensorDict({"observation": obs, "action": act}, obs.shape[:1])).get(
                "state_action_value").squeeze(-1)
        values.append(q + (K * phi(obs, act) if with_phi else 0.0))
    return torch.stack(values)


def sac_target(loss, data, seed: int = 7) -> torch.Tensor:
    torch.manual_seed(seed)  # the same a' ~ π(·|s') for both calls
    return loss._compute_target_v2(data)


@pytest.mark.parametrize("potential", [False, True])
@pytest.mark.parametrize("fused", [True, False])
def test_sac_target_takes_the_better_of_sac_and_the_reference(potential, fused):
    loss, critic = sac_loss(potential, fused)
    data = make_data((12,))
    own = sac_target(loss, data)
    proposal = FixedProposal()
    loss.set_bootstrap_proposal(proposal)
    got = sac_target(loss, data)

    nxt = data["next"]
    ref_action = proposal(nxt["observation"])
    q_ref = copy_values(loss, critic, loss.target_qvalue_network_params, nxt["observation"],
                        ref_action, potential).min(0)[0]
    not_term = 1.0 - nxt["terminated"].float().squeeze(-1)
    by_hand = nxt["reward"].squeeze(-1) + GAMMA * not_term * q_ref
    torch.testing.assert_close(got, torch.maximum(own, by_hand))
    assert (got > own).any() and (got == own).any()  # both sides win somewhere

    loss.set_bootstrap_proposal(None)
    torch.testing.assert_close(sac_target(loss, data), own)  # SAC's own target again


def test_sac_loss_with_a_proposal_regresses_on_the_larger_target():
    loss, critic = sac_loss(potential=True)
    data = make_data((12,))
    loss.set_bootstrap_proposal(FixedProposal())
    target = sac_target(loss, data, seed=11)
    pred = copy_values(loss, critic, loss.qvalue_network_params, data["observation"],
                       data["action"], True)
    torch.manual_seed(11)
    loss_q, _ = loss.qvalue_v2_loss(data)
    torch.testing.assert_close(loss_q, (pred - target).pow(2).sum(0).mean())


@pytest.mark.parametrize("potential", [False, True])
def test_sac_action_values_are_the_critics_q_total(potential):
    loss, critic = sac_loss(potential)
    data = make_data((6,))
    a, b = data["action"], -data["action"]
    values = loss.action_values(data, [a, b], copies=True)
    assert values.shape == (2, 2, 6)
    for got, act in zip(values, (a, b)):
        torch.testing.assert_close(got, copy_values(
            loss, critic, loss.qvalue_network_params, data["observation"], act, potential))
    torch.testing.assert_close(loss.action_values(data, [a, b]), values.min(1)[0])


@pytest.mark.parametrize("potential", [False, True])
def test_sac_cached_reference_gives_the_same_target(potential):
    """π_ref(s') and the unscaled Φ(s', π_ref(s')) stored with a transition
    (bootstrap_cache) give the target computed without them, and are what is read."""
    from rlshape.models.proposals import NEXT_PROPOSAL_ACTION_KEY, NEXT_PROPOSAL_POTENTIAL_KEY

    loss, _ = sac_loss(potential)
    proposal = FixedProposal()
    loss.set_bootstrap_proposal(proposal)
    data = make_data((12,))
    cache = loss.bootstrap_cache(data)
    nxt = data["next"]
    torch.testing.assert_close(cache[NEXT_PROPOSAL_ACTION_KEY], proposal(nxt["observation"]))
    if potential:
        torch.testing.assert_close(cache[NEXT_PROPOSAL_POTENTIAL_KEY].squeeze(-1),
                                   phi(nxt["observation"], cache[NEXT_PROPOSAL_ACTION_KEY]))
    else:
        assert NEXT_PROPOSAL_POTENTIAL_KEY not in cache
    computed = sac_target(loss, data)
    cached = data.clone().update(cache)
    torch.testing.assert_close(sac_target(loss, cached), computed)
    torch.manual_seed(5)
    computed_loss, _ = loss.qvalue_v2_loss(data)
    torch.manual_seed(5)
    torch.testing.assert_close(loss.qvalue_v2_loss(cached)[0], computed_loss)
    for key in cache:  # the batch's entries are what is read
        wrong = data.clone().update(cache).set(key, cache[key] + 3.0)
        assert not torch.allclose(sac_target(loss, wrong), computed)
    loss.set_bootstrap_proposal(None)
    with pytest.raises(ValueError, match="bootstrap proposal"):
        loss.bootstrap_cache(data)


def test_sac_proposal_refuses_what_it_cannot_do():
    loss, _ = sac_loss(potential=True)
    loss.make_value_estimator(ValueEstimators.TDLambda, gamma=GAMMA, lmbda=0.9)
    loss.set_bootstrap_proposal(FixedProposal())
    with pytest.raises(ValueError, match="TD\\(0\\) value estimator"):
        sac_target(loss, make_data((4,)))


def test_sac_critic_target_hook_is_where_torchrl_computes_it():
    assert hasattr(SACLoss, "_compute_target_v2"), (
        "TorchRL's SACLoss no longer has _compute_target_v2 (SACTargetHook)")
    assert any(name == "_compute_target_v2" for _, name, _ in _torchrl.PRIVATE_NAMES)


def test_sac_recipe_wires_the_reference_and_resumes_it(tmp_path):
    from test_trainers import build, compose, metrics

    from rlshape.config import validate_config
    from rlshape.models.proposals import NEXT_PROPOSAL_ACTION_KEY, NEXT_PROPOSAL_POTENTIAL_KEY

    assert compose(name="sac_shaping").sac.proposal == "none"
    opts = ("sac.proposal=bc", "sac.proposal_until=400", "checkpoint.every=400")
    run = build(tmp_path, *opts, name="sac_shaping")
    assert isinstance(run.policy, ProposalPolicy)
    assert run.loss.__dict__["bootstrap_proposal"] is run.policy.proposal
    run.train()
    rows = metrics(tmp_path)
    assert [r["proposal/reference_share"] for r in rows]  # logged at every evaluation
    assert not run.policy.reference_acts  # handed over at 400 env steps
    reference = {k: v.clone() for k, v in run.policy.proposal.state_dict().items()}
    assert any(not torch.equal(reference[f"reference.{k}"], v) for k, v in
               run.actor.state_dict().items() if f"reference.{k}" in reference)  # π moved on
    (tmp_path / "summary.json").unlink()
    resumed = build(tmp_path, *opts, "resume=true", name="sac_shaping")
    assert resumed.resumed_from.name == "step_000000400"
    for k, v in resumed.policy.proposal.state_dict().items():
        torch.testing.assert_close(v, reference[k])  # restored, not re-copied from π
    resumed.train()
    assert not resumed.policy.reference_acts  # the hand-over re-derived from the frames
    for r in (run, resumed):  # π_ref(s') and Φ there are stored per row, not recomputed
        stored = set(r.replay.buffer[:1].keys(True, True))
        assert {NEXT_PROPOSAL_ACTION_KEY, NEXT_PROPOSAL_POTENTIAL_KEY} <= stored
    for bad, message in (("sac.proposal=maybe", "sac.proposal='maybe' must be one of"),
                         ("bc.epochs=0", "sac.proposal=bc needs bc.epochs > 0")):
        cfg = compose("sac.proposal=bc", bad, name="sac_shaping")
        with pytest.raises(ValueError, match=message.replace("(", "\\(")):
            validate_config(cfg)
