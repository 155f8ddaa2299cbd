"""Learned shaping potentials Φ(s, a) (thesis §4.2, §4.4.4) and their diagnostics (§5.4)."""
from .base import InputNormalizer, PotentialBase
from .flow import FlowPotential
from .gan import GANPotential

__all__ = ["FlowPotential", "GANPotential", "InputNormalizer", "PotentialBase"]
