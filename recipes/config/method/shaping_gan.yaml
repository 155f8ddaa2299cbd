# @package _global_
# TD3 + shaping with a WGAN-GP potential (eq 4.2).
# With the td3.*=auto defaults a frozen BC actor is kept as a reference
# (rlshape.models.proposals); shaping_gan_thesis is Algorithm 2 without it.
method_name: shaping_gan
potential: {kind: gan}
