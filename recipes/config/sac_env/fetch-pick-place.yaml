# @package sac
# The SAC recipe's defaults on Fetch PickAndPlace, over those in sac_shaping.yaml.
# Seed 0, 160k, sub-optimal demos: with raw states SAC was at 0.0-0.4 at every
# evaluation after step 0 and ended at 0.0; with states standardised by the demos,
# demo transitions in the critic batches and a pessimistic critic start (the TD3
# recipe's defaults) it reached 1.0 at 48k, held >= 0.9 from 64k on and ended at
# 1.0 / -8.3, although its NLL-cloned actor started at 0.0 (benchmarks/results/sac_robot/).
obs_norm: true
critic_init: pessimistic
demo_critic_fraction: 0.25
