# @package _global_
# TD3+BC(λ=1e-4) (eq 5.1): J = λ·J_TD3 + J_BC over RL states and demo pairs, BC-initialised.
method_name: td3_bc_1e-4
potential: {kind: none}
method: {bc_lambda: 1e-4}
