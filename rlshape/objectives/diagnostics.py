"""What the actor update sees: gradients of Q̃ and k·Φ at the policy's actions.

The actor of TD3 + shaping ascends ``Q̃(s, π(s)) + k·Φ(s, π(s))`` (eq 4.7). Whether
the demonstrations help depends on which of the two terms dominates the gradient
at the actions the policy takes, and on how far the policy has drifted from the
demonstrated actions. :func:`actor_diagnostics` measures exactly that, so a
collapse (the policy leaving the demonstrations within the first updates) can be
diagnosed from numbers rather than guessed. The recipes log these at every
evaluation (``metrics.csv`` columns ``diag/*``).
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import LossModule


def _critic_and_potential(loss: LossModule):
    """(Q̃ module, potential or None, k_t) of a TD3/SAC loss, shaped or not."""
    critic = loss.qvalue_network
    potential = getattr(loss, "potential", None)
    scale = float(getattr(loss, "scale", 1.0)) if potential is not None else 0.0
    return getattr(critic, "critic", critic), potential, scale


def _grad_stats(loss: LossModule, actor: TensorDictModuleBase, states: TensorDictBase,
                demo_actions: torch.Tensor | None = None) -> dict[str, float]:
    critic, potential, scale = _critic_and_potential(loss)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):  # SAC: its mode
        action = actor(states.select("observation").clone()).get("action")
    action = action.detach().requires_grad_(True)
    td = states.select("observation").clone().set("action", action)
    with loss.qvalue_network_params[0].to_module(loss.qvalue_network):
        q = critic(td.clone()).get("state_action_value")
    (g_q,) = torch.autograd.grad(q.sum(), action)
    out = {"q_tilde": q.mean().item(), "grad_q": g_q.norm(dim=-1).mean().item()}
    if potential is not None:
        phi = scale * potential(td.clone()).get(potential.out_keys[0])
        (g_phi,) = torch.autograd.grad(phi.sum(), action)
        norm = g_phi.norm(dim=-1)
        out.update(phi=phi.mean().item(), grad_phi=norm.mean().item(),
                   flat_phi=(norm < 1e-6).float().mean().item())
        out["q_total"] = out["q_tilde"] + out["phi"]
    if demo_actions is not None:
        out["drift"] = (action.detach() - demo_actions).norm(dim=-1).mean().item()
        td_demo = states.select("observation").clone().set("action", demo_actions)
        with torch.no_grad(), loss.qvalue_network_params[0].to_module(loss.qvalue_network):
            out["q_tilde_demo_action"] = critic(td_demo).get("state_action_value").mean().item()
        if potential is not None:
            with torch.no_grad():
                out["phi_demo_action"] = scale * potential(td_demo).get(
                    potential.out_keys[0]).mean().item()
    return out


def actor_diagnostics(
    loss: LossModule,
    actor: TensorDictModuleBase,
    rl_states: TensorDictBase,
    demos: TensorDictBase | None = None,
) -> dict[str, float]:
    """Diagnostics of the actor objective −(Q̃ + k·Φ)(s, π(s)) (eq 4.7).

    Args:
        loss: a TD3/SAC loss, shaped (:class:`PotentialShapingLoss`) or stock; its
            first critic copy is used.
        actor: the policy (``"observation"`` → ``"action"``); a stochastic (SAC) actor
            is read at its deterministic action (TorchRL's ``DETERMINISTIC``
            exploration type), as the evaluation reads it.
        rl_states: a batch of replay-buffer states (``"observation"``).
        demos: demonstration pairs (``"observation"``, ``"action"``), or ``None``.

    Returns:
        floats keyed ``rl/<name>`` and ``demo/<name>``: ``grad_q`` = mean ‖∇ₐQ̃‖ and
        ``grad_phi`` = mean ‖∇ₐ k·Φ‖ at ``a = π(s)``, ``flat_phi`` = the fraction of
        states where ∇ₐΦ is exactly 0 (Φ saturated), ``q_tilde`` / ``phi`` /
        ``q_total`` means at π(s); on demo states also ``drift`` = mean
        ‖π(s_d) − a_d‖ and ``q_tilde_demo_action`` / ``phi_demo_action`` at a_d.
    """
    was_training = actor.training
    actor.eval()
    try:
        stats = {f"rl/{k}": v for k, v in _grad_stats(loss, actor, rl_states).items()}
        if demos is not None and demos.numel() > 0:
            demo_stats = _grad_stats(loss, actor, demos, demos.get("action"))
            stats.update({f"demo/{k}": v for k, v in demo_stats.items()})
    finally:
        actor.train(was_training)
    return stats


__all__ = ["actor_diagnostics"]
