"""The hybrid RL + BC baselines of thesis §5.1: TD3+BC(λ) and TD3+BC+Q-filter.

* TD3+BC (eq 5.1): ``J = λ·J_TD3 + J_BC`` with ``J_TD3 = −Q(s, π(s))`` over RL
  states and ``J_BC = ‖π(s_d) − a_d‖²`` (eq 4.13) over demonstration pairs.
* Q-filter (Nair et al.): the BC term only where the critic prefers the
  demonstrated action, ``Q(s_d, a_d) > Q(s_d, π(s_d))``.

These bias the policy towards the demonstrations (the thesis's point of
comparison); shaping (:class:`~rlshape.objectives.PotentialShapingLoss`) does not.

* A BC anchor (not in the thesis; recipe key ``experimental.bc_anchor``):
  ``J = J_actor + w_t·J_BC``, the shaped actor objective (eq 4.7) plus the BC term
  with a weight that decays to 0, so the demonstrations hold the actor only early.
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.objectives import TD3Loss


def td3_bc_actor_loss(
    loss: TD3Loss,
    states: TensorDictBase,
    demos: TensorDictBase,
    *,
    bc_lambda: float,
    q_filter: bool = False,
    action_key: str = "action",
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """``λ·J_TD3(states) + J_BC(demos)`` (eq 5.1), optionally Q-filtered.

    Args:
        loss: the TD3 loss whose actor and (first) critic are used.
        states: RL states for the TD3 term (``"observation"``).
        demos: demonstration pairs (``"observation"``, ``"action"``) for the BC term.
        bc_lambda: λ, the weight of the TD3 objective (thesis: 1e-1 … 1e-4).
        q_filter: keep the BC term only where ``Q(s_d, a_d) > Q(s_d, π(s_d))``.

    Returns:
        the loss and ``{"loss_td3", "loss_bc", "q_filter_fraction"}``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> from torchrl.objectives import TD3Loss
        >>> from rlshape.models import make_critic, make_td3_actor
        >>> spec = Bounded(-1.0, 1.0, shape=(2,))
        >>> loss = TD3Loss(actor_network=make_td3_actor(3, spec, [8]),
        ...                qvalue_network=make_critic(3, 2, [8]), action_spec=spec)
        >>> states = TensorDict({"observation": torch.randn(4, 3)}, [4])
        >>> demos = TensorDict({"observation": torch.randn(4, 3), "action": torch.zeros(4, 2)}, [4])
        >>> total, parts = td3_bc_actor_loss(loss, states, demos, bc_lambda=1e-2, q_filter=True)
        >>> bool(torch.isclose(total, 1e-2 * parts["loss_td3"] + parts["loss_bc"]))
        True
        >>> 0.0 <= float(parts["q_filter_fraction"]) <= 1.0  # the share of pairs kept
        True
    """
    if bc_lambda < 0:
        raise ValueError(f"bc_lambda must be >= 0, got {bc_lambda}")
    loss_td3, _ = loss.actor_loss(states)
    loss_bc, keep = _bc_term(loss, demos, q_filter, action_key)
    return bc_lambda * loss_td3 + loss_bc, {
        "loss_td3": loss_td3.detach(), "loss_bc": loss_bc.detach(),
        "q_filter_fraction": keep.mean().detach(),
    }


def bc_anchored_actor_loss(
    loss: TD3Loss,
    states: TensorDictBase,
    demos: TensorDictBase | None,
    *,
    weight: float,
    action_key: str = "action",
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """``J_actor(states) + w·J_BC(demos)``: the loss's own actor objective (for a
    shaped loss ``−(Q̃ + k_t·Φ)`` at π(s), eq 4.7) plus the BC term of eq 4.13
    with weight ``w``. At ``w = 0`` it is the actor loss alone (the BC term is
    not evaluated, and ``demos`` may be ``None``).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> from torchrl.objectives import TD3Loss
        >>> from rlshape.models import make_critic, make_td3_actor
        >>> spec = Bounded(-1.0, 1.0, shape=(2,))
        >>> loss = TD3Loss(actor_network=make_td3_actor(3, spec, [8]),
        ...                qvalue_network=make_critic(3, 2, [8]), action_spec=spec)
        >>> states = TensorDict({"observation": torch.randn(4, 3)}, [4])
        >>> demos = TensorDict({"observation": torch.randn(4, 3), "action": torch.zeros(4, 2)}, [4])
        >>> total, parts = bc_anchored_actor_loss(loss, states, demos, weight=10.0)
        >>> bool(torch.isclose(total, parts["loss_actor_rl"] + 10.0 * parts["loss_bc"]))
        True
    """
    if not weight >= 0:
        raise ValueError(f"the BC anchor's weight must be >= 0, got {weight}")
    loss_actor, _ = loss.actor_loss(states)
    if weight == 0:
        return loss_actor, {"loss_actor_rl": loss_actor.detach()}
    loss_bc, _ = _bc_term(loss, demos, False, action_key)
    return loss_actor + weight * loss_bc, {
        "loss_actor_rl": loss_actor.detach(), "loss_bc": loss_bc.detach()}


def _bc_term(loss: TD3Loss, demos: TensorDictBase, q_filter: bool,
             action_key: str) -> tuple[torch.Tensor, torch.Tensor]:
    """``mean ‖π(s_d) − a_d‖²`` over the demo pairs (eq 4.13), optionally only where
    ``Q(s_d, a_d) > Q(s_d, π(s_d))`` (Q-filter); and the kept share's mask."""
    obs = demos.select(*loss.actor_network.in_keys)
    with loss.actor_network_params.to_module(loss.actor_network):
        pred = loss.actor_network(obs.clone()).get(action_key)
    error = (pred - demos.get(action_key)).pow(2).sum(-1)
    keep = torch.ones_like(error)
    if q_filter:
        with torch.no_grad(), loss.qvalue_network_params[0].to_module(loss.qvalue_network):
            critic_keys = loss.qvalue_network.in_keys
            q_demo = loss.qvalue_network(demos.select(*critic_keys, strict=False).clone())
            q_pi = loss.qvalue_network(obs.clone().set(action_key, pred.detach()))
            key = loss.tensor_keys.state_action_value
            keep = (q_demo.get(key) > q_pi.get(key)).reshape(error.shape).to(error.dtype)
    return (error * keep).mean(), keep


__all__ = ["td3_bc_actor_loss", "bc_anchored_actor_loss"]
