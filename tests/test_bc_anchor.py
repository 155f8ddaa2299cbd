"""The decaying BC anchor (``experimental.bc_anchor``): ``J_actor + w_t·J_BC``.

Checked against the formula on a hand-built batch (value and gradient), the weight
schedule read at the loss's step, the recipe wiring, and the config checks.
"""
from __future__ import annotations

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

    run = build(tmp_path, "experimental.bc_anchor=10.0", "experimental.bc_anchor_until=400")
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
    # without the key the stepper keeps the loss's own actor objective
    plain = build(tmp_path / "plain")
    assert plain.trainer.optimization_stepper.actor_objective == plain.loss.actor_loss


@pytest.mark.parametrize("override, message", [
    (["experimental.bc_anchor=-1"], "experimental.bc_anchor"),
    (["experimental.bc_anchor=5", "potential.kind=none"], "needs TD3 with a potential"),
    (["experimental.bc_anchor=5", "method.bc_lambda=0.1"], "no method.bc_lambda"),
    (["experimental.bc_anchor=5", "experimental.bc_anchor_until=0"], "bc_anchor_until"),
    (["experimental.bc_anchor=5", "td3.demo_batch_size=0"], "demo_batch_size must be > 0"),
])
def test_config_refuses_an_anchor_it_cannot_apply(override, message):
    from test_trainers import TINY, compose

    with pytest.raises(ValueError, match=message):
        validate_config(compose(*TINY, *override), 100)
