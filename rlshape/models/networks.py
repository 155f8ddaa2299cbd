"""Actor and critic networks for TD3 / SAC (thesis Appendix A: 3×256 MLPs), and
the exploration policy used by the recipes.
"""
from __future__ import annotations

from typing import Sequence

from torch import Tensor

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


ObsStats = tuple[Tensor, Tensor]  # (loc, scale) of the observations


class Standardized(nn.Module):
    """``net(clip((x − loc) / scale, ±clip))`` with ``x`` the concatenated inputs.

    The input normalisation of the thesis's original code (HER-style):
    observations standardised with fixed statistics and clipped to ±5 std, so a
    centimetre matters to the network as much as the spread of the data does (raw
    gripper positions sit near 1.3 m and vary by a few cm). ``loc``/``scale`` are
    buffers (saved with ``state_dict``, never trained); action columns get loc 0 and
    scale 1, i.e. they pass unchanged (actions are already in [−1, 1]). Not in the
    thesis's text; the TD3 recipe's default (``td3.obs_norm=true``), off in the
    library's ``make_*`` functions unless ``obs_stats`` is given.
    """

    def __init__(self, net: nn.Module, loc: Tensor, scale: Tensor, clip: float = 5.0) -> None:
        super().__init__()
        if loc.shape != scale.shape or loc.ndim != 1:
            raise ValueError(f"loc and scale must be 1-d and alike, got {tuple(loc.shape)} "
                             f"and {tuple(scale.shape)}")
        if not (torch.isfinite(loc).all() and torch.isfinite(scale).all() and (scale > 0).all()):
            raise ValueError("normalisation statistics must be finite with scale > 0")
        self.net, self.clip = net, float(clip)
        self.register_buffer("loc", loc.detach().clone().float())
        self.register_buffer("scale", scale.detach().clone().float())

    @staticmethod
    def standardize(x: Tensor, loc: Tensor, scale: Tensor, clip: float) -> Tensor:
        return ((x - loc) / scale).clamp(-clip, clip)

    def forward(self, *inputs: Tensor) -> Tensor:
        x = torch.cat(inputs, -1) if len(inputs) > 1 else inputs[0]
        return self.net(self.standardize(x, self.loc, self.scale, self.clip))


def observation_stats(observations: Tensor, std_floor: float = 0.01) -> ObsStats:
    """Mean and std (floored at ``std_floor``, the original code's 0.01) of
    ``observations [N, obs_dim]``, e.g. the demonstrations' states."""
    if observations.ndim != 2 or observations.shape[0] < 2:
        raise ValueError(f"need [N >= 2, obs_dim] observations, got {tuple(observations.shape)}")
    if not torch.isfinite(observations).all():
        raise ValueError("observations contain NaN or inf: cannot normalise with them")
    obs = observations.detach().float()
    return obs.mean(0), obs.std(0).clamp_min(std_floor)


def _normalized(net: nn.Module, obs_stats: ObsStats | None, observation_dim: int,
                extra_dim: int = 0) -> nn.Module:
    if obs_stats is None:
        return net
    loc, scale = (t.reshape(-1).float() for t in obs_stats)
    if loc.shape[0] != observation_dim:
        raise ValueError(f"obs_stats are for {loc.shape[0]}-d observations, the network "
                         f"reads {observation_dim}")
    device = next(net.parameters()).device
    loc = torch.cat([loc, loc.new_zeros(extra_dim)])  # a critic's action columns: unchanged
    scale = torch.cat([scale, scale.new_ones(extra_dim)])
    return Standardized(net, loc.to(device), scale.to(device))


def make_td3_actor(
    observation_dim: int,
    action_spec: Bounded,
    hidden: Sequence[int] = (256, 256, 256),
    device: torch.device | str = "cpu",
    obs_stats: ObsStats | None = None,
) -> TensorDictSequential:
    """Deterministic actor ``π(s) ∈ [low, high]``: MLP then a tanh onto the bounds.

    Keys: ``"observation"`` → ``"action"``. ``obs_stats`` (loc, scale): the MLP
    reads standardised observations (:class:`Standardized`).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> actor = make_td3_actor(3, Bounded(-2.0, 2.0, shape=(2,)), hidden=[32])
        >>> out = actor(TensorDict({"observation": torch.randn(5, 3) * 100}, [5]))
        >>> out["action"].shape, bool(out["action"].abs().max() <= 2.0)
        (torch.Size([5, 2]), True)
    """
    action_dim = action_spec.shape[-1]
    mlp = MLP(in_features=observation_dim, out_features=action_dim,
              num_cells=list(hidden), activation_class=nn.ReLU, device=device)
    return TensorDictSequential(
        TensorDictModule(_normalized(mlp, obs_stats, observation_dim),
                         in_keys=["observation"], out_keys=["param"]),
        TanhModule(in_keys=["param"], out_keys=["action"], spec=action_spec),
    )


def make_sac_actor(
    observation_dim: int,
    action_spec: Bounded,
    hidden: Sequence[int] = (256, 256, 256),
    device: torch.device | str = "cpu",
    obs_stats: ObsStats | None = None,
) -> ProbabilisticActor:
    """Squashed-Gaussian actor (eq 3.11). Keys: ``"observation"`` → ``"action"``.
    ``obs_stats``: as :func:`make_td3_actor`.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> actor = make_sac_actor(3, Bounded(-1.0, 1.0, shape=(2,)), hidden=[32])
        >>> actor(TensorDict({"observation": torch.randn(5, 3)}, [5]))["action"].shape
        torch.Size([5, 2])
        >>> dist = actor.get_dist(TensorDict({"observation": torch.randn(5, 3)}, [5]))
        >>> dist.log_prob(torch.zeros(5, 2)).shape  # eq 4.14's NLL reads this
        torch.Size([5])
    """
    action_dim = action_spec.shape[-1]
    mlp = MLP(in_features=observation_dim, out_features=2 * action_dim,
              num_cells=list(hidden), activation_class=nn.ReLU, device=device)
    net = nn.Sequential(_normalized(mlp, obs_stats, observation_dim),
                        NormalParamExtractor(scale_mapping="biased_softplus_1.0"))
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
    obs_stats: ObsStats | None = None,
    initial_value: float | None = None,
) -> ValueOperator:
    """Q(s, a) MLP. Keys: ``"observation"``, ``"action"`` → ``"state_action_value"``.

    ``layer_norm``: Linear → LayerNorm → ReLU in every hidden layer (as RLPD's
    critics, Ball et al. 2023). LayerNorm bounds how far the critic's output can
    grow away from the data, which is what throws a BC-initialised actor off in the
    first updates (``benchmarks/results/levers``). Not in the thesis; off by default.
    The fused update (:mod:`rlshape.models.plans`) covers these layers.
    ``obs_stats`` (loc, scale): the observation columns of the input are
    standardised (:class:`Standardized`; the action columns pass unchanged).
    ``initial_value``: the output layer's bias starts there (its weights keep
    their default init), e.g. the pessimistic ``r_min / (1 − γ)`` of
    :func:`pessimistic_value`; ``None``: PyTorch's default init.

    Examples:
        A critic that starts at the value of never succeeding at γ = 0.95:

        >>> import torch
        >>> from tensordict import TensorDict
        >>> critic = make_critic(3, 2, hidden=[32], initial_value=pessimistic_value(0.95))
        >>> out = critic(TensorDict({"observation": torch.zeros(4, 3),
        ...                          "action": torch.zeros(4, 2)}, [4]))
        >>> out["state_action_value"].shape
        torch.Size([4, 1])
        >>> [m for m in critic.modules() if isinstance(m, torch.nn.Linear)][-1].bias
        Parameter containing:
        tensor([-20.], requires_grad=True)
    """
    if layer_norm and not hidden:
        raise ValueError("layer_norm=True needs at least one hidden layer")
    norm = dict(norm_class=nn.LayerNorm,
                norm_kwargs=[{"normalized_shape": h} for h in hidden]) if layer_norm else {}
    mlp = MLP(in_features=observation_dim + action_dim, out_features=1,
              num_cells=list(hidden), activation_class=nn.ReLU, device=device, **norm)
    if initial_value is not None:
        last = [m for m in mlp.modules() if isinstance(m, nn.Linear)][-1]
        with torch.no_grad():
            last.bias.fill_(float(initial_value))
    return ValueOperator(_normalized(mlp, obs_stats, observation_dim, action_dim),
                         in_keys=["observation", "action"])


def pessimistic_value(gamma: float, reward_min: float = -1.0) -> float:
    """``r_min / (1 − γ)``: the value of never reaching the goal under a reward of
    ``r_min`` per step, the lowest value the sparse tasks have.

    A critic that starts near 0 is *optimistic* on a −1-per-step task: every action
    it has not seen looks better than the demonstrated ones, whose values it has
    already pulled down, so a BC-initialised actor is drawn off the demonstrations
    within its first updates. Started at this floor, unseen actions look like
    failures, and values rise only where the data reach the goal."""
    if not 0.0 <= gamma < 1.0:
        raise ValueError(f"gamma={gamma} must be in [0, 1)")
    return float(reward_min) / (1.0 - float(gamma))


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
    Fetch). Deterministic evaluation bypasses both."""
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
           "pessimistic_value",
           "make_potential", "Standardized", "observation_stats"]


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
    ``"none"`` returns ``None``. ``kwargs`` go to the member constructor.

    Examples:
        >>> phi = make_potential("nf", 2, 2, ensemble=2, hidden_features=[16])
        >>> type(phi).__name__, len(phi.members), phi.in_keys, phi.out_keys
        ('EnsemblePotential', 2, ['observation', 'action'], ['potential'])
        >>> make_potential("none", 2, 2) is None
        True
    """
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
