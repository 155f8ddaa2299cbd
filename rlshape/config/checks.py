"""Validation of the recipes' configs (``recipes/config/td3_shaping.yaml``,
``sac_shaping.yaml``): every number and choice is checked once the config is
composed, before an env is built or anything is fitted, and every problem found is
reported in one ``ValueError`` that names the key, its value and what is allowed.

:func:`validate_config` runs two kinds of checks:

* **ranges** (:data:`RANGES`): one rule per key, applied to the keys the config
  has: γ in (0, 1), τ in (0, 1], counts ≥ 1, rates and α > 0, probabilities and
  fractions in [0, 1], ``potential.scale`` ≥ 0 or ``auto``, switches true/false,
  and ``device`` one this machine has;
* **consistency**: names of tasks and potentials, ``nstep`` within the episode,
  the actor's demo batch within the demo set (when its size is known), options
  that need another one (``proposal=bc`` and ``bc.only`` need BC epochs), and no
  removed option (:data:`~rlshape.config.keys.REMOVED`) set.

The env and method *config groups* are checked by Hydra itself, which lists the
available options. The key layout, the old names and the defaults live in
:mod:`rlshape.config.keys`.
"""
from __future__ import annotations

import math
from typing import Any, Callable

import torch

from rlshape.config.keys import POTENTIAL_KINDS, REMOVED, lookup, setting

#: TorchRL logger names the recipes accept in ``logger.backends``
LOGGER_BACKENDS: tuple[str, ...] = ("csv", "tensorboard", "wandb", "mlflow")


def _number(value: Any) -> bool:
    return (isinstance(value, (int, float)) and not isinstance(value, bool)
            and math.isfinite(value))


def _integer(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def count(low: int = 1) -> tuple[Callable[[Any], bool], str]:
    return (lambda v: _integer(v) and v >= low), f"an integer >= {low}"


def interval(low: float, high: float, *, open_low: bool = False, open_high: bool = False
             ) -> tuple[Callable[[Any], bool], str]:
    def ok(v: Any) -> bool:
        return (_number(v) and (v > low if open_low else v >= low)
                and (v < high if open_high else v <= high))
    brackets = ("(" if open_low else "[") + f"{low:g}, {high:g}" + (")" if open_high else "]")
    return ok, f"a number in {brackets}"


def positive() -> tuple[Callable[[Any], bool], str]:
    return (lambda v: _number(v) and v > 0), "a number > 0"


def at_least_zero() -> tuple[Callable[[Any], bool], str]:
    return (lambda v: _number(v) and v >= 0), "a number >= 0"


def flag() -> tuple[Callable[[Any], bool], str]:
    return (lambda v: isinstance(v, bool)), "true or false"


def optional(rule: tuple[Callable[[Any], bool], str]) -> tuple[Callable[[Any], bool], str]:
    check, text = rule
    return (lambda v: v is None or check(v)), f"null or {text}"


def _scale_ok(v: Any) -> bool:
    return v == "auto" or (_number(v) and v >= 0)


def _hidden_ok(v: Any) -> bool:
    return (hasattr(v, "__len__") and not isinstance(v, str) and len(v) > 0
            and all(_integer(h) and h >= 1 for h in v))


#: the rule of every list of hidden-layer widths (networks, flows)
_HIDDEN = (_hidden_ok, "a non-empty list of layer widths >= 1")


_ALGO = {  # keys of the td3 / sac sections (each checked where the section has it)
    "gamma": interval(0, 1, open_low=True, open_high=True),
    "tau": interval(0, 1, open_low=True),
    "batch_size": count(1), "demo_batch_size": count(0), "buffer_size": count(1),
    "nstep_buffer_size": count(1), "policy_delay": count(1),
    "actor_lr": (lambda v: v == "auto" or (_number(v) and v > 0), "a number > 0 or auto"),
    "critic_lr": positive(), "alpha_lr": positive(),
    "alpha_init": positive(), "policy_noise": at_least_zero(), "noise_clip": at_least_zero(),
    "exploration_noise": at_least_zero(), "random_action_prob": interval(0, 1),
    "fixed_alpha": flag(), "obs_norm": flag(), "nstep_clear": flag(),
    "hidden": _HIDDEN,
}
#: one rule per config key: (check, what is allowed)
RANGES: dict[str, tuple[Callable[[Any], bool], str]] = {
    "seed": count(0),
    "threads": (lambda v: v == "auto" or (_integer(v) and v >= 1), "auto or an integer >= 1"),
    "progress": flag(), "skip_done": flag(), "resume": flag(), "overwrite": flag(),
    "diagnostics": flag(), "deterministic": flag(),
    "env.total_frames": count(1), "env.frames_per_batch": count(1),
    "env.updates_per_batch": count(1), "env.eval_every": count(1),
    "env.eval_episodes": count(1), "env.horizon": count(1), "env.init_random_frames": count(0),
    "env.demo_episodes": count(1), "env.num_envs": count(1),
    "env.gamma": interval(0, 1, open_low=True, open_high=True),
    "env.optimal_return": optional((_number, "a number")),
    "demos.episodes": count(1), "demos.noise": at_least_zero(),
    "potential.ensemble": count(1),
    "potential.flow_hidden": _HIDDEN, "potential.flow_transforms": count(1),
    "potential.scale": (_scale_ok, "a number >= 0 or auto"),
    "potential.auto_scale.target": positive(), "potential.auto_scale.gradient": positive(),
    "potential.fit.grad_penalty": optional(at_least_zero()),
    "potential.fit.epochs": optional(count(1)), "potential.fit.val_fraction": optional(
        interval(0, 1, open_high=True)),
    "potential.fit.action_smoothing": optional(at_least_zero()),
    "potential.fit.observation_smoothing": optional(at_least_zero()),
    "potential.fit.action_std_floor": optional(positive()),
    "potential.fit.offset_margin": optional(at_least_zero()),
    "potential.decay_start": optional(count(0)), "potential.decay_window": optional(count(1)),
    "method.bc_lambda": optional(at_least_zero()), "method.q_filter": flag(),
    "experimental.negatives": optional(interval(0, 1)),
    "experimental.floor_margin": optional(at_least_zero()),
    "experimental.distill": flag(), "experimental.critic_warmup": count(0),
    "experimental.critic_layer_norm": (lambda v: isinstance(v, bool) or v == "auto",
                                       "true or false, or auto"),
    "td3.bc_anchor": (lambda v: v is None or v == "auto" or (_number(v) and v >= 0),
                      "null, auto or a number >= 0"),
    "td3.bc_anchor_until": (lambda v: v is None or v == "auto" or (_integer(v) and v >= 1),
                            "null, auto or an integer >= 1"),
    "env.bc_anchor": optional(at_least_zero()), "env.bc_anchor_until": optional(count(1)),
    "env.critic_layer_norm": optional(flag()),
    "env.observation_smoothing": optional(at_least_zero()),
    "bc.epochs": count(0), "bc.batch_size": count(1), "bc.lr": positive(),
    "bc.val_fraction": interval(0, 1, open_high=True), "bc.patience": count(1),
    "bc.only": flag(), "bc.nll_beta": at_least_zero(),
    "checkpoint.keep": count(1),
    "checkpoint.on_signal": flag(),
    **{f"{algo}.{key}": rule for algo in ("td3", "sac") for key, rule in _ALGO.items()},
}


def _show(value: Any) -> str:
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, str):
        return repr(value)
    if hasattr(value, "__len__") and not isinstance(value, str):
        return str(list(value))
    return str(value)


def device_problem(spec: Any) -> str | None:
    """Why ``device=<spec>`` cannot be used on this machine, or ``None``."""
    if spec == "auto":
        return None
    try:
        device = torch.device(spec)
    except (RuntimeError, TypeError) as err:
        return f"device={spec!r} is not a device ({err}); use auto, cpu or cuda[:N]"
    if device.type == "cuda":
        if not torch.cuda.is_available():
            return (f"device={spec!r}: this machine has no CUDA device "
                    "(torch.cuda.is_available() is False); use device=auto or cpu")
        if device.index is not None and device.index >= torch.cuda.device_count():
            return (f"device={spec!r}: this machine has {torch.cuda.device_count()} CUDA "
                    f"device(s)")
    elif device.type == "mps" and not torch.backends.mps.is_available():
        return f"device={spec!r}: MPS is not available here; use device=auto or cpu"
    elif device.type not in ("cpu", "cuda", "mps"):
        return f"device={spec!r}: only cpu, cuda[:N] and mps are supported"
    return None


def range_problems(cfg: Any) -> list[str]:
    """One line per key of ``cfg`` outside its range (:data:`RANGES`), and the device."""
    problems = []
    for key, (ok, allowed) in RANGES.items():
        present, value = lookup(cfg, key)
        if present and not ok(value):
            problems.append(f"{key}={_show(value)} must be {allowed}")
    present, spec = lookup(cfg, "device")
    if present and (problem := device_problem(spec)):
        problems.append(problem)
    present, start = lookup(cfg, "potential.decay_start")
    if present and start is not None and lookup(cfg, "potential.decay_window")[1] is None:
        problems.append("potential.decay_start needs potential.decay_window (env steps to 0)")
    total, batch = lookup(cfg, "env.total_frames")[1], lookup(cfg, "env.frames_per_batch")[1]
    if _integer(total) and _integer(batch) and 1 <= total < batch:
        problems.append(f"env.total_frames={total} must be at least one collected batch "
                        f"(env.frames_per_batch={batch})")
    envs = lookup(cfg, "env.num_envs")[1]
    if _integer(envs) and envs > 1:
        for key in ("env.frames_per_batch", "env.eval_episodes"):
            value = lookup(cfg, key)[1]
            if _integer(value) and value % envs:
                problems.append(f"{key}={value} must be a multiple of env.num_envs={envs} "
                                "(each collected batch and evaluation steps every env alike)")
    present, backends = lookup(cfg, "logger.backends")
    if present and backends != "auto":
        names = [backends] if isinstance(backends, str) else list(backends or [])
        unknown = [b for b in names if b not in LOGGER_BACKENDS]
        if unknown or not names:
            problems.append(f"logger.backends={_show(backends)} must be auto or a list of "
                            f"{', '.join(LOGGER_BACKENDS)}")
    if lookup(cfg, "resume")[1] is True and lookup(cfg, "overwrite")[1] is True:
        problems.append("resume=true and overwrite=true contradict each other: resume "
                        "continues the run's checkpoint, overwrite deletes it")
    return problems


def validate_config(cfg: Any, num_demo_pairs: int | None = None) -> None:
    """Refuse a recipe config whose values are out of range, contradict each other
    or the task; ``ValueError`` lists every problem found.

    Called by the recipes before anything is built (``num_demo_pairs=None``) and
    again once the demos are known. ``cfg`` holds ``env``, ``potential`` and one
    algorithm section, ``td3`` or ``sac``; the keys it lacks are not checked.
    Besides :func:`range_problems`: ``env.name`` is a task and ``potential.kind``
    a potential (the valid names are listed); ``1 <= nstep <= env.horizon``; the
    demo batch of the actor update (used with a potential or ``method.bc_lambda``)
    is not above ``num_demo_pairs``; ``td3.demo_critic_fraction`` lies in
    ``[0, 1)``; ``td3.target_update`` is ``epoch``, ``step`` or ``auto``;
    ``potential.auto_scale.rule`` is ``drop`` or ``gradient``; ``bc.only`` and
    ``td3.proposal=bc`` / ``sac.proposal=bc`` have BC epochs; ``td3.critic_init``
    and ``td3.proposal_rule`` are among their choices, the TD3-only options are not
    set for SAC, and no removed option is set.
    """
    from rlshape.envs import TASK_NAMES
    from rlshape.models.proposals import PROPOSALS, SELECTION_RULES
    from rlshape.potentials.autoscale import AUTO_SCALE_RULES

    problems = range_problems(cfg)
    if cfg.env.name not in TASK_NAMES:
        problems.append(f"env.name={cfg.env.name!r} is not a known task; valid: "
                        f"{', '.join(TASK_NAMES)}")
    kind = cfg.potential.kind
    if kind is not None and kind not in POTENTIAL_KINDS:
        problems.append(f"potential.kind={kind!r} is not a potential; valid: "
                        f"{', '.join(POTENTIAL_KINDS)}")
    rule = setting(cfg, "potential.auto_scale.rule")
    if rule not in AUTO_SCALE_RULES:
        problems.append(f"potential.auto_scale.rule={rule!r} must be "
                        + " or ".join(repr(r) for r in AUTO_SCALE_RULES))
    algo = "td3" if "td3" in cfg else "sac"
    section = cfg[algo]
    horizon = cfg.env.get("horizon")
    if _integer(section.nstep) and _integer(horizon) and not 1 <= section.nstep <= horizon:
        problems.append(f"{algo}.nstep={section.nstep} must be between 1 and the episode "
                        f"length env.horizon={horizon}")
    uses_demos = kind not in (None, "none") or setting(cfg, "method.bc_lambda") is not None
    batch = section.demo_batch_size
    if _integer(batch) and (batch < 0 or (uses_demos and num_demo_pairs is not None
                                          and batch > num_demo_pairs)):
        problems.append(f"{algo}.demo_batch_size={batch} must be between 0 and the "
                        f"{num_demo_pairs} demo pairs (raise demos.episodes or lower it)")
    fraction = section.get("demo_critic_fraction")
    if fraction is not None and not (_number(fraction) and 0.0 <= fraction < 1.0):
        problems.append(f"{algo}.demo_critic_fraction={fraction} must be in [0, 1)")
    target_update = section.get("target_update")
    if target_update is not None and target_update not in ("epoch", "step", "auto"):
        problems.append(f"{algo}.target_update={target_update!r} must be 'epoch', 'step' or "
                        "'auto'")
    bc = cfg.get("bc")
    init = section.get("critic_init", "default")
    if init not in ("auto", "default", "pessimistic"):
        problems.append(f"{algo}.critic_init={init!r} must be 'auto', 'default' or 'pessimistic'")
    for key, (inert, why) in REMOVED.items():
        present, value = lookup(cfg, key)
        if present and value != inert:
            problems.append(f"{key}={value!r}: the option was removed ({why}); drop it")
    if algo != "td3" and (setting(cfg, "method.bc_lambda") is not None
                          or setting(cfg, "method.q_filter")):
        problems.append("method.bc_lambda / method.q_filter (TD3+BC(λ), eq 5.1) are TD3 "
                        "baselines; the SAC recipe has none")
    anchor = setting(cfg, "td3.bc_anchor") if algo == "td3" else None
    if _number(anchor) and anchor > 0:  # an explicit w₀; auto is off where it cannot apply
        if kind in (None, "none") or setting(cfg, "method.bc_lambda") is not None:
            problems.append("td3.bc_anchor (a decaying BC term in the shaped actor objective) "
                            "needs TD3 with a potential (potential.kind=nf|gan) and no "
                            "method.bc_lambda")
        elif _integer(batch) and batch == 0:
            problems.append("td3.bc_anchor draws its demo pairs from the actor's demo batch: "
                            "td3.demo_batch_size must be > 0")
    proposal = section.get("proposal", "none")
    if proposal not in PROPOSALS:
        problems.append(f"{algo}.proposal={proposal!r} must be one of {', '.join(PROPOSALS)}")
    elif section.get("proposal_rule", "confident") not in SELECTION_RULES:
        problems.append(f"{algo}.proposal_rule={section.get('proposal_rule')!r} must be one of "
                        f"{', '.join(SELECTION_RULES)}")
    elif not ((until := setting(cfg, f"{algo}.proposal_until")) is None
              or (type(until) is int and until > 0)):  # not a bool, not a float
        problems.append(f"{algo}.proposal_until={until!r} must be a number of env steps > 0 "
                        "or null (never)")
    elif proposal == "bc" and (bc is None or bc.epochs <= 0):
        problems.append(f"{algo}.proposal=bc needs bc.epochs > 0 (the reference is the BC actor)")
    if bc is not None and bc.get("only") and bc.get("epochs", 1) <= 0:
        problems.append("bc.only=true needs bc.epochs > 0 (it evaluates the BC-trained actor)")
    every = (cfg.get("checkpoint") or {}).get("every")
    if every is not None and not (_integer(every) and every > 0):
        problems.append(f"checkpoint.every={every!r} must be a positive number of env steps "
                        "(or null: checkpoints on SIGINT/SIGTERM only)")
    if problems:
        raise ValueError("inconsistent config:\n  " + "\n  ".join(dict.fromkeys(problems)))


__all__ = ["LOGGER_BACKENDS", "RANGES", "device_problem", "range_problems", "validate_config"]
