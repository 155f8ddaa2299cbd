# @package _global_
# TD3 + shaping with a normalizing-flow potential (eq 4.1): the recipe's default.
# With the td3.*=auto defaults a frozen BC actor is kept as a reference
# (rlshape.models.proposals); shaping_nf_thesis is Algorithm 2 without it.
method_name: shaping_nf
potential: {kind: nf}
