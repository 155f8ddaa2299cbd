# @package _global_
# TD3+BC(λ) with the Q-filter (§5.1): BC only where Q(s,a_d) > Q(s,π(s)).
method_name: td3_bc_qfilter
potential: {kind: none}
method: {bc_lambda: 1e-4, q_filter: true}
