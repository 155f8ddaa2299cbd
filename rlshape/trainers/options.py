"""The TD3 recipe options that go beyond the thesis, and what their ``auto`` means.

A frozen copy of the BC actor kept as a reference (:mod:`rlshape.models.proposals`)
is the lever that holds the demonstrator's competence while the critic learns; three
companions make the critic informative before the actor moves. ``auto`` turns the
reference on for a *shaped, BC-initialised* TD3 run (a potential, ``bc.epochs > 0``,
no TD3+BC(λ) term, not ``bc.only``), and each companion follows the reference:

==================  ==================================  ===============================
key                 with the reference (``auto``)        without (the thesis, Appendix A)
==================  ==================================  ===============================
``td3.proposal``    ``bc``                               ``none``
``td3.critic_init`` ``pessimistic`` (−1/(1−γ))           ``default`` (PyTorch's init)
``td3.actor_lr``    ``1e-4``                             ``1e-3``
``td3.target_update`` ``step`` (after each actor update) ``epoch`` (Algorithm 2 l.20-22)
``td3.bc_anchor``   the task's ``env.bc_anchor``          off
==================  ==================================  ===============================

Two more per-task defaults ride on the anchor (:func:`task_stabilisers`): on an
anchored run with a flow potential, ``experimental.critic_layer_norm=auto`` takes the
task's ``env.critic_layer_norm`` and an unset ``potential.fit.observation_smoothing``
the task's ``env.observation_smoothing``. They were measured as a pair on Fetch
PickAndPlace (LayerNorm critic, Φ fitted on demo states smoothed by 0.5 demo stds):
over twelve seeds at 160k the lowest evaluation in the first 40k env steps rose from
0.63 to 0.80 on average, all twelve seeds ended at success 1.0 (ten before) and the
mean final return rose from −7.0 to −6.2, though evaluations below 0.9 after 40k were
a little more frequent (1.25 per run against 1.08; ``benchmarks/results/pp_anchor``).
PegInsertion sets the same pair (``benchmarks/results/peg3d_anchor``).

The BC anchor (``td3.bc_anchor``, :func:`bc_anchor_weight`) adds ``w_t·‖π(s_d) − a_d‖²``
to the shaped actor objective, with ``w_t`` falling linearly from ``w₀`` to 0 at
``td3.bc_anchor_until`` env steps. It is a per-task default: a task's env config sets
``bc_anchor`` / ``bc_anchor_until`` where it was measured to help: Fetch PickAndPlace
(100, to 20000 env steps) and PegInsertion (100, to 8000). On PickAndPlace the shaped
actor left the demonstrated actions within the first 400 updates and the run fell from
the BC actor's success to 0.0–0.3 at 8k env steps on every seed measured; with the
anchor π stays at the demonstrated actions while the critic learns from the reference's
data, then RL takes over (``benchmarks/results/pp_anchor``). On PegInsertion the
default fell to 0.0–0.4 in its first 16k steps on about half the seeds; a shorter
anchor suits it because held to 20k the return stays at the BC actor's until 20k
(``benchmarks/results/peg3d_anchor``).

An explicit value always wins, so ``td3.proposal=none`` alone gives back the
thesis's TD3 for every method, and the baselines (TD3, TD3+BC-init, TD3+BC(λ),
Q-filter) never get the reference.
"""
from __future__ import annotations

from typing import Any

from rlshape.config import setting
from rlshape.models import pessimistic_value

#: the actor's learning rate beside a reference proposal, and the thesis's (Appendix A)
REFERENCE_ACTOR_LR = 1e-4
THESIS_ACTOR_LR = 1e-3


def shaped_from_bc(cfg: Any, algo: str = "td3") -> bool:
    """A run of ``algo`` (``"td3"``, or ``"sac"``) with a potential, BC pre-training
    and no TD3+BC(λ) term: the runs on which the ``auto`` options are on."""
    return (algo in cfg and cfg.potential.kind not in (None, "none") and cfg.bc.epochs > 0
            and setting(cfg, "method.bc_lambda") is None and not cfg.bc.get("only", False))


def algorithm(cfg: Any) -> tuple[str, Any]:
    """``("td3" | "sac", that config section)``."""
    algo = "td3" if "td3" in cfg else "sac"
    return algo, cfg[algo]


def use_proposal(cfg: Any) -> bool:
    """Whether a recipe config uses the BC actor as an action proposal:
    ``td3.proposal=bc`` (``sac.proposal=bc`` in the SAC recipe), or ``auto`` on a
    shaped, BC-initialised run."""
    if "td3" not in cfg and "sac" not in cfg:
        return False
    algo, section = algorithm(cfg)
    choice = section.get("proposal", "none")
    return shaped_from_bc(cfg, algo) if choice == "auto" else choice == "bc"


def bc_anchor_weight(cfg: Any) -> float:
    """``w₀`` of the decaying BC anchor (``td3.bc_anchor``), 0 when off. ``auto``: the
    task's ``env.bc_anchor`` on a shaped, BC-initialised TD3 run with the reference
    proposal and demo states in the actor batches (``td3.demo_batch_size > 0``), else
    off; ``null`` is off; a number is used as given (its consistency is checked by
    :func:`rlshape.config.validate_config`)."""
    value = setting(cfg, "td3.bc_anchor")  # the SAC recipe has no td3 section: None
    if value == "auto":
        on = shaped_from_bc(cfg) and use_proposal(cfg) and cfg.td3.get("demo_batch_size", 0) > 0
        value = setting(cfg, "env.bc_anchor") if on else None
    return float(value or 0.0)


def task_stabilisers(cfg: Any) -> bool:
    """Whether the run takes its task's ``env.critic_layer_norm`` and
    ``env.observation_smoothing``: a TD3 run with the BC anchor on
    (:func:`bc_anchor_weight`) and a flow potential, the runs they were measured on."""
    return bc_anchor_weight(cfg) > 0 and cfg.potential.kind in ("nf", "flow")


def critic_layer_norm(cfg: Any) -> bool:
    """``experimental.critic_layer_norm``; ``auto``: the task's ``env.critic_layer_norm``
    where :func:`task_stabilisers` holds, else off."""
    value = setting(cfg, "experimental.critic_layer_norm")
    if value == "auto":
        value = task_stabilisers(cfg) and setting(cfg, "env.critic_layer_norm")
    return bool(value)


def observation_smoothing(cfg: Any) -> float | None:
    """``potential.fit.observation_smoothing``; unset: the task's
    ``env.observation_smoothing`` where :func:`task_stabilisers` holds, else ``None``
    (the potential's own default)."""
    value = setting(cfg, "potential.fit.observation_smoothing")
    if value is None and task_stabilisers(cfg):
        value = setting(cfg, "env.observation_smoothing")
    return None if value is None else float(value)


def bc_anchor_end(cfg: Any) -> int:
    """The env step at which the BC anchor's weight reaches 0 (``td3.bc_anchor_until``;
    ``auto``: the task's ``env.bc_anchor_until``); unset: ``td3.proposal_until``, else the
    run's ``env.total_frames``."""
    value = setting(cfg, "td3.bc_anchor_until")
    if value == "auto":
        value = setting(cfg, "env.bc_anchor_until")
    return int(value or setting(cfg, "td3.proposal_until") or cfg.env.total_frames)


def critic_start(cfg: Any, section: Any) -> float | None:
    """The critic's initial output (``critic_init``): ``−1/(1−γ)`` for
    ``pessimistic`` (``auto``: with the reference proposal), else ``None``."""
    choice = section.get("critic_init", "default")
    on = use_proposal(cfg) if choice == "auto" else choice == "pessimistic"
    return pessimistic_value(section.gamma) if on else None


def actor_learning_rate(cfg: Any, section: Any) -> float:
    """``actor_lr``; ``auto``: :data:`REFERENCE_ACTOR_LR` with the reference
    proposal, :data:`THESIS_ACTOR_LR` without."""
    value = section.get("actor_lr", THESIS_ACTOR_LR)
    if value == "auto":
        return REFERENCE_ACTOR_LR if use_proposal(cfg) else THESIS_ACTOR_LR
    return float(value)


def target_update_mode(cfg: Any, section: Any) -> str:
    """``target_update``: ``epoch`` or ``step``; ``auto``: ``step`` with the
    reference proposal, ``epoch`` without."""
    value = section.get("target_update", "epoch")
    if value == "auto":
        return "step" if use_proposal(cfg) else "epoch"
    return str(value)


__all__ = ["REFERENCE_ACTOR_LR", "THESIS_ACTOR_LR", "actor_learning_rate", "algorithm",
           "bc_anchor_end", "bc_anchor_weight", "critic_layer_norm", "critic_start",
           "observation_smoothing", "shaped_from_bc", "target_update_mode", "task_stabilisers",
           "use_proposal"]
