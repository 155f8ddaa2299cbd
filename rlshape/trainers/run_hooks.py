"""The recipe run's Trainer hooks, registered in the order they act on a batch.

:func:`register_hooks` is the last part :func:`~rlshape.trainers.make_shaping_trainer`
assembles: BC pre-training (eq 4.13 / 4.14) and the frozen BC reference at the
Trainer's setup, the evaluation rows with their extra columns (k_t, the reference's
share, the ``diag/*`` actor diagnostics), Algorithm 2's one target update per epoch
(l.20-22) where it applies, the replay's extension with cached Φ(s, a) (and the n-step
buffer's clearing, l.23), the k_t schedule (§4.4.5), the demo states in the actor
update (§4.4.2), the loss log and the checkpoints.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any, Callable

import torch

from rlshape.config import setting
from rlshape.evaluation import evaluate
from rlshape.objectives import actor_diagnostics, pretrain_bc
from rlshape.models.proposals import ProposalPolicy
from rlshape.trainers.checkpoint import CheckpointHook
from rlshape.trainers.hooks import (
    BCPretrainHook,
    DemoActorStates,
    EvaluationHook,
    LossLogHook,
    ProposalHandoverHook,
    ProposalTurnsHook,
    ReferenceProposalHook,
    ScaleScheduleHook,
    ShapingReplayHook,
    TargetUpdateHook,
)
from rlshape.trainers.options import target_update_mode
from rlshape.trainers.parts import LossParts, Networks, ReplayParts, algorithm, is_hybrid
from rlshape.trainers.recorder import RunRecorder
from rlshape.trainers.run_folder import checkpoint_extras

__all__ = ["RunHooks", "register_hooks"]


@dataclass
class RunHooks:
    """The hooks a :class:`~rlshape.trainers.builder.ShapingRun` reports on."""

    evaluation: EvaluationHook
    checkpointing: CheckpointHook
    #: BC pre-training (``bc.epochs > 0``), else ``None``
    bc: BCPretrainHook | None


def register_hooks(trainer: Any, cfg: Any, *, task: Any, nets: Networks, parts: LossParts,
                   rp: ReplayParts, potential: Any, schedule: Callable[[int], float],
                   recorder: RunRecorder, run_dir: Path, config: dict,
                   device: torch.device) -> RunHooks:
    """Register the run's hooks on ``trainer`` (see the module docstring) and
    return those the run reports on."""
    algo, section = algorithm(cfg)
    hybrid = is_hybrid(cfg)
    actor, demos, eval_env = nets.actor, task.demos, task.eval_env
    loss, target_updater = parts.loss, parts.target_updater
    replay, acting, reference = rp.replay, rp.acting, rp.reference

    bc = None
    if cfg.bc.epochs > 0:
        bc = BCPretrainHook(partial(pretrain_bc, actor, demos.to(device), epochs=cfg.bc.epochs,
                                    batch_size=cfg.bc.batch_size, lr=cfg.bc.lr,
                                    progress=cfg.progress, seed=cfg.seed, **nets.bc_kwargs),
                            target_updater)
        bc.register(trainer)
    if reference is not None:  # after BC: the reference is the BC actor, then frozen
        cached = loss if hasattr(loss, "bootstrap_cache") else None  # π_ref(s') stored per row
        ReferenceProposalHook(reference, actor, replay=replay, loss=cached).register(trainer)
        until = setting(cfg, f"{algo}.proposal_until")
        if until is not None:  # then π acts alone (acting is the ProposalPolicy)
            ProposalHandoverHook(acting, at_frames=int(until)).register(trainer)
    turns = isinstance(acting, ProposalPolicy) and acting.rule == "turns"
    if turns:  # whole batches by π_ref and by π in turn
        ProposalTurnsHook(acting).register(trainer)
    ckpt_cfg = cfg.get("checkpoint") or {}
    checkpointing = CheckpointHook(run_dir / "checkpoints", every=ckpt_cfg.get("every"),
                                   keep=int(ckpt_cfg.get("keep", 2)),
                                   on_signal=bool(ckpt_cfg.get("on_signal", True)),
                                   extras=checkpoint_extras(config, potential))
    diag_demos = demos[torch.randperm(demos.shape[0], generator=torch.Generator().manual_seed(0))
                       [:256]].to(device)

    def extra_columns(step: int) -> dict:
        if algo == "sac":
            row = {"alpha": loss.log_alpha.exp().item(), "potential_scale": schedule(step)}
        else:
            row = {"potential_scale": schedule(step),
                   "potential_k": float(potential.scale) if potential is not None else 0.0}
        if isinstance(acting, ProposalPolicy):  # share of states where π_ref's action won
            row["proposal/reference_share"] = round(acting.reference_share, 4)
            acting.reset_share()
        if cfg.diagnostics and len(replay) > 0:  # ∇Q̃ vs ∇Φ at π(s), drift from the demos
            diag = actor_diagnostics(loss, actor, replay.buffer.sample(), diag_demos)
            row.update({f"diag/{k}": round(v, 5) for k, v in diag.items()})
        return row

    evaluated = actor if turns else acting  # turns: no mixture is ever played, π is evaluated
    evaluation = EvaluationHook(
        recorder, partial(evaluate, eval_env, evaluated, num_episodes=cfg.env.eval_episodes,
                          max_steps=cfg.env.horizon),
        every=cfg.env.eval_every, total_frames=cfg.env.total_frames, extra=extra_columns)
    evaluation.register(trainer)
    if algo == "td3" and target_update_mode(cfg, section) == "epoch":  # Algorithm 2 l.20-22
        TargetUpdateHook(target_updater).register(trainer)
    ShapingReplayHook(replay, clear_nstep=bool(section.get("nstep_clear", False)),
                      device=device).register(trainer)
    if potential is not None:
        ScaleScheduleHook(loss).register(trainer)
    if not hybrid:  # −(Q̃ + Φ) on RL and demo states (eq 4.7, §4.4.2)
        DemoActorStates(replay, actor.in_keys).register(trainer)
    LossLogHook(recorder, ("loss_qvalue",) if algo == "td3" else ("loss_qvalue", "loss_actor")
                ).register(trainer)
    checkpointing.register(trainer)
    return RunHooks(evaluation, checkpointing, bc)
