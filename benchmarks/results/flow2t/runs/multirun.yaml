hydra:
  run:
    dir: runs/td3_shaping/${env.name}/${now:%Y-%m-%d_%H-%M-%S}_${potential.kind}_seed${seed}
  sweep:
    dir: /work/runs/s21/flow2t/runs
    subdir: ${env.name}/${demos.quality}/${method_name}/seed${seed}
  launcher:
    _target_: hydra_plugins.hydra_joblib_launcher.joblib_launcher.JoblibLauncher
    n_jobs: 2
    backend: null
    prefer: processes
    require: null
    verbose: 0
    timeout: null
    pre_dispatch: 2*n_jobs
    batch_size: auto
    temp_folder: null
    max_nbytes: null
    mmap_mode: r
  sweeper:
    _target_: hydra._internal.core_plugins.basic_sweeper.BasicSweeper
    max_batch_size: null
    params: null
  help:
    app_name: ${hydra.job.name}
    header: '${hydra.help.app_name} is powered by Hydra.

      '
    footer: 'Powered by Hydra (https://hydra.cc)

      Use --hydra-help to view Hydra specific help

      '
    template: '${hydra.help.header}

      == Configuration groups ==

      Compose your configuration from those groups (group=option)


      $APP_CONFIG_GROUPS


      == Config ==

      Override anything in the config (foo.bar=value)


      $CONFIG


      ${hydra.help.footer}

      '
  hydra_help:
    template: 'Hydra (${hydra.runtime.version})

      See https://hydra.cc for more info.


      == Flags ==

      $FLAGS_HELP


      == Configuration groups ==

      Compose your configuration from those groups (For example, append hydra/job_logging=disabled
      to command line)


      $HYDRA_CONFIG_GROUPS


      Use ''--cfg hydra'' to Show the Hydra config.

      '
    hydra_help: ???
  hydra_logging:
    version: 1
    formatters:
      simple:
        format: '[%(asctime)s][HYDRA] %(message)s'
    handlers:
      console:
        class: logging.StreamHandler
        formatter: simple
        stream: ext://sys.stdout
    root:
      level: INFO
      handlers:
      - console
    loggers:
      logging_example:
        level: DEBUG
    disable_existing_loggers: false
  job_logging:
    version: 1
    formatters:
      simple:
        format: '[%(asctime)s][%(name)s][%(levelname)s] - %(message)s'
    handlers:
      console:
        class: logging.StreamHandler
        formatter: simple
        stream: ext://sys.stdout
      file:
        class: logging.FileHandler
        formatter: simple
        filename: ${hydra.runtime.output_dir}/${hydra.job.name}.log
    root:
      level: INFO
      handlers:
      - console
      - file
    disable_existing_loggers: false
  env: {}
  mode: MULTIRUN
  searchpath: []
  callbacks: {}
  output_subdir: .hydra
  overrides:
    hydra:
    - hydra/launcher=joblib
    - hydra.launcher.n_jobs=2
    - hydra.sweep.dir=/work/runs/s21/flow2t/runs
    - hydra.sweep.subdir=${env.name}/${demos.quality}/${method_name}/seed${seed}
    - hydra.mode=MULTIRUN
    task:
    - env=fetch-pick-place,peg3d
    - method=shaping_nf_ref
    - demos.quality=suboptimal
    - seed=0,1,2,3
    - skip_done=true
    - progress=false
    - checkpoint.every=40000
    - resume=true
    - potential.flow_transforms=2
  job:
    name: td3_shaping
    chdir: false
    override_dirname: checkpoint.every=40000,demos.quality=suboptimal,env=fetch-pick-place,peg3d,method=shaping_nf_ref,potential.flow_transforms=2,progress=false,resume=true,seed=0,1,2,3,skip_done=true
    id: ???
    num: ???
    config_name: td3_shaping
    env_set: {}
    env_copy: []
    config:
      override_dirname:
        kv_sep: '='
        item_sep: ','
        exclude_keys: []
  runtime:
    version: 1.3.8
    version_base: '1.3'
    cwd: /work/wt_2t
    config_sources:
    - path: hydra.conf
      schema: pkg
      provider: hydra
    - path: /work/wt_2t/recipes/config
      schema: file
      provider: main
    - path: ''
      schema: structured
      provider: schema
    output_dir: ???
    choices:
      method: shaping_nf_ref
      env: reach2d
      hydra/env: default
      hydra/callbacks: null
      hydra/job_logging: default
      hydra/hydra_logging: default
      hydra/hydra_help: default
      hydra/help: default
      hydra/sweeper: basic
      hydra/launcher: joblib
      hydra/output: default
  verbose: false
env:
  name: reach2d
  kwargs: {}
  num_envs: 1
  horizon: 20
  gamma: 0.95
  optimal_return: -7.0
  total_frames: 20000
  init_random_frames: 0
  frames_per_batch: 200
  updates_per_batch: 40
  nstep: 1
  eval_every: 1000
  eval_episodes: 5
  demo_episodes: 10
method_name: shaping_nf_ref
seed: 0
device: auto
threads: auto
progress: false
skip_done: true
diagnostics: true
resume: true
overwrite: false
deterministic: false
checkpoint:
  every: 40000
  keep: 2
  on_signal: true
demos:
  episodes: ${env.demo_episodes}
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
    observation_smoothing: null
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
  critic_layer_norm: false
  return_bound: none
bc:
  epochs: 2000
  batch_size: 128
  lr: 0.001
  val_fraction: 0.1
  patience: 50
  only: false
td3:
  gamma: ${env.gamma}
  batch_size: 256
  demo_batch_size: 128
  demo_critic_fraction: 0.25
  hidden:
  - 256
  - 256
  - 256
  critic_init: pessimistic
  obs_norm: true
  actor_lr: 0.0001
  critic_lr: 0.001
  tau: 0.05
  target_update: step
  policy_delay: 2
  proposal: bc
  proposal_rule: confident
  proposal_until: 120000
  policy_noise: 0.2
  noise_clip: 0.5
  exploration_noise: 0.2
  random_action_prob: 0.2
  buffer_size: 1000000
  nstep: ${env.nstep}
  nstep_buffer_size: 10000
  nstep_clear: true
logger:
  backends: auto
