# @package _global_
# TD3 + shaping with a NF potential (eq 4.1) and the BC actor kept as a reference
# (not in the thesis): a frozen copy of the BC actor proposes an action beside π's in
# acting, evaluation and the bootstrap target, chosen where the critics are confident
# (rlshape.models.proposals); the critic starts at −1/(1−γ); the actor learns 10×
# slower and the targets follow every actor update, so the critic is informative
# before the actor moves. Measured on the robot tasks: benchmarks/results/robot_collapse.
# The TD3 recipe's defaults (td3.*=auto) resolve to the same settings for shaping_nf;
# this preset keeps them explicit (and the harness's cell names).
method_name: shaping_nf_ref
potential: {kind: nf}
td3: {proposal: bc, proposal_rule: confident, critic_init: pessimistic, actor_lr: 1e-4,
      target_update: step}
