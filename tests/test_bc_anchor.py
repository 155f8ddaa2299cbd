"""The decaying BC anchor (``td3.bc_anchor``): ``J_actor + w_t·J_BC``.

Checked against the formula on a hand-built batch (value and gradient), the weight
schedule read at the loss's step, the recipe wiring, what ``auto`` resolves to per
task, resuming across the key's introduction, and the config checks.
"""
from __future__ import annotations

import json

import pytest
import torch
from tensordict import TensorDict

from rlshape.objectives import bc_anchored_actor_loss
from rlshape.runs import validate_config
from rlshape.trainers.parts import bc_anchor_schedule

from test_proposals import shaped_loss
from test_torchrl_parity import ACT, OBS


def _grads(loss, value):
    params = [p for p in loss.actor_network_params.values(True, True) if p.requires_grad]
    return torch.autograd.grad(value, params)


def test_anchor_is_the_actor_loss_plus_w_times_the_mean_squared_action_error():
    loss, actor, _ = shaped_loss()
    torch.manual_seed(0)
    states = TensorDict({"observation": torch.randn(6, OBS)}, [6])
    demos = TensorDict({"observation": torch.randn(5, OBS), "action": torch.rand(5, ACT) - 0.5}, [5])
    total, parts = bc_anchored_actor_loss(loss, states, demos, weight=3.0)
    with loss.actor_network_params.to_module(actor):
        pred = actor(demos.select("observation").clone())["action"]
    bc = ((pred - demos["action"]) ** 2).sum(-1).mean()  # eq 4.13, by hand
    actor_only, _ = loss.actor_loss(states)
    torch.testing.assert_close(parts["loss_bc"], bc.detach())
    torch.testing.assert_close(total, actor_only + 3.0 * bc)
    for mine, hand in zip(_grads(loss, total), _grads(loss, actor_only + 3.0 * bc)):
        torch.testing.assert_close(mine, hand)
    # w = 0: the actor loss alone, and no demos are needed
    zero, parts = bc_anchored_actor_loss(loss, states, None, weight=0.0)
    torch.testing.assert_close(zero, actor_only)
    assert set(parts) == {"loss_actor_rl"}
    with pytest.raises(ValueError, match="weight must be >= 0"):
        bc_anchored_actor_loss(loss, states, demos, weight=float("nan"))


def test_weight_falls_linearly_to_zero_at_the_window_end_and_the_recipe_uses_it(tmp_path):
    from test_trainers import build

    run = build(tmp_path, "td3.bc_anchor=10.0", "td3.bc_anchor_until=400")
    schedule = bc_anchor_schedule(run.cfg)
    assert [schedule(t) for t in (0, 200, 400, 600)] == [10.0, 5.0, 0.0, 0.0]
    stepper = run.trainer.optimization_stepper
    assert stepper.actor_objective is not run.loss.actor_loss
    run.loss.set_step(200)
    states = run.replay.sample_actor(run.replay.sample_demos(), run.actor.in_keys)
    total, parts = stepper.actor_objective(states)
    torch.testing.assert_close(total, parts["loss_actor_rl"] + 5.0 * parts["loss_bc"])
    run.loss.set_step(400)
    assert set(stepper.actor_objective(states)[1]) == {"loss_actor_rl"}
    run.train()  # runs to the end with the anchor on, then off
    # off (Reach-2D's auto) the stepper keeps the loss's own actor objective
    plain = build(tmp_path / "plain")
    assert plain.trainer.optimization_stepper.actor_objective == plain.loss.actor_loss


@pytest.mark.parametrize("overrides, weight, end", [
    (["env=fetch-pick-place"], 100.0, 20000),  # the task's default
    (["env=fetch-pick-place", "td3.bc_anchor=null"], 0.0, None),
    (["env=fetch-pick-place", "td3.proposal=none"], 0.0, None),  # auto needs the reference
    (["env=fetch-pick-place", "method=td3_bc_init"], 0.0, None),  # and a potential
    (["env=fetch-pick-place", "method=td3_bc_1e-4"], 0.0, None),  # and no TD3+BC(λ)
    (["env=fetch-pick-place", "td3.demo_batch_size=0"], 0.0, None),  # and demo states
    (["env=fetch-pick-place", "td3.bc_anchor_until=null"], 100.0, 120000),  # proposal_until
    (["env=fetch-pick-place", "td3.bc_anchor=7", "td3.bc_anchor_until=900"], 7.0, 900),
    (["env=peg3d"], 100.0, 8000),  # PegInsertion: a shorter anchor
    (["env=peg3d", "method=shaping_gan"], 100.0, 8000),  # for GAN shaping too
    (["env=peg3d", "method=td3"], 0.0, None),
    ([], 0.0, None),  # no task default: off
    (["experimental.bc_anchor=5", "experimental.bc_anchor_until=300"], 5.0, 300),  # old names
])
def test_auto_is_the_tasks_anchor_on_shaped_runs_with_the_reference(overrides, weight, end):
    from test_trainers import compose

    from rlshape.trainers.options import bc_anchor_end, bc_anchor_weight

    cfg = compose(*overrides)
    validate_config(cfg, 2000)
    assert bc_anchor_weight(cfg) == weight
    if end is not None:
        assert bc_anchor_end(cfg) == end
        schedule = bc_anchor_schedule(cfg)
        assert (schedule(0), schedule(end // 2), schedule(end)) == (weight, weight / 2, 0.0)


def test_a_checkpoint_from_before_the_key_resumes_where_auto_leaves_the_anchor_off(tmp_path):
    """A recorded config without ``td3.bc_anchor`` ran without it: it resumes under
    today's ``auto`` on Reach-2D (off there) and is refused on PickAndPlace (on)."""
    from omegaconf import OmegaConf

    from test_trainers import compose

    from rlshape.trainers.run_folder import RUN_CONFIG, RunFolderError, check_resume_config

    for env, refused in (("reach2d", False), ("fetch-pick-place", True)):
        current = OmegaConf.to_container(compose(f"env={env}"), resolve=True)
        old = json.loads(json.dumps(current))
        del old["td3"]["bc_anchor"], old["td3"]["bc_anchor_until"]
        old["env"].pop("bc_anchor", None), old["env"].pop("bc_anchor_until", None)
        (tmp_path / RUN_CONFIG).write_text(json.dumps(old))
        if refused:
            with pytest.raises(RunFolderError, match="td3.bc_anchor: 0.0 in the checkpoint, 100.0"):
                check_resume_config(tmp_path, current)
        else:
            check_resume_config(tmp_path, current)
        (tmp_path / RUN_CONFIG).write_text(json.dumps(current))
        check_resume_config(tmp_path, current)  # a run with today's config resumes


def test_a_peginsertion_checkpoint_from_before_its_task_default_resumes_with_the_anchor_off(
        tmp_path):
    """A PegInsertion run recorded before the task set ``env.bc_anchor`` (and the pair that
    rides on it) ran without the anchor: today's default refuses to resume it, with the key
    named, and ``env.bc_anchor=null`` (the override the docs give) resumes it."""
    from omegaconf import OmegaConf

    from test_trainers import compose

    from rlshape.trainers.run_folder import RUN_CONFIG, RunFolderError, check_resume_config

    current = OmegaConf.to_container(compose("env=peg3d"), resolve=True)
    old = json.loads(json.dumps(current))
    for key in ("bc_anchor", "bc_anchor_until", "critic_layer_norm", "observation_smoothing"):
        old["env"].pop(key)
    (tmp_path / RUN_CONFIG).write_text(json.dumps(old))
    with pytest.raises(RunFolderError, match="td3.bc_anchor: 0.0 in the checkpoint, 100.0"):
        check_resume_config(tmp_path, current)
    before = OmegaConf.to_container(compose("env=peg3d", "env.bc_anchor=null"), resolve=True)
    check_resume_config(tmp_path, before)


@pytest.mark.parametrize("override, message", [
    (["td3.bc_anchor=-1"], "td3.bc_anchor=-1 must be null, auto or a number >= 0"),
    (["td3.bc_anchor=5", "potential.kind=none"], "needs TD3 with a potential"),
    (["td3.bc_anchor=5", "method.bc_lambda=0.1"], "no method.bc_lambda"),
    (["td3.bc_anchor=5", "td3.bc_anchor_until=0"], "bc_anchor_until"),
    (["td3.bc_anchor=5", "td3.demo_batch_size=0"], "demo_batch_size must be > 0"),
    (["experimental.bc_anchor=5", "potential.kind=none"], "needs TD3 with a potential"),
    (["env=fetch-pick-place", "env.bc_anchor=-3"], "env.bc_anchor=-3"),
])
def test_config_refuses_an_anchor_it_cannot_apply(override, message):
    from test_trainers import TINY, compose

    with pytest.raises(ValueError, match=message):
        validate_config(compose(*TINY, *override), 100)
