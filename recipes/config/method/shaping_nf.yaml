# @package _global_
# TD3 + shaping with a normalizing-flow potential (eq 4.1): the recipe's default.
method_name: shaping_nf
potential: {kind: nf}
