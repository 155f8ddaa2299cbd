# @package _global_
# The SAC recipe's defaults on PegInsertion (3-D), over those in sac_shaping.yaml
# (the command line still wins).
# With raw states the NLL-cloned actor failed the task from its first evaluation
# (seed 0: success 0.0 at step 0 and at every evaluation to 64k); with states
# standardised by the demos, demo transitions in the critic batches and a pessimistic
# critic start (the TD3 recipe's defaults) it started at 1.0, dipped to 0.0 for
# 4k-24k and held 1.0 from 28k on (benchmarks/results/sac_robot/).
sac:
  obs_norm: true
  critic_init: pessimistic
  demo_critic_fraction: 0.25
