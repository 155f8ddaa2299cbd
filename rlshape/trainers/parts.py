"""The parts of a recipe run, one ``make_*`` per part, each from the recipe config.

:func:`~rlshape.trainers.builder.make_shaping_trainer` calls them in this order
(the config section ``td3`` or ``sac`` decides the algorithm):

1. :func:`make_networks`: the actor and the twin critic (eq 4.13 / 4.14's BC
   criterion comes with them);
2. :func:`make_loss`: TD3/SAC on the shaped MDP (``PotentialShapingLoss``), or the
   stock loss without a potential, with its target updater and optimisers;
3. :func:`make_replay_and_policy`: the buffers of Algorithm 2 (1-step, n-step, demo
   states, demo transitions, Φ(s,a) cached at insertion) and the policy that acts
   (the actor, or π against the frozen BC reference; TD3 adds exploration noise);
4. :func:`make_stepper`: one optimisation step of the Trainer (TD3 with its actor
   objective and target-update mode, or SAC).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import torch
from torchrl.objectives import SACLoss, TD3Loss

from rlshape.config import setting
from rlshape.data import ShapingReplay
from rlshape.models import (make_critic, make_exploration_policy, make_sac_actor, make_td3_actor,
                            observation_stats)
from rlshape.objectives import (FusedSACLoss, FusedTD3Loss, PotentialShapingLoss,
                                bc_anchored_actor_loss, td3_bc_actor_loss)
from rlshape.models.proposals import ProposalPolicy, ReferenceProposal
from rlshape.optim import SoftUpdate, make_adam
from rlshape.schedules import LinearDecaySchedule
from rlshape.trainers.options import (actor_learning_rate, algorithm, bc_anchor_end,
                                      bc_anchor_weight, critic_layer_norm, critic_start,
                                      target_update_mode, use_proposal)
from rlshape.trainers.steppers import ShapingSACStepper, ShapingTD3Stepper

__all__ = ["algorithm", "is_hybrid", "Networks", "LossParts", "ReplayParts", "make_networks",
           "make_loss", "make_replay_and_policy", "make_stepper"]


def is_hybrid(cfg: Any) -> bool:
    """A TD3+BC(λ) / Q-filter run (eq 5.1): ``method.bc_lambda`` is set."""
    return algorithm(cfg)[0] == "td3" and setting(cfg, "method.bc_lambda") is not None


@dataclass
class Networks:
    actor: Any
    critic: Any
    #: the BC pre-training criterion's arguments (TD3: MSE, eq 4.13; SAC: NLL, eq 4.14)
    bc_kwargs: dict


def make_networks(cfg: Any, task: Any, device: Any) -> Networks:
    """Actor and critic of ``[*hidden]`` layers; with ``obs_norm`` their inputs are
    standardised with the demos' state statistics (the thesis's original code);
    the critic starts at :func:`~rlshape.trainers.options.critic_start`."""
    algo, section = algorithm(cfg)
    obs_dim, act_dim, spec = task.observation_dim, task.action_dim, task.action_spec
    stats = observation_stats(task.demos["observation"]) if section.get("obs_norm", False) else None
    # BC early stopping, for both criteria (an old SAC config has neither key: DEFAULTS)
    bc_kwargs = dict(val_fraction=setting(cfg, "bc.val_fraction"),
                     patience=setting(cfg, "bc.patience"))
    if algo == "td3":
        actor = make_td3_actor(obs_dim, spec, section.hidden, device=device, obs_stats=stats)
        bc_kwargs.update(criterion="mse")
    else:
        actor = make_sac_actor(obs_dim, spec, section.hidden, device=device, obs_stats=stats)
        bc_kwargs.update(criterion="nll", action_low=spec.space.low, action_high=spec.space.high,
                         nll_beta=setting(cfg, "bc.nll_beta"))
    critic = make_critic(obs_dim, act_dim, section.hidden, device=device,
                         layer_norm=critic_layer_norm(cfg),
                         obs_stats=stats, initial_value=critic_start(cfg, section))
    return Networks(actor, critic, bc_kwargs)


@dataclass
class LossParts:
    loss: Any
    target_updater: SoftUpdate
    optim_actor: torch.optim.Optimizer
    optim_critic: torch.optim.Optimizer


def make_loss(cfg: Any, nets: Networks, potential: Any, schedule: Callable[[int], float],
              action_spec: Any) -> LossParts:
    """``PotentialShapingLoss(TD3Loss | SACLoss)`` with the potential and its k_t
    schedule (eq 4.5–4.11), or the fused stock loss without a potential; the value
    estimator at γ, a soft target updater at τ and Adam for actor and critic."""
    algo, section = algorithm(cfg)
    if algo == "td3":
        base, kwargs = TD3Loss, dict(policy_noise=section.policy_noise,
                                     noise_clip=section.noise_clip)
    else:
        base, kwargs = SACLoss, dict(alpha_init=section.alpha_init,
                                     fixed_alpha=section.fixed_alpha)
    kwargs.update(actor_network=nets.actor, qvalue_network=nets.critic, action_spec=action_spec,
                  loss_function="l2", num_qvalue_nets=2)
    if potential is not None:
        loss = PotentialShapingLoss(base, potential=potential, scale=schedule, **kwargs)
    else:  # batched twin critics (fused_td3.py / fused_sac.py)
        loss = (FusedTD3Loss if base is TD3Loss else FusedSACLoss)(**kwargs)
    loss.make_value_estimator(gamma=section.gamma)
    return LossParts(
        loss, SoftUpdate(loss, tau=section.tau),
        make_adam(loss.actor_network_params.values(True, True),
                  lr=actor_learning_rate(cfg, section)),
        make_adam(loss.qvalue_network_params.values(True, True), lr=section.critic_lr))


@dataclass
class ReplayParts:
    replay: ShapingReplay
    #: the policy that acts and is evaluated: the actor, or a ProposalPolicy over it
    acting: Any
    #: the frozen BC reference (TD3 with ``td3.proposal`` on), else ``None``
    reference: ReferenceProposal | None
    #: what the collector runs: ``acting`` with exploration noise (TD3), the actor (SAC)
    policy: Any


def make_replay_and_policy(cfg: Any, loss: Any, actor: Any, potential: Any, demos: Any,
                           action_spec: Any, device: Any) -> ReplayParts:
    """The replay of Algorithm 2 and the acting policy.

    TD3: demo states join the actor update with a potential or the TD3+BC(λ) term
    (§4.4.2); demo transitions join the critic batches of every method that uses
    the demos; the return bound and the BC reference follow their options
    (:mod:`rlshape.trainers.options`). SAC: the stochastic actor explores itself;
    demo states join its actor update with a potential, and demo transitions its
    critic batches with ``sac.demo_critic_fraction > 0``."""
    algo, section = algorithm(cfg)
    if algo != "td3":
        fraction = float(section.get("demo_critic_fraction", 0.0))  # 0: the thesis
        replay = ShapingReplay(
            section.buffer_size, section.batch_size, gamma=section.gamma, nstep=section.nstep,
            nstep_capacity=section.nstep_buffer_size,
            demos=demos if potential is not None or fraction > 0 else None,
            demo_batch_size=section.demo_batch_size if potential is not None else 0,
            potential=potential, demo_critic_fraction=fraction, device=device)
        acting, reference = _proposal(cfg, section, loss, actor)
        return ReplayParts(replay, acting, reference, acting)
    actor_demos = potential is not None or is_hybrid(cfg)  # demo states in the actor update
    critic_demos = actor_demos or cfg.bc.epochs > 0
    replay = ShapingReplay(
        section.buffer_size, section.batch_size, gamma=section.gamma, nstep=section.nstep,
        nstep_capacity=section.nstep_buffer_size,
        demos=demos if actor_demos or critic_demos else None,
        demo_batch_size=section.demo_batch_size if actor_demos else 0, potential=potential,
        demo_critic_fraction=section.demo_critic_fraction if critic_demos else 0.0,
        device=device)
    acting, reference = _proposal(cfg, section, loss, actor)
    policy = make_exploration_policy(acting, action_spec, noise_std=section.exploration_noise,
                                     random_prob=section.random_action_prob, device=device)
    return ReplayParts(replay, acting, reference, policy)


def _proposal(cfg: Any, section: Any, loss: Any, actor: Any) -> tuple[Any, Any]:
    """``(acting policy, reference)``: with the proposal option (IBRL-style,
    :mod:`rlshape.models.proposals`), a frozen copy of the BC actor competes with π
    in the bootstrap target and in acting; else ``(actor, None)``. SAC's reference
    and π sample their actions while collecting (SAC explores by its own noise)."""
    if not use_proposal(cfg):
        return actor, None
    reference = ReferenceProposal(actor)
    loss.set_bootstrap_proposal(reference)
    return ProposalPolicy(actor, reference, loss,
                          rule=section.get("proposal_rule", "confident")), reference


def bc_anchor_schedule(cfg: Any) -> LinearDecaySchedule:
    """The BC anchor's weight: ``td3.bc_anchor`` (:func:`~rlshape.trainers.options.bc_anchor_weight`)
    at env step 0, linearly to 0 at ``td3.bc_anchor_until``
    (:func:`~rlshape.trainers.options.bc_anchor_end`)."""
    return LinearDecaySchedule(bc_anchor_weight(cfg), start=0, window=bc_anchor_end(cfg))


def make_stepper(cfg: Any, parts: LossParts, replay: ShapingReplay) -> Any:
    """TD3: ``ShapingTD3Stepper`` with the policy delay, the critic warm-up, the
    TD3+BC(λ) / Q-filter actor objective (eq 5.1) on hybrid runs, the decaying BC
    anchor (``td3.bc_anchor``, :func:`bc_anchor_schedule`) and the target
    update after each actor update in ``td3.target_update=step`` mode. SAC:
    ``ShapingSACStepper`` (α learned unless fixed)."""
    algo, section = algorithm(cfg)
    loss = parts.loss
    if algo != "td3":
        optim_alpha = None if section.fixed_alpha else torch.optim.Adam([loss.log_alpha],
                                                                         lr=section.alpha_lr)
        return ShapingSACStepper(loss, parts.optim_actor, parts.optim_critic, optim_alpha,
                                 target_updater=parts.target_updater,
                                 critic_warmup=setting(cfg, "experimental.critic_warmup"))
    objective = None
    if is_hybrid(cfg):  # λ·J_TD3 on RL states + J_BC on demo pairs (eq 5.1)
        def objective(states):
            return td3_bc_actor_loss(loss, states, replay.sample_demos(),
                                     bc_lambda=setting(cfg, "method.bc_lambda"),
                                     q_filter=setting(cfg, "method.q_filter"))
    elif bc_anchor_weight(cfg) > 0:  # J_actor + w_t·J_BC, w_t → 0 (hybrid.py)
        weight = bc_anchor_schedule(cfg)

        def objective(states):
            w = weight(loss.step)
            return bc_anchored_actor_loss(loss, states, replay.sample_demos() if w > 0 else None,
                                          weight=w)
    per_step = target_update_mode(cfg, section) == "step"
    return ShapingTD3Stepper(
        loss, parts.optim_actor, parts.optim_critic, policy_delay=section.policy_delay,
        critic_warmup=setting(cfg, "experimental.critic_warmup"), actor_objective=objective,
        target_updater=parts.target_updater if per_step else None)
