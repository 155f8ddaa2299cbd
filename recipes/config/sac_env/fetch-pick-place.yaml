# @package _global_
# The SAC recipe's defaults on Fetch PickAndPlace, over those in sac_shaping.yaml
# (the command line still wins). Sub-optimal demos, 160k (benchmarks/results/sac_robot/,
# sac_bc/, sac_proposal/):
# - obs_norm, critic_init, demo_critic_fraction: the TD3 recipe's defaults. With raw
#   states SAC was at 0.0-0.4 at every evaluation and ended at 0.0; with these it ended
#   at 1.0 / -8.3 (seed 0) and 1.0 / -8.1 (seed 1).
# - bc.nll_beta: the beta-NLL clone closes the gripper at the states where the demos do
#   and solved 4 of 4 seeds; eq 4.14's clone solved none.
# - proposal, actor_lr: that clone as a reference proposal, with the TD3 recipe's actor
#   learning rate beside it. Without them SAC lost the clone within 4k steps (0.0 at
#   4k on seeds 0 and 1, back at >= 0.9 for good from 80k on seed 0); with them it
#   stayed at 0.7-1.0 at every evaluation of seeds 0 and 1 (mean success 0.97 and
#   0.98, against 0.79 and 0.87 without), ending at 1.0 / -8.8 and 1.0 / -10.6
#   (-8.7 and -8.2 without: the return improves more slowly beside the reference).
#   Each alone did not hold the clone (seed 0).
sac:
  obs_norm: true
  critic_init: pessimistic
  demo_critic_fraction: 0.25
  proposal: bc
  actor_lr: 1e-4
bc:
  nll_beta: 0.5
