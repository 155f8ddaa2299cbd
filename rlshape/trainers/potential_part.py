"""The recipe's potential from its ``potential`` config: built, fitted (batched over the
ensemble), scaled (``scale: auto``) and frozen; and the k_t schedule of its
``schedule`` config (§4.4.3)."""
from __future__ import annotations

from typing import Any

import torch

from rlshape.config import AUTO_SCALE_DEFAULTS


def fit_potential_from_config(cfg: Any, demos, observation_dim: int, action_dim: int, *,
                              seed: int, progress: bool, device: torch.device,
                              exploration_noise: float | None = None,
                              gamma: float | None = None, fit: bool = True):
    """Build, fit (batched over the ensemble) and freeze the potential described by
    a recipe's ``potential`` config; ``None`` when ``cfg.kind == "none"``.

    A flow's ``action_smoothing`` left at ``null`` is set to ``exploration_noise``
    (when given): Φ then keeps its slope towards the demonstrated actions out to
    the noise the exploring policy adds (see ``PotentialBase.smoothing_std``).
    ``scale: auto`` chooses k after fitting with
    :func:`rlshape.potentials.auto_scale` (needs ``exploration_noise`` and
    ``gamma``), by ``auto_scale_rule`` (missing: ``gradient``, k from Φ's slope
    with target ``auto_scale_gradient``; ``drop``: the thesis's §5.4 rule with
    target ``auto_scale_target``), and prints it. ``distill: true``
    (opt-in, e.g. ``+potential.distill=true``) then replaces the fitted potential by
    a :class:`~rlshape.potentials.DistilledPotential` fitted to it. ``compute_dtype``
    (opt-in, e.g. ``bfloat16``) sets :attr:`PotentialBase.compute_dtype`.
    ``fit=False`` returns the potential unfitted (a resumed run loads its fitted
    weights and k from the checkpoint)."""
    from rlshape.models import make_potential

    # options every potential takes, then those of one kind only (the others' constructors
    # do not accept them); null means the potential's own default
    own = {"nf": ("offset_margin",), "flow": ("offset_margin",),
           "gan": ("negatives", "floor_margin")}.get(cfg.kind, ())
    extra = {k: float(cfg[k]) for k in ("action_smoothing", "observation_smoothing",
                                        "action_std_floor", *own) if cfg.get(k) is not None}
    if cfg.kind in ("nf", "flow") and "action_smoothing" not in extra and exploration_noise:
        extra["action_smoothing"] = float(exploration_noise)
    auto = cfg.scale == "auto"
    if auto and (exploration_noise is None or gamma is None):
        raise ValueError("potential.scale=auto needs the exploration noise and gamma")
    potential = make_potential(cfg.kind, observation_dim, action_dim, ensemble=cfg.ensemble,
                               scale=1.0 if auto else float(cfg.scale),
                               grad_penalty=cfg.grad_penalty, **extra)
    if potential is not None and not fit:
        if cfg.get("distill"):
            from rlshape.potentials import DistilledPotential

            potential = DistilledPotential(observation_dim, action_dim)
        if cfg.get("compute_dtype"):
            potential.compute_dtype = str(cfg.compute_dtype)
        return potential.to(device)
    if potential is not None:
        fit_kwargs = {} if cfg.epochs is None else {"epochs": cfg.epochs}
        if cfg.get("val_fraction") is not None:  # 0: fit on every demo pair (Algorithm 2)
            fit_kwargs["val_fraction"] = cfg.val_fraction
        potential.fit(demos, progress=progress, seed=seed, **fit_kwargs)
        if auto:
            from rlshape.potentials import auto_scale

            opts = {key: cfg.get(key, value) for key, value in AUTO_SCALE_DEFAULTS.items()}
            k = auto_scale(potential, demos, exploration_noise=exploration_noise, gamma=gamma,
                           target=float(opts["auto_scale_target"]), seed=seed,
                           rule=str(opts["auto_scale_rule"]),
                           gradient_target=float(opts["auto_scale_gradient"]))
            print(f"potential.scale=auto: k = {k:.3g}")
        if cfg.get("distill"):  # opt-in: a small MLP Φ_d ≈ Φ replaces Φ
            from rlshape.potentials import DistilledPotential

            potential = DistilledPotential.distill(potential, demos, seed=seed,
                                                   exploration_noise=exploration_noise or 0.2)
            h = potential.history
            print(f"potential.distill: held-out RMSE {h['val_rmse'][-1]:.3g} "
                  f"(std of Φ {h['teacher_std']:.3g})")
        if cfg.get("compute_dtype"):  # opt-in: the frozen Φ's matmuls in bf16
            potential.compute_dtype = str(cfg.compute_dtype)
        potential.to(device)
    return potential


def schedule_from_config(cfg: Any):
    """Constant k, or linear decay to 0 from ``decay_start`` over ``decay_window``."""
    from rlshape.schedules import ConstantSchedule, LinearDecaySchedule

    if cfg.decay_start is None:
        return ConstantSchedule(1.0)
    return LinearDecaySchedule(1.0, int(cfg.decay_start), int(cfg.decay_window))


__all__ = ["fit_potential_from_config", "schedule_from_config"]
