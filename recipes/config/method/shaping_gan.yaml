# @package _global_
# TD3 + shaping with a WGAN-GP potential (eq 4.2).
method_name: shaping_gan
potential: {kind: gan}
