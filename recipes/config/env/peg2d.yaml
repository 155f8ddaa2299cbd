# Gym-PegInsertion-2D (thesis Table 5.1 toy task, §5.5; Appendix A "toy tasks").
# gamma 0.975 as in the original PegInsertion code.
name: peg2d
kwargs: {}               # passed to rlshape.envs.make_env (e.g. {start_noise: 0.02})
num_envs: 1              # copies of the env stepped together (one policy call for all; 1 = one env)
horizon: 40
gamma: 0.975
optimal_return: null     # unknown; the scripted optimal expert scores -7
total_frames: 20000      # 100 epochs x 200 steps
init_random_frames: 0
frames_per_batch: 200    # env steps per epoch (E x T)
updates_per_batch: 40    # batches per epoch (B)
nstep: 1                 # n-step return not used on toy tasks
eval_every: 1000         # env steps between evaluations
eval_episodes: 5
demo_episodes: 40
