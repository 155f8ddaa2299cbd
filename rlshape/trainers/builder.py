"""``make_shaping_trainer(cfg, run_dir)``: the recipes' TorchRL Trainer, assembled.

TD3 or SAC (the config section ``td3`` or ``sac`` decides), with a fitted,
frozen potential (``potential.kind=nf|gan``) or without one
(``potential.kind=none``: plain TD3/SAC, + BC-init with ``bc.epochs > 0``, the
TD3+BC(λ) / Q-filter baselines with ``method.bc_lambda``, BC alone with
``bc.only``). Start-up comes from :mod:`rlshape.config` (validation),
:mod:`rlshape.runtime` (device, threads, seeds), :mod:`rlshape.tasks` (envs, demos),
:mod:`rlshape.trainers.potential_part` (the potential and its k_t schedule) and
:mod:`rlshape.trainers.recorder` (the run's records); the networks, loss, replay, policy and
stepper from :mod:`rlshape.trainers.parts`, the hooks from
:mod:`rlshape.trainers.run_hooks`; the loop is a :class:`torchrl.trainers.Trainer`
with an rlshape stepper and hooks (:mod:`rlshape.trainers.steppers`,
:mod:`rlshape.trainers.hooks`) and checkpointing
(:mod:`rlshape.trainers.checkpoint`). Config keys read besides the recipes' sections:
``resume``, ``deterministic``, ``checkpoint.every``, ``checkpoint.keep``,
``checkpoint.on_signal``.
"""
from __future__ import annotations

import contextlib
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from omegaconf import OmegaConf
from torchrl.checkpoint import Checkpoint
from torchrl.collectors import Collector
from torchrl.trainers import Trainer

from rlshape.config import setting, validate_config
from rlshape.data import ShapingReplay
from rlshape.runtime import apply_threads, seed_everything, select_device
from rlshape.tasks import make_task
from rlshape.trainers.checkpoint import CheckpointHook, latest_checkpoint, open_checkpoint
from rlshape.trainers.hooks import BCPretrainHook, EvaluationHook
from rlshape.trainers.options import critic_start, use_proposal
from rlshape.trainers.parts import (algorithm, is_hybrid, make_loss, make_networks,
                                    make_replay_and_policy, make_stepper)
from rlshape.trainers.potential_part import fit_potential_from_config, schedule_from_config
from rlshape.trainers.recorder import RunRecorder
from rlshape.trainers.run_folder import POTENTIAL_FILE, prepare_run_folder, restore_potential
from rlshape.trainers.run_hooks import register_hooks
from rlshape.trainers.steppers import NonFiniteLossError


@dataclass
class ShapingRun:
    """A built run: the Trainer and the parts a recipe reports on.

    Call :meth:`train`; it returns the summary (also written to
    ``summary.json``), or ``None`` when a signal stopped the run after a
    checkpoint (:attr:`signal_received` holds it).
    """

    cfg: Any
    run_dir: Path
    trainer: Trainer
    recorder: RunRecorder
    actor: Any
    loss: Any
    replay: ShapingReplay
    evaluation: EvaluationHook
    checkpointing: CheckpointHook
    bc: BCPretrainHook | None
    title: str
    resumed_from: Path | None = None
    #: the policy that acts and is evaluated: the actor, or a ProposalPolicy over it
    policy: Any = None
    save_actor: bool = True
    #: the training env (a resumed run reseeds it for fresh episodes)
    env: Any = None
    #: the demos' source and counts (:func:`rlshape.tasks.load_task_demos`)
    demo_source: dict | None = None

    @property
    def signal_received(self) -> int | None:
        return self.checkpointing.signal_received

    def train(self) -> dict | None:
        cfg = self.cfg
        if cfg.get("bc") is not None and cfg.bc.get("only"):  # the BC baseline (§5.1)
            self.bc()
            self.evaluation.log_row(0, 0)
            self.evaluation.log_row(int(cfg.env.total_frames), 0)
            torch.save(self.actor.state_dict(), self.run_dir / "actor.pt")
            return self.recorder.finish({"env_steps": 0, "updates": 0,
                                         "wall_time_s": self.evaluation.wall_time,
                                         "demos": self.demo_source},
                                        title=f"BC on {cfg.env.name}, seed {cfg.seed}")
        try:
            self.trainer.train()
        except NonFiniteLossError as err:
            last = latest_checkpoint(self.checkpointing.directory)
            raise NonFiniteLossError(f"{err}: {last if last else 'none was written'}") from err
        finally:  # also when the Trainer raised before its shutdown hooks
            self.checkpointing.restore_signals()
        if self.signal_received is not None:
            print(f"stopped by signal {self.signal_received} at "
                  f"{self.trainer.collected_frames} env steps; checkpoint "
                  f"{self.checkpointing.last_saved}", flush=True)
            return None
        if self.save_actor:  # for trajectory plots (fig 5.6)
            torch.save(self.actor.state_dict(), self.run_dir / "actor.pt")
        return self.recorder.finish({
            "env_steps": int(self.trainer.collected_frames),
            "updates": int(self.trainer.optimization_stepper.num_updates),
            "wall_time_s": self.evaluation.wall_time,
            "demos": self.demo_source,
        }, title=self.title)


def _trainer(cfg: Any, collector: Collector, loss: Any, stepper: Any) -> Trainer:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        return Trainer(collector=collector, total_frames=int(cfg.env.total_frames), frame_skip=1,
                       optim_steps_per_batch=int(cfg.env.updates_per_batch), loss_module=loss,
                       optimization_stepper=stepper, logger=None,
                       progress_bar=bool(cfg.progress), seed=None, checkpoint=Checkpoint(),
                       auto_log_optim_steps=False)


def make_shaping_trainer(cfg: Any, run_dir: str | Path, *, exp_name: str | None = None
                         ) -> ShapingRun:
    """Build the run described by a recipe config (``td3_shaping.yaml`` or
    ``sac_shaping.yaml``) with its run folder ``run_dir``.

    The config is validated first (:func:`rlshape.config.validate_config`), then
    the run folder is checked (:func:`rlshape.trainers.run_folder.prepare_run_folder`:
    a folder holding a run is only continued with ``resume=true`` or replaced with
    ``overwrite=true``; a refusal changes no file). With ``resume=true`` and a
    checkpoint, that checkpoint is verified and its config compared with this
    one; the build then repeats the start-up deterministically (envs, demos,
    networks) but loads the fitted potential and its k from the checkpoint
    instead of fitting it, and finally weights, optimisers, replay buffers,
    counters, RNG states and the ``metrics.csv`` rows replace the fresh ones, and
    BC pre-training is skipped.
    """
    run_dir = Path(run_dir)
    validate_config(cfg)  # every value, before anything is built or written
    config = OmegaConf.to_container(cfg, resolve=True)
    resume_from = prepare_run_folder(run_dir, config)  # refuses before changing a file
    with contextlib.ExitStack() as stack:
        restored = stack.enter_context(open_checkpoint(resume_from)) if resume_from else None
        run = _build(cfg, run_dir, config, exp_name, restored)
        if restored is not None:
            run.trainer.load_from_file(restored)
            run.env.set_seed(int(cfg.seed) + int(run.trainer.collected_frames))  # fresh episodes
            run.resumed_from = resume_from
            print(f"resumed from {resume_from} at {run.trainer.collected_frames} env steps",
                  flush=True)
    return run


def _build(cfg: Any, run_dir: Path, config: dict, exp_name: str | None,
           restored: Path | None) -> ShapingRun:
    """The body of :func:`make_shaping_trainer`; ``restored`` is the verified copy
    of the checkpoint to resume (its potential is loaded instead of fitted)."""
    algo, section = algorithm(cfg)
    apply_threads(cfg.get("threads", "auto"))
    device = select_device(cfg.device)
    seed_everything(cfg.seed, deterministic=bool(cfg.get("deterministic", False)))

    # 1. Environments and demonstrations
    task = make_task(cfg, device)
    env, demos, action_spec = task.env, task.demos, task.action_spec
    obs_dim, act_dim = task.observation_dim, task.action_dim
    validate_config(cfg, demos.shape[0])  # the demo batches against the demo set
    recorder = RunRecorder(run_dir, config, backends=cfg.logger.backends,
                           exp_name=exp_name or f"{algo}_shaping",
                           optimal_return=cfg.env.optimal_return)
    if is_hybrid(cfg) and cfg.potential.kind != "none":
        warnings.warn(f"method.bc_lambda={setting(cfg, 'method.bc_lambda')} with potential.kind="
                      f"{cfg.potential.kind}: the TD3+BC(λ) actor loss replaces the shaped "
                      "actor loss −(Q̃+Φ); use potential.kind=none for the eq 5.1 baseline",
                      UserWarning, stacklevel=2)

    # 2. Shaping potential: fit K members (batched), then frozen
    extra = dict(exploration_noise=section.exploration_noise, gamma=section.gamma) \
        if algo == "td3" else {}
    # (a resumed run loads the fitted potential and its k from the checkpoint instead)
    resumed_potential = restored is not None and (restored / POTENTIAL_FILE).exists()
    potential = fit_potential_from_config(cfg, demos, obs_dim, act_dim, seed=cfg.seed,
                                          progress=cfg.progress, device=device,
                                          fit=not resumed_potential, **extra)
    if resumed_potential and potential is not None:
        restore_potential(potential, restored)  # into the weights already on `device`
        print(f"potential: restored from {restored.name} (k = {float(potential.scale):.3g}), "
              "not refitted")
    schedule = schedule_from_config(cfg.potential)  # k_t multiplier (§4.4.5)

    # 3. Actor and critic; BC initialisation (eq 4.13 / 4.14) runs at the Trainer's setup
    nets = make_networks(cfg, task, device)
    actor = nets.actor

    # 4. Loss on the shaped MDP, or the stock loss without a potential
    parts = make_loss(cfg, nets, potential, schedule, action_spec)
    loss = parts.loss

    # 5. Replay: 1-step (+ n-step) buffer, demo buffers, cached Φ(s,a); the acting policy
    rp = make_replay_and_policy(cfg, loss, actor, potential, demos, action_spec, device)
    replay = rp.replay
    collector = Collector(env, rp.policy, frames_per_batch=cfg.env.frames_per_batch,
                          total_frames=cfg.env.total_frames, device=device,
                          init_random_frames=cfg.env.init_random_frames,
                          auto_register_policy_transforms=True)
    if hasattr(rp.acting, "reset_share"):  # the collector's probe call acted in no episode
        rp.acting.reset_share()

    # 6. The Trainer: stepper, then the hooks in the order they act on a batch
    stepper = make_stepper(cfg, parts, replay)
    trainer = _trainer(cfg, collector, loss, stepper)
    hooks = register_hooks(trainer, cfg, task=task, nets=nets, parts=parts, rp=rp,
                           potential=potential, schedule=schedule, recorder=recorder,
                           run_dir=run_dir, config=config, device=device)

    # 7. The run; make_shaping_trainer loads the checkpoint into it when resuming
    name = "TD3" if algo == "td3" else "SAC"
    return ShapingRun(cfg, run_dir, trainer, recorder, actor, loss, replay, hooks.evaluation,
                      hooks.checkpointing, hooks.bc, save_actor=algo == "td3", policy=rp.acting,
                      env=env,
                      demo_source=task.demo_source,
                      title=f"{name}+shaping ({cfg.potential.kind}) on {cfg.env.name}, "
                            f"seed {cfg.seed}")


__all__ = ["ShapingRun", "critic_start", "make_shaping_trainer", "use_proposal"]
