"""TD3 + potential-based reward shaping from demonstrations (thesis Algorithm 2).

    python recipes/td3_shaping.py                       # Reach-2D, NF potential (K=2)
    python recipes/td3_shaping.py potential.kind=gan    # GAN potential
    python recipes/td3_shaping.py method=td3_bc_1e-4    # a baseline preset (recipes/config/method/)
    python recipes/td3_shaping.py potential.kind=none   # TD3 + BC-init baseline
    python recipes/td3_shaping.py potential.kind=none bc.epochs=0   # plain TD3
    python recipes/td3_shaping.py potential.kind=none td3.bc_lambda=0.01 [td3.q_filter=true]
                                                        # TD3+BC(λ) (+ Q-filter), eq 5.1
    python recipes/td3_shaping.py env=peg3d seed=1 potential.scale=2

Steps: demos → fit the potential(s) → BC-initialise the actor → TD3 on the shaped
MDP with a TorchRL Collector, a 1-step (+ n-step) replay buffer, a demo buffer for
the actor, soft target updates, and periodic deterministic evaluation. Writes
``metrics.csv``, ``summary.json`` and ``learning_curve.png`` into the run folder.
"""
from __future__ import annotations

import time
import warnings

import hydra
import torch
from omegaconf import DictConfig, OmegaConf
from torchrl.collectors import Collector
from torchrl.objectives import SoftUpdate, TD3Loss
from tqdm.auto import tqdm

from rlshape.data import ShapingReplay
from rlshape.evaluation import evaluate
from rlshape.models import make_critic, make_exploration_policy, make_td3_actor
from rlshape.objectives import (
    PotentialShapingLoss,
    actor_diagnostics,
    pretrain_bc,
    td3_bc_actor_loss,
)
from rlshape.runs import (
    RunRecorder,
    clear_partial_run,
    finished_summary,
    fit_potential_from_config,
    make_task,
    schedule_from_config,
    select_device,
    validate_config,
)


@hydra.main(config_path="config", config_name="td3_shaping", version_base="1.3")
def main(cfg: DictConfig) -> dict:
    start_time = time.time()
    run_dir = hydra.core.hydra_config.HydraConfig.get().runtime.output_dir
    if cfg.skip_done and (done := finished_summary(run_dir)) is not None:
        print(f"skipping {run_dir}: summary.json exists (skip_done=true)")
        return done
    if cfg.skip_done:  # a cell killed earlier restarts from scratch
        clear_partial_run(run_dir)
    device = select_device(cfg.device)
    torch.manual_seed(cfg.seed)
    recorder = RunRecorder(run_dir, OmegaConf.to_container(cfg, resolve=True),
                           backends=cfg.logger.backends, exp_name="td3_shaping",
                           optimal_return=cfg.env.optimal_return)

    # 1. Environments and demonstrations
    task = make_task(cfg, device)
    env, eval_env, demos, action_spec = task.env, task.eval_env, task.demos, task.action_spec
    obs_dim, act_dim = task.observation_dim, task.action_dim
    validate_config(cfg, demos.shape[0])  # clear errors for inconsistent values

    if cfg.td3.bc_lambda is not None and cfg.potential.kind != "none":
        warnings.warn(f"td3.bc_lambda={cfg.td3.bc_lambda} with potential.kind="
                      f"{cfg.potential.kind}: the TD3+BC(λ) actor loss replaces the shaped "
                      "actor loss −(Q̃+Φ); use potential.kind=none for the eq 5.1 baseline",
                      UserWarning, stacklevel=1)

    # 2. Shaping potential: fit K members (batched), then frozen
    potential = fit_potential_from_config(cfg.potential, demos, obs_dim, act_dim,
                                          seed=cfg.seed, progress=cfg.progress, device=device,
                                          exploration_noise=cfg.td3.exploration_noise,
                                          gamma=cfg.td3.gamma)
    schedule = schedule_from_config(cfg.potential)  # k_t multiplier (§4.4.5)

    # 3. Actor and critic; BC initialisation (eq 4.13)
    actor = make_td3_actor(obs_dim, action_spec, cfg.td3.hidden, device=device)
    critic = make_critic(obs_dim, act_dim, cfg.td3.hidden, device=device)
    if cfg.bc.epochs > 0:
        pretrain_bc(actor, demos.to(device), epochs=cfg.bc.epochs, batch_size=cfg.bc.batch_size,
                    lr=cfg.bc.lr, criterion="mse", val_fraction=cfg.bc.val_fraction,
                    patience=cfg.bc.patience, progress=cfg.progress, seed=cfg.seed)

    # 4. Loss on the shaped MDP (eq 4.5-4.7), or stock TD3 without a potential
    td3_kwargs = dict(actor_network=actor, qvalue_network=critic, action_spec=action_spec,
                      policy_noise=cfg.td3.policy_noise, noise_clip=cfg.td3.noise_clip,
                      loss_function="l2", num_qvalue_nets=2)
    if potential is not None:
        loss = PotentialShapingLoss(TD3Loss, potential=potential, scale=schedule, **td3_kwargs)
    else:
        loss = TD3Loss(**td3_kwargs)
    loss.make_value_estimator(gamma=cfg.td3.gamma)
    target_updater = SoftUpdate(loss, tau=cfg.td3.tau)
    optim_actor = torch.optim.Adam(loss.actor_network_params.values(True, True), lr=cfg.td3.actor_lr)
    optim_critic = torch.optim.Adam(loss.qvalue_network_params.values(True, True), lr=cfg.td3.critic_lr)

    # 5. Replay: 1-step (+ n-step) buffer, demo buffer for the actor, cached Φ(s,a)
    hybrid = cfg.td3.bc_lambda is not None  # the TD3+BC(λ) baseline's BC term needs demos
    actor_demos = potential is not None or hybrid  # demo states in the actor update
    # demo transitions in the critic batches: for every method that uses the demos
    # (shaping, TD3+BC, BC-init), so the baselines get the same critic data
    critic_demos = actor_demos or cfg.bc.epochs > 0
    replay = ShapingReplay(
        cfg.td3.buffer_size, cfg.td3.batch_size, gamma=cfg.td3.gamma, nstep=cfg.td3.nstep,
        nstep_capacity=cfg.td3.nstep_buffer_size,
        demos=demos if actor_demos or critic_demos else None,
        demo_batch_size=cfg.td3.demo_batch_size if actor_demos else 0, potential=potential,
        demo_critic_fraction=cfg.td3.demo_critic_fraction if critic_demos else 0.0,
        device=device,
    )
    policy = make_exploration_policy(actor, action_spec, noise_std=cfg.td3.exploration_noise,
                                     random_prob=cfg.td3.random_action_prob, device=device)
    collector = Collector(env, policy, frames_per_batch=cfg.env.frames_per_batch,
                          total_frames=cfg.env.total_frames, device=device,
                          init_random_frames=cfg.env.init_random_frames,
                          auto_register_policy_transforms=True)

    # 6. Training loop, with deterministic evaluations every env.eval_every steps
    env_steps, num_updates, next_eval = 0, 0, 0

    def run_eval() -> dict:
        metrics = evaluate(eval_env, actor, num_episodes=cfg.env.eval_episodes,
                           max_steps=cfg.env.horizon)
        row = {"step": env_steps, "eval_success": metrics["success"],
               "eval_return": metrics["return"], "updates": num_updates,
               "wall_time_s": time.time() - start_time, "potential_scale": schedule(env_steps),
               "potential_k": float(potential.scale) if potential is not None else 0.0}
        if cfg.diagnostics and len(replay) > 0:  # ∇Q̃ vs ∇Φ at π(s), drift from the demos
            diag = actor_diagnostics(loss, actor, replay.buffer.sample(), diag_demos)
            row.update({f"diag/{k}": round(v, 5) for k, v in diag.items()})
        recorder.log_eval(row)
        return metrics

    diag_demos = demos[torch.randperm(demos.shape[0], generator=torch.Generator().manual_seed(0))
                       [:256]].to(device)
    if cfg.bc.only:  # the BC baseline (§5.1): the BC-initialised actor, no RL
        run_eval()
        env_steps = cfg.env.total_frames
        run_eval()
        torch.save(actor.state_dict(), f"{run_dir}/actor.pt")
        return recorder.finish({"env_steps": 0, "updates": 0,
                                "wall_time_s": time.time() - start_time},
                               title=f"BC on {cfg.env.name}, seed {cfg.seed}")

    bar = tqdm(total=cfg.env.total_frames, desc="TD3+shaping" if potential else "TD3",
               disable=not cfg.progress)
    for data in collector:
        if env_steps >= next_eval:  # evaluate the policy that collected this batch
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
            loss_qvalue, _ = loss.value_loss(batch)
            optim_critic.zero_grad()
            loss_qvalue.backward()
            optim_critic.step()
            num_updates += 1
            if num_updates > cfg.td3.critic_warmup and num_updates % cfg.td3.policy_delay == 0:
                if hybrid:  # λ·J_TD3 on RL states + J_BC on demo pairs (eq 5.1)
                    loss_actor, _ = td3_bc_actor_loss(
                        loss, batch.select(*actor.in_keys), replay.sample_demos(),
                        bc_lambda=cfg.td3.bc_lambda, q_filter=cfg.td3.q_filter)
                else:  # −(Q̃ + Φ) on RL and demo states (eq 4.7, §4.4.2)
                    loss_actor, _ = loss.actor_loss(replay.sample_actor(batch, actor.in_keys))
                optim_actor.zero_grad()
                loss_actor.backward()
                optim_actor.step()
                if cfg.td3.target_update == "step":
                    target_updater.step()
        if cfg.td3.target_update == "epoch":  # Algorithm 2 lines 20-22: once per epoch
            target_updater.step()
        if cfg.td3.nstep_clear:  # Algorithm 2 line 23
            replay.clear_nstep()
        recorder.log_scalars({"loss_qvalue": loss_qvalue.item()}, env_steps)
    bar.close()
    collector.shutdown()

    run_eval()
    torch.save(actor.state_dict(), f"{run_dir}/actor.pt")  # for trajectory plots (fig 5.6)
    summary = recorder.finish({
        "env_steps": env_steps,
        "updates": num_updates,
        "wall_time_s": time.time() - start_time,
    }, title=f"TD3+shaping ({cfg.potential.kind}) on {cfg.env.name}, seed {cfg.seed}")
    return summary


if __name__ == "__main__":
    main()
