# Gym-PegInsertion (thesis Table 5.1 short-horizon task; Appendix A).
# gamma 0.975 as in the original PegInsertion code.
name: peg3d
kwargs: {}               # passed to rlshape.envs.make_env (e.g. {start_noise: 0.02})
num_envs: 10             # copies of the env stepped together (one policy call for all; 1 = one env)
horizon: 40
gamma: 0.975
optimal_return: null     # unknown; the scripted optimal expert scores -7
total_frames: 160000     # 400 epochs x 400 steps
init_random_frames: 0
frames_per_batch: 400    # env steps per epoch (E x T)
updates_per_batch: 40    # batches per epoch (B)
nstep: 1                 # n-step return not used on short-horizon tasks
eval_every: 4000         # env steps between evaluations
eval_episodes: 10
demo_episodes: 50
bc_anchor: 100           # td3.bc_anchor=auto on this task: a BC term on the shaped actor, its weight falling
bc_anchor_until: 8000    # linearly from 100 to 0 at 8k env steps; without it 4 of 8 seeds fell from the BC
                         # actor's 1.0 to 0.0-0.4 at 4-8k; held to 20k (PickAndPlace's) the return stayed at
                         # BC's to 20k (benchmarks/results/peg3d_anchor)
critic_layer_norm: true  # experimental.critic_layer_norm=auto on anchored flow-shaped runs, together with
observation_smoothing: 0.5 # Φ fitted on demo states smoothed by 0.5 demo stds (PickAndPlace's pair)
