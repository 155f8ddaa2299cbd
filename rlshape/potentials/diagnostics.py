"""Diagnostics of a learned potential (thesis §5.4).

* :func:`potential_vs_noise` — the Φ–σ² curve (fig 5.3/5.4): mean and std of Φ over
  demo pairs perturbed by ε ~ N(0, σ² I). It shows a *decreasing region* (Φ falls as
  the pairs leave the demos; its width is set by η, its height by k) followed by a
  *flat region*. :meth:`NoiseCurve.width` measures the decreasing region honestly:
  the σ at which mean Φ has fallen by a given fraction of its total drop.
* :func:`potential_ordering` — mean Φ at the demo pairs, at the demo states with the
  exploration noise on the demo actions, and with uniform random actions: shaping
  guides only if the three are in that order (Φ highest on the demos, fig 5.3).
* :func:`plot_potential_vs_noise` — plot one or several curves against σ².
* :func:`plot_potential_heatmap` — Φ over a 2-D state plane for a fixed action
  (fig 5.2).

Plots draw on a ``matplotlib.figure.Figure`` with the Agg canvas (no pyplot state,
works headless); pass ``path`` to save a PNG.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, Mapping, Sequence

import torch
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from tensordict import TensorDictBase
from torch import Tensor

from .base import InputNormalizer, PotentialBase, check_demos

__all__ = ["NoiseCurve", "PotentialOrdering", "plot_potential_heatmap", "plot_potential_vs_noise",
           "potential_ordering", "potential_vs_noise"]


@dataclass
class NoiseCurve:
    """Result of :func:`potential_vs_noise` (all lists have one entry per σ)."""

    sigmas: list[float]
    variances: list[float]  # σ², the x-axis of the thesis's plots
    mean: list[float]  # mean Φ over the perturbed pairs
    std: list[float]  # std of Φ over the perturbed pairs
    space: str = "raw"
    num_samples: int = 0
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def __getitem__(self, key: str) -> Any:  # dict-style access: curve["mean"]
        return getattr(self, key)

    def keys(self) -> list[str]:
        return list(self.to_dict())

    def width(self, fraction: float = 0.5) -> float:
        """σ at which mean Φ has dropped by ``fraction`` of (Φ(σ₀) − Φ(σ_last)).

        Linear interpolation between grid points; ``inf`` if it never drops that far
        (including a curve that does not decrease at all).
        """
        top, bottom = self.mean[0], self.mean[-1]
        if not top > bottom:
            return float("inf")
        level = top - fraction * (top - bottom)
        for i in range(1, len(self.sigmas)):
            if self.mean[i] <= level:
                m0, m1, s0, s1 = self.mean[i - 1], self.mean[i], self.sigmas[i - 1], self.sigmas[i]
                t = 0.0 if m0 == m1 else (m0 - level) / (m0 - m1)
                return s0 + t * (s1 - s0)
        return float("inf")


def _normalizer(potential: PotentialBase) -> InputNormalizer:
    if hasattr(potential, "normalizer"):
        return potential.normalizer
    if hasattr(potential, "members"):  # ensembles: members share the demo statistics
        return _normalizer(potential.members[0])
    raise ValueError(f"{type(potential).__name__} has no input normaliser; use space='raw'")


@torch.no_grad()
def potential_vs_noise(
    potential: PotentialBase,
    demos: TensorDictBase,
    sigmas: Sequence[float],
    *,
    num_samples: int = 1024,
    seed: int = 0,
    space: str = "raw",
    scale: Any = None,
) -> NoiseCurve:
    """Φ–σ² curve of §5.4.

    For each σ, draws ``num_samples`` demo pairs (uniformly, with replacement), adds
    ε ~ N(0, σ²) to both s and a and evaluates Φ.

    Args:
        potential: any potential with ``.potential(obs, act, scale=...)``.
        demos: TensorDict ``[N]`` with "observation" and "action".
        sigmas: noise standard deviations (σ, not σ²); 0 gives Φ on the demos.
        num_samples: pairs per σ.
        seed: seed of the sampling and the noise (same pairs for every σ).
        space: ``"raw"`` (default; the thesis: noise on (s, a) as given) or
            ``"normalised"`` (noise in demo-std units, ε_i ~ N(0, σ² σ_i²)).
        scale: the k used; ``None`` (default) gives the unscaled Φ/k, pass a number
            for k·Φ/k or ``potential.scale`` for the potential's own scale.
    """
    if space not in ("raw", "normalised"):
        raise ValueError(f"space must be 'raw' or 'normalised', got {space!r}")
    if num_samples < 1:
        raise ValueError(f"num_samples must be >= 1, got {num_samples}")
    sigmas = [float(s) for s in sigmas]
    if not sigmas or any(s < 0 for s in sigmas):
        raise ValueError(f"sigmas must be a non-empty list of values >= 0, got {sigmas}")
    obs, act = check_demos(demos, potential.observation_dim, potential.action_dim)
    gen = torch.Generator().manual_seed(seed)
    idx = torch.randint(obs.shape[0], (num_samples,), generator=gen)
    obs, act = obs[idx].float(), act[idx].float()
    if space == "normalised":
        norm = _normalizer(potential)
        obs_unit, act_unit = norm.obs_scale.cpu(), norm.act_scale.cpu()
    else:
        obs_unit, act_unit = torch.ones(obs.shape[-1]), torch.ones(act.shape[-1])
    eps_obs = torch.randn(obs.shape, generator=gen) * obs_unit
    eps_act = torch.randn(act.shape, generator=gen) * act_unit
    means, stds = [], []
    for s in sigmas:
        phi = potential.potential(obs + s * eps_obs, act + s * eps_act, scale=scale).squeeze(-1)
        means.append(float(phi.mean()))
        stds.append(float(phi.std(unbiased=False)))
    return NoiseCurve(sigmas, [s * s for s in sigmas], means, stds, space, num_samples)


@dataclass
class PotentialOrdering:
    """Result of :func:`potential_ordering`: mean Φ (k = 1) at three sets of pairs."""

    demo: float  # at the demo pairs (s_d, a_d)
    noisy: float  # at (s_d, clamp(a_d + N(0, noise²)))
    random: float  # at (s_d, a ~ uniform on the action box)
    noise: float

    @property
    def ordered(self) -> bool:
        """``demo > noisy > random``: Φ falls off away from the demonstrated actions."""
        return self.demo > self.noisy > self.random

    def as_dict(self) -> dict[str, Any]:
        return {**asdict(self), "ordered": self.ordered}


@torch.no_grad()
def potential_ordering(
    potential: PotentialBase,
    demos: TensorDictBase,
    *,
    noise: float = 0.2,
    action_low: float | Tensor = -1.0,
    action_high: float | Tensor = 1.0,
    seed: int = 0,
) -> PotentialOrdering:
    """Mean unscaled Φ at every demo state with three actions: the demonstrated one,
    the demonstrated one plus ε ~ N(0, ``noise``²) clamped to the action box (the
    recipes' exploration noise is 0.2), and one drawn uniformly from the box.

    Potential-based shaping (eq 3.19) pushes the policy up Φ's slope, so it guides
    towards the demonstrations only if Φ is highest there and falls off around them
    (§5.4, fig 5.3): ``result.ordered`` checks ``demo > noisy > random``.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from rlshape.potentials import FlowPotential, potential_ordering
        >>> _ = torch.manual_seed(0)
        >>> obs = torch.rand(64, 2)
        >>> demos = TensorDict({"observation": obs, "action": -obs}, [64])
        >>> phi = FlowPotential(2, 2)
        >>> _ = phi.fit(demos, epochs=2, progress=False)
        >>> r = potential_ordering(phi, demos)
        >>> sorted(r.as_dict())
        ['demo', 'noise', 'noisy', 'ordered', 'random']
    """
    if not noise > 0:
        raise ValueError(f"noise must be > 0, got {noise}")
    obs, act = check_demos(demos, potential.observation_dim, potential.action_dim)
    obs, act = obs.float(), act.float()
    low = torch.as_tensor(action_low, dtype=act.dtype).expand(act.shape[-1])
    high = torch.as_tensor(action_high, dtype=act.dtype).expand(act.shape[-1])
    if not bool((high > low).all()):
        raise ValueError(f"action_high must be above action_low, got {action_low}, {action_high}")
    gen = torch.Generator().manual_seed(seed)
    noisy = torch.maximum(torch.minimum(act + noise * torch.randn(act.shape, generator=gen),
                                        high), low)
    uniform = low + (high - low) * torch.rand(act.shape, generator=gen)
    means = [float(potential.potential(obs, a, scale=None).mean()) for a in (act, noisy, uniform)]
    return PotentialOrdering(*means, noise=float(noise))


def _axes(ax: Axes | None) -> Axes:
    if ax is not None:
        return ax
    fig = Figure(figsize=(5, 3.5))
    FigureCanvasAgg(fig)
    return fig.add_subplot(1, 1, 1)


def _save(ax: Axes, path: Any) -> None:
    if path is not None:
        ax.figure.tight_layout()
        ax.figure.savefig(path, dpi=120)


def plot_potential_vs_noise(
    result_or_results: NoiseCurve | Mapping[str, NoiseCurve] | Sequence[NoiseCurve],
    ax: Axes | None = None,
    path: Any = None,
) -> Axes:
    """Plot mean Φ ± std against σ² for one curve, a ``{label: curve}`` mapping or a list.

    The x-axis is σ² on a symmetric-log scale (linear near 0). Returns the Axes;
    saves a PNG to ``path`` if given.
    """
    if isinstance(result_or_results, NoiseCurve):
        items = [("Φ", result_or_results)]
    elif isinstance(result_or_results, Mapping):
        items = list(result_or_results.items())
    else:
        items = [(f"curve {i}", c) for i, c in enumerate(result_or_results)]
    ax = _axes(ax)
    positive = [v for _, c in items for v in c.variances if v > 0]
    for label, c in items:
        mean, std = torch.tensor(c.mean), torch.tensor(c.std)
        (line,) = ax.plot(c.variances, mean, marker="o", ms=3, label=label)
        ax.fill_between(c.variances, mean - std, mean + std, alpha=0.2, color=line.get_color())
    if positive:
        ax.set_xscale("symlog", linthresh=min(positive))
    ax.set_xlabel("σ² of the perturbation")
    ax.set_ylabel("Φ (mean ± std)")
    ax.set_title("Φ–σ² curve")
    ax.legend(fontsize="small")
    _save(ax, path)
    return ax


@torch.no_grad()
def plot_potential_heatmap(
    potential: PotentialBase,
    action: Sequence[float] | Tensor,
    *,
    xlim: tuple[float, float] = (-1.0, 1.0),
    ylim: tuple[float, float] = (-1.0, 1.0),
    resolution: int = 100,
    demos: TensorDictBase | None = None,
    path: Any = None,
    ax: Axes | None = None,
    scale: Any = None,
) -> Axes:
    """Φ(s, a) over the 2-D state plane for a fixed action ``a`` (thesis fig 5.2).

    Needs ``observation_dim == 2``. ``demos`` (optional) overlays the demo states.
    ``scale`` as in :func:`potential_vs_noise` (default unscaled). The grid values
    are kept on the Axes as ``ax.potential_grid`` (Tensor ``[resolution, resolution]``,
    rows along y). Returns the Axes; saves a PNG to ``path`` if given.
    """
    if potential.observation_dim != 2:
        raise ValueError(
            f"plot_potential_heatmap needs 2-D states, got observation_dim={potential.observation_dim}"
        )
    action = torch.as_tensor(action, dtype=torch.float32)
    if action.shape != (potential.action_dim,):
        raise ValueError(f"action must have shape ({potential.action_dim},), got {tuple(action.shape)}")
    xs = torch.linspace(*xlim, resolution)
    ys = torch.linspace(*ylim, resolution)
    gy, gx = torch.meshgrid(ys, xs, indexing="ij")
    states = torch.stack([gx, gy], -1)
    grid = potential.potential(states, action, scale=scale).squeeze(-1)
    ax = _axes(ax)
    im = ax.imshow(grid.numpy(), origin="lower", extent=(*xlim, *ylim), aspect="auto", cmap="viridis")
    ax.figure.colorbar(im, ax=ax, label="Φ")
    if demos is not None:
        obs = demos.get("observation")
        ax.scatter(obs[:, 0], obs[:, 1], s=6, c="red", label="demo states")
        ax.legend(fontsize="small", loc="upper left")
    ax.set_xlabel("s₁")
    ax.set_ylabel("s₂")
    ax.set_title(f"Φ(s, a={[round(float(v), 3) for v in action]})")
    ax.potential_grid = grid
    _save(ax, path)
    return ax
