# SAC + potential-based shaping from demonstrations (thesis §4.3 eq 4.8-4.11;
# SAC + shaping was left as future work in the thesis).
#   python recipes/sac_shaping.py potential.kind=gan seed=2
defaults:
  - env: reach2d
  - _self_
  - optional sac_env: ${env}   # the sac section's per-task defaults (sac_env/<task>.yaml), if any

seed: 0
device: auto
threads: auto            # torch threads per process; auto = 1 (small networks: faster on a shared machine, see README)
progress: true
skip_done: false         # true: a run folder that already has summary.json is not rerun (harness resume)
diagnostics: false       # true: log ∇Q̃, ∇Φ at the actor's deterministic action and the drift from the demos (diag/* in metrics.csv)
resume: false            # true: continue the run in hydra.run.dir from its latest checkpoint (same command)
overwrite: false         # true: delete the run in hydra.run.dir (checkpoints, metrics, summary) and start over
deterministic: false     # true: torch.use_deterministic_algorithms (CUDA); CPU runs repeat exactly without it
checkpoint:
  every: null            # env steps between checkpoints in <run dir>/checkpoints; null: only on SIGINT/SIGTERM
  keep: 2                # newest checkpoints kept
  on_signal: true        # SIGINT/SIGTERM: checkpoint after the current batch, then stop (exit 130/143)

demos:
  episodes: ${env.demo_episodes}
  quality: optimal
  noise: 0.0
  path: null             # a saved demo dataset (python -m rlshape.demos make, rlshape.data.save_demos) instead of the scripted expert
  minari: null           # a Minari dataset id or directory instead of the scripted expert

potential:
  kind: gan              # nf | gan | none. GAN: measured on Reach-2D (seed 0), SAC+GAN held -7 from 3k steps on while SAC+NF collapsed
  ensemble: 2
  flow_hidden: [64, 64]  # NF only: hidden sizes of each MAF bijector's MADE (Appendix A: [256, 256])
  flow_transforms: 2     # NF only: MAF bijectors per flow (Appendix A: 4)
  scale: 1.0             # k in eq 4.1 / 4.2 (SAC has no exploration noise for scale=auto's rules)
  decay_start: null      # env step where k_t starts decaying linearly to 0 (§4.4.5); null = constant
  decay_window: null
  fit:                   # fitting the potential to the demos; null = the potential's default (see td3_shaping.yaml)
    epochs: null
    grad_penalty: null
    val_fraction: null
    action_smoothing: null
    observation_smoothing: null
    action_std_floor: null
    offset_margin: null

experimental:            # measured options that are off by default and not in the thesis (see td3_shaping.yaml)
  negatives: null
  floor_margin: null
  compute_dtype: null
  distill: false
  critic_warmup: 0       # critic-only updates before the actor (and α) start learning
  critic_layer_norm: false

bc:
  epochs: 200            # NLL pre-training of the stochastic actor (eq 4.14); 0 disables
  batch_size: 128
  lr: 1e-3
  val_fraction: 0.0      # held-out demo pairs for early stopping (0: run all epochs, as before)
  patience: 50           # epochs without a better held-out loss before stopping
  nll_beta: 0.0          # 0: eq 4.14's NLL; β > 0: β-NLL, each dimension's NLL weighted by its detached σ^2β (docs/results.md: on PickAndPlace the β = 0.5 clone solved 4 of 4 seeds, eq 4.14's 0 of 4; 0.5 is PickAndPlace's per-task default, sac_env/fetch-pick-place.yaml)

sac:
  gamma: ${env.gamma}
  batch_size: 256
  demo_batch_size: 128
  demo_critic_fraction: 0.0 # share of each critic batch from demo transitions (real rewards; as td3.demo_critic_fraction); 0 = thesis
  hidden: [256, 256, 256]
  critic_init: default   # pessimistic: the critic's output starts at −1/(1−γ) (as td3.critic_init); default: PyTorch's init
  obs_norm: false         # true: actor/critic read states standardised by the demos' mean/std (floor 0.01, clip ±5; the original code); not in the thesis
  actor_lr: 1e-3
  critic_lr: 1e-3
  alpha_lr: 3e-4
  alpha_init: 0.01       # 0.1 washed out the sparse reward on Reach-2D (eval collapsed to -14 by 4k steps)
  fixed_alpha: false     # true keeps alpha at alpha_init (no entropy tuning)
  tau: 0.05
  buffer_size: 1000000
  nstep: ${env.nstep}
  nstep_buffer_size: 10000
  nstep_clear: false     # true: empty the n-step buffer after every epoch (as td3.nstep_clear, Algorithm 2 l.23)
  proposal: none         # PickAndPlace's per-task default is bc (sac_env/). bc: a frozen copy of the BC actor competes with π in acting and in the critic target, the critic picking the better by Q̃+k·Φ (as td3.proposal; IBRL, not in the thesis); auto: bc for shaped runs with BC-init; none: SAC's own target
  proposal_rule: confident # as td3.proposal_rule
  proposal_until: 120000 # env steps after which π acts (and is evaluated) alone; the critic target keeps the proposal; null: never

logger:
  backends: auto

hydra:
  run:
    dir: runs/sac_shaping/${env.name}/${now:%Y-%m-%d_%H-%M-%S}_${potential.kind}_seed${seed}
  sweep:
    dir: runs/sac_shaping/multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
