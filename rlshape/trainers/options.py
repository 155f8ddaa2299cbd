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
==================  ==================================  ===============================

An explicit value always wins, so ``td3.proposal=none`` alone gives back the
thesis's TD3 for every method, and the baselines (TD3, TD3+BC-init, TD3+BC(λ),
Q-filter) never get the reference. ``experimental.return_bound=auto`` (off by default) raises
the critic target to the demos' discounted returns on the same runs.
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


def use_return_bound(cfg: Any) -> bool:
    """Whether the TD3 critic target is raised to the demos' discounted returns
    (:mod:`rlshape.data.returns`): ``experimental.return_bound=demos``, or ``auto`` on a
    shaped, BC-initialised run; needs demo transitions in the critic batches."""
    if "td3" not in cfg or not cfg.td3.get("demo_critic_fraction"):
        return False
    choice = setting(cfg, "experimental.return_bound")
    return shaped_from_bc(cfg) if choice == "auto" else choice == "demos"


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
           "critic_start", "shaped_from_bc", "target_update_mode", "use_proposal", "use_return_bound"]
