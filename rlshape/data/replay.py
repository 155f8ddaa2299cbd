"""The replay path of Algorithm 2: a 1-step buffer B, an optional n-step buffer
Bⁿ (§4.4.1), the demonstration buffer D (§4.4.2), and Φ(s,a) cached at insertion.
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from rlshape.data.buffers import (
    actor_states,
    add_potential,
    make_demo_buffer,
    make_replay_buffer,
    mix_batches,
)
from rlshape.data.nstep import TerminalAwareMultiStep


class ShapingReplay:
    """Buffers for TD3/SAC from demonstrations via shaping.

    Args:
        capacity: size of the 1-step buffer B.
        batch_size: critic batch size. With n-step on, half of it comes from B and
            half from Bⁿ (the original implementation's mix).
        gamma: discount (used by the n-step sums).
        nstep: n for the n-step buffer; ``1`` disables it.
        nstep_capacity: size of Bⁿ; it holds only the latest transitions, which come
            from a policy close to the current one.
        demos: demonstration TensorDict ``[N]`` for the actor update, or ``None``.
        demo_batch_size: demo states drawn per actor update (with ``batch_size``
            RL states, a fixed ratio).
        potential: frozen potential whose Φ(s,a) is cached at insertion under
            ``cache_key``, or ``None``.
    """

    def __init__(
        self,
        capacity: int,
        batch_size: int,
        *,
        gamma: float,
        nstep: int = 1,
        nstep_capacity: int = 10_000,
        demos: TensorDictBase | None = None,
        demo_batch_size: int = 128,
        potential: TensorDictModuleBase | None = None,
        cache_key: str = "potential",
        device: torch.device | str = "cpu",
    ) -> None:
        if nstep < 1:
            raise ValueError(f"nstep must be >= 1, got {nstep}")
        self.nstep = nstep
        self.batch_size = batch_size
        one_step_batch = batch_size if nstep == 1 else batch_size - batch_size // 2
        self.buffer = make_replay_buffer(capacity, one_step_batch, device=device)
        self.nstep_buffer = None
        if nstep > 1:
            self.nstep_buffer = make_replay_buffer(
                nstep_capacity, batch_size // 2, device=device,
                transform=TerminalAwareMultiStep(nstep, gamma),
            )
        self.demo_buffer = (
            make_demo_buffer(demos, demo_batch_size, device=device)
            if demos is not None and demo_batch_size > 0 else None
        )
        self.potential = potential
        self.cache_key = cache_key

    def __len__(self) -> int:
        return len(self.buffer)

    def extend(self, data: TensorDictBase) -> None:
        """Store collected transitions (time dimension last) in B and Bⁿ."""
        if self.potential is not None:
            data = add_potential(self.potential, data, self.cache_key)
        self.buffer.extend(data.reshape(-1))
        if self.nstep_buffer is not None:
            self.nstep_buffer.extend(data)

    def clear_nstep(self) -> None:
        """Empty the n-step buffer Bⁿ (Algorithm 2 line 23: once per epoch, so its
        n-step returns come from the current policy); a no-op without n-step."""
        if self.nstep_buffer is not None:
            self.nstep_buffer.empty()

    def sample_critic(self) -> TensorDictBase:
        """A critic batch: 1-step transitions, mixed with n-step ones if enabled."""
        batch = self.buffer.sample()
        if self.nstep_buffer is not None and len(self.nstep_buffer) > 0:
            return mix_batches(batch, self.nstep_buffer.sample())
        return mix_batches(batch)

    def sample_demos(self) -> TensorDictBase:
        """A batch of demonstration ``(s, a)`` pairs (for BC terms)."""
        if self.demo_buffer is None:
            raise ValueError("this ShapingReplay holds no demonstrations (demos=None)")
        return self.demo_buffer.sample()

    def sample_actor(self, rl_batch: TensorDictBase, keys: list) -> TensorDictBase:
        """Actor states: those of ``rl_batch`` plus a demo batch (if demos are set)."""
        demo = self.demo_buffer.sample() if self.demo_buffer is not None else None
        return actor_states(rl_batch, demo, keys)


__all__ = ["ShapingReplay"]
