"""Actor and critic networks for TD3 / SAC (thesis Appendix A: 3×256 MLPs), and
the exploration policy used by the recipes.
"""
from __future__ import annotations

from typing import Sequence

import torch
from tensordict.nn import NormalParamExtractor, TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.data import Bounded
from torchrl.modules import (
    MLP,
    AdditiveGaussianModule,
    EGreedyModule,
    ProbabilisticActor,
    TanhModule,
    TanhNormal,
    ValueOperator,
)


def make_td3_actor(
    observation_dim: int,
    action_spec: Bounded,
    hidden: Sequence[int] = (256, 256, 256),
    device: torch.device | str = "cpu",
) -> TensorDictSequential:
    """Deterministic actor ``π(s) ∈ [low, high]``: MLP then a tanh onto the bounds.

    Keys: ``"observation"`` → ``"action"``.
    """
    action_dim = action_spec.shape[-1]
    mlp = MLP(in_features=observation_dim, out_features=action_dim,
              num_cells=list(hidden), activation_class=nn.ReLU, device=device)
    return TensorDictSequential(
        TensorDictModule(mlp, in_keys=["observation"], out_keys=["param"]),
        TanhModule(in_keys=["param"], out_keys=["action"], spec=action_spec),
    )


def make_sac_actor(
    observation_dim: int,
    action_spec: Bounded,
    hidden: Sequence[int] = (256, 256, 256),
    device: torch.device | str = "cpu",
) -> ProbabilisticActor:
    """Squashed-Gaussian actor (eq 3.11). Keys: ``"observation"`` → ``"action"``."""
    action_dim = action_spec.shape[-1]
    mlp = MLP(in_features=observation_dim, out_features=2 * action_dim,
              num_cells=list(hidden), activation_class=nn.ReLU, device=device)
    net = nn.Sequential(mlp, NormalParamExtractor(scale_mapping="biased_softplus_1.0"))
    module = TensorDictModule(net, in_keys=["observation"], out_keys=["loc", "scale"])
    return ProbabilisticActor(
        module,
        in_keys=["loc", "scale"],
        spec=action_spec,
        distribution_class=TanhNormal,
        distribution_kwargs={"low": action_spec.space.low, "high": action_spec.space.high},
        return_log_prob=False,
    )


def make_critic(
    observation_dim: int,
    action_dim: int,
    hidden: Sequence[int] = (256, 256, 256),
    device: torch.device | str = "cpu",
    layer_norm: bool = False,
) -> ValueOperator:
    """Q(s, a) MLP. Keys: ``"observation"``, ``"action"`` → ``"state_action_value"``.

    ``layer_norm``: Linear → LayerNorm → ReLU in every hidden layer (as RLPD's
    critics, Ball et al. 2023). LayerNorm bounds how far the critic's output can
    grow away from the data, which is what throws a BC-initialised actor off in the
    first updates (``benchmarks/results/levers``). Not in the thesis; off by default.
    The fused update (:mod:`rlshape.objectives.fused_td3`) does not plan LayerNorm
    layers: such a critic runs through TorchRL's own vmapped call.
    """
    if layer_norm and not hidden:
        raise ValueError("layer_norm=True needs at least one hidden layer")
    norm = dict(norm_class=nn.LayerNorm,
                norm_kwargs=[{"normalized_shape": h} for h in hidden]) if layer_norm else {}
    mlp = MLP(in_features=observation_dim + action_dim, out_features=1,
              num_cells=list(hidden), activation_class=nn.ReLU, device=device, **norm)
    return ValueOperator(mlp, in_keys=["observation", "action"])


def make_exploration_policy(
    actor: TensorDictModule,
    action_spec: Bounded,
    *,
    noise_std: float = 0.2,
    random_prob: float = 0.2,
    device: torch.device | str = "cpu",
) -> TensorDictSequential:
    """Actor + Gaussian noise ``noise_std·max_a`` + uniform random actions with
    probability ``random_prob`` (the original code's exploration on Reach-2D and
    Fetch, DESIGN §6). Deterministic evaluation bypasses both."""
    high = action_spec.space.high.abs().max().item()
    modules = [actor]
    if noise_std > 0:
        modules.append(AdditiveGaussianModule(
            action_spec, sigma_init=noise_std * high, sigma_end=noise_std * high,
            annealing_num_steps=1, device=device,
        ))
    if random_prob > 0:
        modules.append(EGreedyModule(action_spec, eps_init=random_prob,
                                     eps_end=random_prob, annealing_num_steps=1, device=device))
    return TensorDictSequential(*modules)


__all__ = ["make_td3_actor", "make_sac_actor", "make_critic", "make_exploration_policy",
           "make_potential"]


def make_potential(
    kind: str,
    observation_dim: int,
    action_dim: int,
    *,
    ensemble: int = 2,
    scale: float = 1.0,
    grad_penalty: float | None = None,
    **kwargs,
):
    """An unfitted potential: ``"nf"`` (:class:`FlowPotential`), ``"gan"``
    (:class:`GANPotential`), wrapped in an :class:`EnsemblePotential` of
    ``ensemble`` independently initialised members when ``ensemble > 1``;
    ``"none"`` returns ``None``. ``kwargs`` go to the member constructor."""
    from rlshape.potentials import EnsemblePotential, FlowPotential, GANPotential

    classes = {"nf": FlowPotential, "flow": FlowPotential, "gan": GANPotential}
    if kind in (None, "none"):
        return None
    if kind not in classes:
        raise ValueError(f"unknown potential kind {kind!r}; expected 'nf', 'gan' or 'none'")
    if ensemble < 1:
        raise ValueError(f"ensemble size must be >= 1, got {ensemble}")
    if grad_penalty is not None:
        kwargs["grad_penalty"] = grad_penalty
    members = [classes[kind](observation_dim, action_dim, scale=scale, **kwargs)
               for _ in range(ensemble)]
    return members[0] if ensemble == 1 else EnsemblePotential(members)
