"""The recipe's potential from its ``potential`` config: built, fitted (batched over the
ensemble), scaled (``scale: auto``) and frozen; and the k_t schedule of its
``decay_start`` / ``decay_window`` keys (§4.4.5)."""
from __future__ import annotations

from typing import Any

import torch

from rlshape.config import regroup_config, setting
from rlshape.trainers.options import observation_smoothing


def fit_potential_from_config(cfg: Any, demos, observation_dim: int, action_dim: int, *,
                              seed: int, progress: bool, device: torch.device,
                              exploration_noise: float | None = None,
                              gamma: float | None = None, fit: bool = True):
    """Build, fit (batched over the ensemble) and freeze the potential described by
    a recipe config's ``potential`` group; ``None`` when ``potential.kind=none``.

    ``cfg`` is the whole recipe config (or its ``potential`` section alone, in which
    the flat key names of earlier versions are accepted): ``potential.{kind, ensemble, scale}``,
    ``potential.flow_hidden`` (NF only; [256, 256] where the config lacks it, as before it existed),
    ``potential.flow_transforms`` (NF only; 4 where the config lacks it),
    ``potential.fit.*`` (each ``null`` means the potential's own default),
    ``potential.auto_scale.*`` and the opt-in ``experimental.{negatives,
    floor_margin, distill, compute_dtype}`` (missing keys: :data:`rlshape.config.DEFAULTS`).

    A flow's ``potential.fit.action_smoothing`` left at ``null`` is set to
    ``exploration_noise`` (when given): Φ then keeps its slope towards the
    demonstrated actions out to the noise the exploring policy adds (see
    ``PotentialBase.smoothing_std``). ``potential.scale=auto`` chooses k after
    fitting with :func:`rlshape.potentials.auto_scale` (needs ``exploration_noise``
    and ``gamma``) by ``potential.auto_scale.rule`` (``gradient``: k from Φ's slope
    with target ``auto_scale.gradient``; ``drop``: the thesis's §5.4 rule with
    target ``auto_scale.target``), and prints it. ``experimental.distill=true``
    then replaces the fitted potential by a
    :class:`~rlshape.potentials.DistilledPotential` fitted to it;
    ``experimental.compute_dtype`` (e.g. ``bfloat16``) sets
    :attr:`PotentialBase.compute_dtype`. ``fit=False`` returns the potential
    unfitted (a resumed run loads its fitted weights and k from the checkpoint)."""
    from rlshape.models import make_potential

    if "potential" not in cfg:  # the ``potential`` section alone, maybe in the flat layout
        cfg = regroup_config({"potential": cfg})
    section = cfg.potential
    kind = section.kind

    def opt(key: str) -> Any:
        return setting(cfg, key)

    # options every potential takes, then those of one kind only (the others'
    # constructors do not accept them)
    own = {"nf": ("potential.fit.offset_margin",), "flow": ("potential.fit.offset_margin",),
           "gan": ("experimental.negatives", "experimental.floor_margin")}.get(kind, ())
    keys = ("potential.fit.action_smoothing", "potential.fit.action_std_floor", *own)
    extra = {key.rpartition(".")[2]: float(value) for key in keys
             if (value := opt(key)) is not None}
    if (smoothing := observation_smoothing(cfg)) is not None:  # unset: the task's, if any
        extra["observation_smoothing"] = smoothing
    if kind in ("nf", "flow"):
        extra["hidden_features"] = tuple(int(h) for h in opt("potential.flow_hidden"))
        extra["num_transforms"] = int(opt("potential.flow_transforms"))
        if "action_smoothing" not in extra and exploration_noise:
            extra["action_smoothing"] = float(exploration_noise)
    auto = section.scale == "auto"
    if auto and (exploration_noise is None or gamma is None):
        raise ValueError("potential.scale=auto needs the exploration noise and gamma")
    potential = make_potential(kind, observation_dim, action_dim, ensemble=section.ensemble,
                               scale=1.0 if auto else float(section.scale),
                               grad_penalty=opt("potential.fit.grad_penalty"), **extra)
    if potential is None:
        return None
    distill, dtype = opt("experimental.distill"), opt("experimental.compute_dtype")
    if not fit:
        if distill:
            from rlshape.potentials import DistilledPotential

            potential = DistilledPotential(observation_dim, action_dim)
        if dtype:
            potential.compute_dtype = str(dtype)
        return potential.to(device)
    fit_kwargs = {key: opt(f"potential.fit.{key}") for key in ("epochs", "val_fraction")}
    # val_fraction 0: fit on every demo pair (Algorithm 2)
    potential.fit(demos, progress=progress, seed=seed,
                  **{k: v for k, v in fit_kwargs.items() if v is not None})
    if auto:
        from rlshape.potentials import auto_scale

        k = auto_scale(potential, demos, exploration_noise=exploration_noise, gamma=gamma,
                       target=float(opt("potential.auto_scale.target")), seed=seed,
                       rule=str(opt("potential.auto_scale.rule")),
                       gradient_target=float(opt("potential.auto_scale.gradient")))
        print(f"potential.scale=auto: k = {k:.3g}")
    if distill:  # opt-in: a small MLP Φ_d ≈ Φ replaces Φ
        from rlshape.potentials import DistilledPotential

        potential = DistilledPotential.distill(potential, demos, seed=seed,
                                               exploration_noise=exploration_noise or 0.2)
        h = potential.history
        print(f"experimental.distill: held-out RMSE {h['val_rmse'][-1]:.3g} "
              f"(std of Φ {h['teacher_std']:.3g})")
    if dtype:  # opt-in: the frozen Φ's matmuls in bf16
        potential.compute_dtype = str(dtype)
    return potential.to(device)


def schedule_from_config(cfg: Any):
    """Constant k, or linear decay to 0 from ``decay_start`` over ``decay_window``
    (``cfg`` is the ``potential`` group)."""
    from rlshape.schedules import ConstantSchedule, LinearDecaySchedule

    if cfg.decay_start is None:
        return ConstantSchedule(1.0)
    return LinearDecaySchedule(1.0, int(cfg.decay_start), int(cfg.decay_window))


__all__ = ["fit_potential_from_config", "schedule_from_config"]
