"""Learned shaping potentials Φ(s, a) (thesis §4.2, §4.4.4) and their diagnostics (§5.4).

* :class:`FlowPotential` — Φ = k·log(p_ψ(s,a) + b), p_ψ a MAF (eq 4.1).
* :class:`GANPotential` — Φ = k·(D_ψ(s,a) − b), D_ψ a WGAN-GP critic (eq 4.2).
* :class:`EnsemblePotential` — mean of K potentials, trainable batched (§4.4.4).
* :class:`DistilledPotential` — opt-in: a fitted potential regressed into a small MLP
  (faster updates; a different, approximate potential).
* :func:`potential_vs_noise` / :func:`plot_potential_vs_noise` — the Φ–σ² curve (§5.4);
* :func:`potential_ordering` — Φ at the demos > with noisy actions > with random actions;
  :func:`plot_potential_heatmap` — Φ over a 2-D state plane (fig 5.2);
  :func:`auto_scale` — k from the Φ–σ² drop at the exploration noise.

All potentials are TensorDictModules with ``in_keys == ["observation", "action"]`` and
``out_keys == ["potential"]``; ``potential(obs, act)`` is the scaled value,
``potential(obs, act, scale=None)`` / ``raw(obs, act)`` the unscaled one.
"""
from .autoscale import action_noise_drop, action_noise_gradient, auto_scale
from .base import InputNormalizer, PotentialBase
from .distilled import DistilledPotential
from .diagnostics import (NoiseCurve, PotentialOrdering, plot_potential_heatmap,
                          plot_potential_vs_noise, potential_ordering, potential_vs_noise)
from .ensemble import EnsemblePotential
from .flow import FlowPotential
from .gan import GANPotential

__all__ = [
    "action_noise_drop",
    "auto_scale",
    "action_noise_gradient",
    "DistilledPotential",
    "EnsemblePotential",
    "FlowPotential",
    "GANPotential",
    "InputNormalizer",
    "NoiseCurve",
    "PotentialBase",
    "plot_potential_heatmap",
    "plot_potential_vs_noise",
    "potential_vs_noise",
    "PotentialOrdering",
    "potential_ordering",
]
