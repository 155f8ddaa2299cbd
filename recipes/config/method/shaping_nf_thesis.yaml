# @package _global_
# TD3 + shaping with a NF potential (eq 4.1) exactly as the thesis's Algorithm 2 / Appendix A:
# no BC reference proposal, PyTorch's critic init, actor lr 1e-3, one soft target
# update per epoch. The default presets (shaping_nf) add the BC reference.
method_name: shaping_nf_thesis
potential: {kind: nf, flow_hidden: [256, 256], flow_transforms: 4}
td3: {proposal: none, critic_init: default, actor_lr: 1e-3, target_update: epoch}
