# Reach-2D (thesis §5.4; Appendix A "toy tasks").
name: reach2d
kwargs: {}               # passed to rlshape.envs.make_env
num_envs: 1              # copies of the env stepped together (one policy call for all; 1 = one env)
horizon: 20
gamma: 0.95
optimal_return: -7.0     # known optimum: summary.json reports the first step it is reached
total_frames: 20000
init_random_frames: 0
frames_per_batch: 200    # env steps per epoch (E x T)
updates_per_batch: 40    # batches per epoch (B)
nstep: 1                 # n-step return not used on toy tasks
eval_every: 1000         # env steps between evaluations
eval_episodes: 5
demo_episodes: 10
