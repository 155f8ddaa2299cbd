"""rlshape: reinforcement learning from demonstrations through learned,
state-action potential-based reward shaping (TD3/SAC on TorchRL).

Sub-packages (imports only go downward)::

    objectives/   PotentialShapingLoss, BC pre-training, hybrid BC baselines
    potentials/   FlowPotential, GANPotential, EnsemblePotential, diagnostics
    data/         demonstration datasets, demo buffer, n-step returns
    envs/         tasks as TorchRL envs and scripted experts
    schedules     scale schedules k_t
"""

__version__ = "0.1.0"
