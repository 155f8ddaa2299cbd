"""Demonstration datasets, the demo buffer, cached potentials and n-step returns."""
from rlshape.data.buffers import (
    actor_states,
    add_potential,
    evaluate_potential,
    make_demo_buffer,
    make_replay_buffer,
    mix_batches,
)
from rlshape.data.datasets import (
    export_minari,
    import_minari,
    load_demos,
    save_demos,
    validate_demos,
)
from rlshape.data.nstep import TerminalAwareMultiStep, one_step
from rlshape.data.replay import ShapingReplay

__all__ = [
    "save_demos",
    "load_demos",
    "validate_demos",
    "export_minari",
    "import_minari",
    "TerminalAwareMultiStep",
    "ShapingReplay",
    "one_step",
    "make_replay_buffer",
    "make_demo_buffer",
    "add_potential",
    "evaluate_potential",
    "mix_batches",
    "actor_states",
]
