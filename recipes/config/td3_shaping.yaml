# TD3 + potential-based shaping from demonstrations (thesis Algorithm 2).
# Override anything from the command line, e.g.
#   python recipes/td3_shaping.py env=reach2d potential.kind=gan potential.ensemble=4 seed=3
defaults:
  - env: reach2d
  - _self_
  - method: shaping_nf   # td3 | bc | td3_bc_init | td3_bc | td3_bc_qfilter | shaping_nf | shaping_gan (§5.1)

method_name: shaping_nf   # set by the method group
seed: 0
device: auto             # auto = CUDA when present
threads: auto            # torch threads per process; auto = 1 (small networks: faster on a shared machine, see README)
progress: true
skip_done: false         # true: a run folder that already has summary.json is not rerun (harness resume)
diagnostics: true        # log ∇Q̃, ∇Φ at π(s) and the drift from the demos (diag/* in metrics.csv)
resume: false            # true: continue the run in hydra.run.dir from its latest checkpoint (same command)
overwrite: false         # true: delete the run in hydra.run.dir (checkpoints, metrics, summary) and start over
deterministic: false     # true: torch.use_deterministic_algorithms (CUDA); CPU runs repeat exactly without it
checkpoint:
  every: null            # env steps between checkpoints in <run dir>/checkpoints; null: only on SIGINT/SIGTERM
  keep: 2                # newest checkpoints kept
  on_signal: true        # SIGINT/SIGTERM: checkpoint after the current batch, then stop (exit 130/143)

demos:
  episodes: ${env.demo_episodes}
  quality: optimal       # optimal | suboptimal
  noise: 0.0             # std of Gaussian action noise in the demos
  path: null             # a saved demo dataset (python -m rlshape.demos make, rlshape.data.save_demos) instead of the scripted expert
  minari: null           # a Minari dataset id or directory instead of the scripted expert

potential:
  kind: nf               # nf | gan | none (plain TD3, or TD3 + BC-init with bc.epochs > 0)
  ensemble: 2            # K members, averaged (§4.4.4)
  flow_hidden: [64, 64]  # NF only: hidden sizes of each MAF bijector's MADE (Appendix A, the *_thesis presets: [256, 256])
  flow_transforms: 2     # NF only: MAF bijectors per flow (Appendix A, the *_thesis presets: 4)
  scale: auto            # k in eq 4.1 / 4.2; a number fixes it; auto: chosen by auto_scale.rule (rlshape.potentials.auto_scale)
  decay_start: null      # env step where k_t starts decaying linearly to 0 (§4.4.5); null = constant
  decay_window: null     # env steps over which it reaches 0
  auto_scale:            # how scale=auto picks k after the fit
    rule: gradient       # gradient: k = auto_scale.gradient / mean ‖∇ₐΦ‖ at the demo states, exploration noise on the demo actions; drop (thesis §5.4): k·Δ = auto_scale.target/(1−γ), Δ = Φ's drop at that noise
    gradient: 1.0        # gradient rule: reward units per unit of action (a −1-per-step task's value slope)
    target: 0.2          # drop rule: k·Δ·(1−γ)
  fit:                   # fitting the potential to the demos; null = the potential's default
    epochs: null
    grad_penalty: null   # η (eq 3.30 / 3.33)
    val_fraction: null   # held-out share of the demos for early stopping (default 0: fit on all, Algorithm 2)
    action_smoothing: null # std of the noise on demo actions in the NF fit; null = td3.exploration_noise, so Φ slopes out to the exploration noise (GAN: 0)
    observation_smoothing: null  # std (in demo stds) of the noise on demo states in the fit; null: the task's env.observation_smoothing on anchored flow-shaped runs (PickAndPlace, PegInsertion: 0.5), else the potential's default (NF 0.1, GAN 0)
    action_std_floor: null # floor on the demo action std in Φ's input normaliser (default 0.1); 1.0 = raw action units
    offset_margin: null  # NF: log b = median demo log p − this (nats; default 8)

method:                  # the baselines' options (§5.1), set by the method presets
  bc_lambda: null        # λ of TD3+BC(λ), eq 5.1 (with potential.kind=none), e.g. method=td3_bc_1e-4
  q_filter: false        # with bc_lambda: BC only where Q(s,a_demo) > Q(s,π(s))

experimental:            # measured options not in the thesis, off by default except where a task's env config turns them on (docs/results.md, benchmarks/results)
  negatives: null        # GAN: share of the critic's fakes replaced by random (s, a) pairs, so D peaks at the demos; null = 0 (Algorithm 1)
  floor_margin: null     # GAN: Φ/k floored softly at b − this (a flat region, §5.4); null = no floor (eq 4.2)
  compute_dtype: null    # bfloat16: the frozen Φ's matmuls in bf16 (fast on CPUs with AMX and on GPUs; Φ within ~1e-2); null = fp32
  distill: false         # true: the fitted Φ is replaced by a small MLP regressed on it (rlshape.potentials.DistilledPotential)
  critic_warmup: 0       # critic-only updates before the actor starts learning
  critic_layer_norm: auto # LayerNorm in the critic's hidden layers (RLPD); auto: the task's env.critic_layer_norm on anchored flow-shaped runs (PickAndPlace, PegInsertion: true, with env.observation_smoothing), else false

bc:
  epochs: 2000           # BC pre-training of the actor (§4.4.3, Appendix A: 2000); 0 disables it
  batch_size: 128
  lr: 1e-3
  val_fraction: 0.1      # held-out demo pairs for early stopping (0: run all epochs)
  patience: 50           # epochs without a better held-out loss before stopping
  only: false            # true: the BC baseline (§5.1), evaluate the BC actor, no RL

td3:
  gamma: ${env.gamma}
  batch_size: 256
  demo_batch_size: 128   # demo states added to each actor update (§4.4.2); 0 disables
  demo_critic_fraction: 0.25 # share of each critic batch from demo transitions (real rewards; DDPGfD/RLPD); 0 = thesis (Algorithm 2)
  hidden: [256, 256, 256]
  critic_init: auto      # pessimistic: the critic's output starts at −1/(1−γ), the value of never succeeding, so unseen actions do not look better than demonstrated ones (not in the thesis); default: PyTorch's init; auto: pessimistic with the BC reference proposal (rlshape.trainers.options)
  obs_norm: true          # actor/critic read states standardised by the demos' mean/std (floor 0.01, clip ±5), as the original code; false = the thesis's text (raw states)
  actor_lr: auto         # auto: 1e-4 with the BC reference proposal, 1e-3 (Appendix A) without; a number fixes it
  critic_lr: 1e-3
  tau: 0.05
  target_update: auto    # epoch: one soft update per collected batch (Algorithm 2 l.20-22); step: after every actor update; auto: step with the BC reference proposal, epoch without
  policy_delay: 2
  proposal: auto         # bc: a frozen copy of the BC actor proposes an action beside π's, in acting and in the bootstrap target, and the critic picks the better by Q̃+k·Φ (IBRL, Hu et al. 2023; not in the thesis); none: the thesis's TD3 (with the auto keys above: Appendix A); auto: bc for shaped methods with BC-init
  proposal_rule: confident # confident: π acts where min_i Q_tot,i(s,π(s)) > max_i Q_tot,i(s,π_ref(s)) (the twin critics agree it is better); greedy: IBRL's larger min_i Q_tot,i; turns: no per-state choice, whole collector batches (episodes, in the presets) are acted by π_ref and by π in turn and π alone is evaluated (benchmarks/results/mw_hammer_early)
  proposal_until: 120000 # env steps after which the reference stops competing and π acts (and is evaluated) alone; the bootstrap target keeps the proposal; null: never (not in the thesis). 120000 = 3/4 of the robot tasks' 160k (benchmarks/results/robot_handover); runs of 120k steps or fewer never hand over
  bc_anchor: auto        # w₀ of a BC term w_t·‖π(s_d) − a_d‖² added to the shaped actor objective (eq 4.7), w_t falling linearly to 0 at bc_anchor_until (not in the thesis); auto: the task's env.bc_anchor (PickAndPlace, PegInsertion: 100) on shaped, BC-initialised runs with the reference, else off; null = off
  bc_anchor_until: auto  # env step where w_t reaches 0; auto: the task's env.bc_anchor_until (PickAndPlace: 20000, PegInsertion: 8000); null = td3.proposal_until, else env.total_frames
  policy_noise: 0.2
  noise_clip: 0.5
  exploration_noise: 0.2 # Gaussian noise std, fraction of max action
  random_action_prob: 0.2
  buffer_size: 1000000
  nstep: ${env.nstep}
  nstep_buffer_size: 10000
  nstep_clear: true      # empty the n-step buffer after every epoch (Algorithm 2 l.23)

logger:
  backends: auto         # csv always; tensorboard/wandb when installed (wandb needs WANDB_MODE or a key)

hydra:
  run:
    dir: runs/td3_shaping/${env.name}/${now:%Y-%m-%d_%H-%M-%S}_${potential.kind}_seed${seed}
  sweep:
    dir: runs/td3_shaping/multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
