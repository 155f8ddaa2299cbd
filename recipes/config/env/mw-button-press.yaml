# MW-button-press (MetaWorld 3 button-press-v3; thesis Table 5.1 long-horizon task; Appendix A).
name: mw-button-press
kwargs: {obs: reduced}   # passed to rlshape.envs.make_env; obs: full for the 39-d state
num_envs: 1              # copies of the env stepped together; the MetaWorld tasks take only 1
horizon: 150             # the thesis's horizon
gamma: 0.99
optimal_return: null     # unknown
total_frames: 3750000    # 2500 epochs x 1500 steps
init_random_frames: 0
frames_per_batch: 1500   # env steps per epoch (E x T)
updates_per_batch: 40    # batches per epoch (B)
nstep: 30
eval_every: 15000        # env steps between evaluations
eval_episodes: 10
demo_episodes: 10
