# @package _global_
# Plain TD3 (§5.1): no potential, no BC initialisation, no demos.
method_name: td3
potential: {kind: none}
bc: {epochs: 0}
