# @package _global_
# TD3 with a BC-initialised actor (§5.1), no potential.
method_name: td3_bc_init
potential: {kind: none}
