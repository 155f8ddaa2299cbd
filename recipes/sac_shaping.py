"""SAC + potential-based reward shaping from demonstrations (thesis eq 4.8-4.11).

    python recipes/sac_shaping.py                       # Reach-2D, GAN potential (K=2)
    python recipes/sac_shaping.py potential.kind=nf     # NF potential
    python recipes/sac_shaping.py potential.kind=none   # SAC + BC-init baseline

Same library parts as ``td3_shaping.py``: demos → fitted, frozen potential → NLL
BC-initialisation of the squashed-Gaussian actor (eq 4.14) → SAC on the shaped MDP
(the entropy bonus enters the target as −α log π, as in standard SAC) with a
1-step (+ n-step) buffer and a demo buffer for the actor. The thesis left
SAC + shaping as future work.
"""
from __future__ import annotations

import time

import hydra
import torch
from omegaconf import DictConfig, OmegaConf
from torchrl.collectors import Collector
from torchrl.objectives import SACLoss, SoftUpdate
from tqdm.auto import tqdm

from rlshape.data import ShapingReplay
from rlshape.evaluation import evaluate
from rlshape.models import make_critic, make_sac_actor
from rlshape.objectives import PotentialShapingLoss, pretrain_bc
from rlshape.runs import (
    RunRecorder,
    fit_potential_from_config,
    make_task,
    schedule_from_config,
    select_device,
    validate_config,
)


@hydra.main(config_path="config", config_name="sac_shaping", version_base="1.3")
def main(cfg: DictConfig) -> dict:
    start_time = time.time()
    run_dir = hydra.core.hydra_config.HydraConfig.get().runtime.output_dir
    device = select_device(cfg.device)
    torch.manual_seed(cfg.seed)
    recorder = RunRecorder(run_dir, OmegaConf.to_container(cfg, resolve=True),
                           backends=cfg.logger.backends, exp_name="sac_shaping",
                           optimal_return=cfg.env.optimal_return)

    # 1. Environments and demonstrations
    task = make_task(cfg, device)
    env, eval_env, demos, action_spec = task.env, task.eval_env, task.demos, task.action_spec
    obs_dim, act_dim = task.observation_dim, task.action_dim
    validate_config(cfg, demos.shape[0])  # clear errors for inconsistent values

    # 2. Shaping potential (fitted, frozen) and its scale schedule
    potential = fit_potential_from_config(cfg.potential, demos, obs_dim, act_dim,
                                          seed=cfg.seed, progress=cfg.progress, device=device)
    schedule = schedule_from_config(cfg.potential)

    # 3. Stochastic actor, critic; NLL BC initialisation (eq 4.14)
    actor = make_sac_actor(obs_dim, action_spec, cfg.sac.hidden, device=device)
    critic = make_critic(obs_dim, act_dim, cfg.sac.hidden, device=device)
    if cfg.bc.epochs > 0:
        pretrain_bc(actor, demos.to(device), epochs=cfg.bc.epochs, batch_size=cfg.bc.batch_size,
                    lr=cfg.bc.lr, criterion="nll", action_low=action_spec.space.low,
                    action_high=action_spec.space.high, progress=cfg.progress, seed=cfg.seed)

    # 4. SAC loss on the shaped MDP (eq 4.8-4.11)
    sac_kwargs = dict(actor_network=actor, qvalue_network=critic, num_qvalue_nets=2,
                      loss_function="l2", alpha_init=cfg.sac.alpha_init,
                      fixed_alpha=cfg.sac.fixed_alpha, action_spec=action_spec)
    if potential is not None:
        loss = PotentialShapingLoss(SACLoss, potential=potential, scale=schedule, **sac_kwargs)
    else:
        loss = SACLoss(**sac_kwargs)
    loss.make_value_estimator(gamma=cfg.sac.gamma)
    target_updater = SoftUpdate(loss, tau=cfg.sac.tau)
    optim_actor = torch.optim.Adam(loss.actor_network_params.values(True, True), lr=cfg.sac.actor_lr)
    optim_critic = torch.optim.Adam(loss.qvalue_network_params.values(True, True), lr=cfg.sac.critic_lr)
    optim_alpha = None if cfg.sac.fixed_alpha else torch.optim.Adam([loss.log_alpha], lr=cfg.sac.alpha_lr)

    # 5. Replay buffers and collector (the stochastic actor explores by itself)
    replay = ShapingReplay(
        cfg.sac.buffer_size, cfg.sac.batch_size, gamma=cfg.sac.gamma, nstep=cfg.sac.nstep,
        nstep_capacity=cfg.sac.nstep_buffer_size,
        demos=demos if potential is not None else None,
        demo_batch_size=cfg.sac.demo_batch_size, potential=potential, device=device,
    )
    collector = Collector(env, actor, frames_per_batch=cfg.env.frames_per_batch,
                          total_frames=cfg.env.total_frames, device=device,
                          init_random_frames=cfg.env.init_random_frames,
                          auto_register_policy_transforms=True)

    # 6. Training loop, with deterministic evaluations every env.eval_every steps
    env_steps, num_updates, next_eval = 0, 0, 0

    def run_eval() -> dict:
        metrics = evaluate(eval_env, actor, num_episodes=cfg.env.eval_episodes,
                           max_steps=cfg.env.horizon)
        recorder.log_eval({"step": env_steps, "eval_success": metrics["success"],
                           "eval_return": metrics["return"], "updates": num_updates,
                           "wall_time_s": time.time() - start_time,
                           "alpha": loss.log_alpha.exp().item(),
                           "potential_scale": schedule(env_steps)})
        return metrics

    bar = tqdm(total=cfg.env.total_frames, desc="SAC+shaping" if potential else "SAC",
               disable=not cfg.progress)
    for data in collector:
        if env_steps >= next_eval:
            metrics = run_eval()
            bar.set_postfix(ret=f"{metrics['return']:.1f}", succ=f"{metrics['success']:.2f}")
            next_eval += cfg.env.eval_every
        env_steps += data.numel()
        bar.update(data.numel())
        replay.extend(data.to(device))
        if potential is not None:
            loss.set_step(env_steps)
        for _ in range(cfg.env.updates_per_batch):
            batch = replay.sample_critic()
            loss_qvalue, _ = loss.qvalue_v2_loss(batch)
            optim_critic.zero_grad()
            loss_qvalue.backward()
            optim_critic.step()
            loss_actor, meta = loss.actor_loss(replay.sample_actor(batch, actor.in_keys))
            optim_actor.zero_grad()
            loss_actor.backward()
            optim_actor.step()
            if not cfg.sac.fixed_alpha:  # automatic entropy tuning
                loss_alpha = loss.alpha_loss(meta["log_prob"]).mean()
                optim_alpha.zero_grad()
                loss_alpha.backward()
                optim_alpha.step()
            target_updater.step()
            num_updates += 1
        recorder.log_scalars({"loss_qvalue": loss_qvalue.item(), "loss_actor": loss_actor.item()},
                             env_steps)
    bar.close()
    collector.shutdown()

    run_eval()
    summary = recorder.finish({
        "env_steps": env_steps,
        "updates": num_updates,
        "wall_time_s": time.time() - start_time,
    }, title=f"SAC+shaping ({cfg.potential.kind}) on {cfg.env.name}, seed {cfg.seed}")
    return summary


if __name__ == "__main__":
    main()
