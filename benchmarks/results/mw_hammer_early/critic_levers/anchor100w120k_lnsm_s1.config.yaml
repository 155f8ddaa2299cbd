env:
  name: mw-hammer
  kwargs:
    obs: reduced
  num_envs: 1
  horizon: 150
  gamma: 0.99
  optimal_return: null
  total_frames: 180000
  init_random_frames: 0
  frames_per_batch: 1500
  updates_per_batch: 40
  nstep: 30
  eval_every: 15000
  eval_episodes: 20
  demo_episodes: 10
method_name: shaping_nf
seed: 1
device: auto
threads: auto
progress: false
skip_done: false
diagnostics: true
resume: false
overwrite: true
deterministic: false
checkpoint:
  every: 30000
  keep: 2
  on_signal: true
demos:
  episodes: 10
  quality: suboptimal
  noise: 0.0
  path: null
  minari: null
potential:
  kind: nf
  ensemble: 2
  flow_hidden:
  - 64
  - 64
  flow_transforms: 2
  scale: auto
  decay_start: null
  decay_window: null
  auto_scale:
    rule: gradient
    gradient: 1.0
    target: 0.2
  fit:
    epochs: null
    grad_penalty: null
    val_fraction: null
    action_smoothing: null
    observation_smoothing: 0.5
    action_std_floor: null
    offset_margin: null
method:
  bc_lambda: null
  q_filter: false
experimental:
  negatives: null
  floor_margin: null
  compute_dtype: null
  distill: false
  critic_warmup: 0
  critic_layer_norm: true
  return_bound: none
bc:
  epochs: 2000
  batch_size: 128
  lr: 0.001
  val_fraction: 0.1
  patience: 50
  only: false
td3:
  gamma: 0.99
  batch_size: 256
  demo_batch_size: 128
  demo_critic_fraction: 0.25
  hidden:
  - 256
  - 256
  - 256
  critic_init: auto
  obs_norm: true
  actor_lr: auto
  critic_lr: 0.001
  tau: 0.05
  target_update: auto
  policy_delay: 2
  proposal: auto
  proposal_rule: confident
  proposal_until: 120000
  bc_anchor: 100.0
  bc_anchor_until: auto
  policy_noise: 0.2
  noise_clip: 0.5
  exploration_noise: 0.2
  random_action_prob: 0.2
  buffer_size: 1000000
  nstep: 30
  nstep_buffer_size: 10000
  nstep_clear: true
logger:
  backends: csv
