"""The replay path of Algorithm 2: a 1-step buffer B, an optional n-step buffer
Bⁿ (§4.4.1), the demonstration buffer D (§4.4.2), and Φ(s,a) cached at insertion
(with a bootstrap proposal, also its action and Φ at s': ``set_bootstrap_cache``).
"""
from __future__ import annotations

from collections.abc import Callable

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
from rlshape.data.validation import validate_demos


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
        demos: demonstration TensorDict ``[N]`` for the actor update, or ``None``;
            validated (:func:`~rlshape.data.validate_demos`: finite values, the
            potential's widths), and every collected batch must have its widths.
        demo_batch_size: demo states drawn per actor update (with ``batch_size``
            RL states, a fixed ratio).
        potential: frozen potential whose Φ(s,a) is cached at insertion under
            ``cache_key``, or ``None``.
        demo_critic_fraction: share of every critic batch drawn from the demo
            *transitions* (their real sparse rewards and next states, which the
            demo rollouts carry), as in DDPGfD / RLPD. ``0`` (the thesis,
            Algorithm 2) keeps the critic off the demos. Q-learning on logged
            transitions is off-policy-correct, so sub-optimal demos do not bias
            the critic; they teach it Q̃ at the demonstrated actions, where Φ is
            highest and the RL buffer (noisy actions) is thinnest.

    Examples:
        A 1-step and a 3-step buffer (eq 4.12) with Φ cached at insertion, and the
        demo buffer D for the actor's states:

        >>> from rlshape.envs import expert_demos, make_env
        >>> from rlshape.potentials import FlowPotential
        >>> demos = expert_demos("reach2d", 4)
        >>> phi = FlowPotential(2, 2, num_transforms=1, hidden_features=[16])
        >>> _ = phi.fit(demos, epochs=2, progress=False)
        >>> replay = ShapingReplay(1000, 32, gamma=0.95, nstep=3, demos=demos,
        ...                        demo_batch_size=8, potential=phi)
        >>> rollout = make_env("reach2d").rollout(10)  # random actions, [T] = [10]
        >>> replay.extend(rollout)
        >>> len(replay), len(replay.nstep_buffer)  # Bⁿ keeps the last n steps back
        (10, 7)
        >>> batch = replay.sample_critic()  # 16 rows from B, 16 from Bⁿ
        >>> batch.shape, "potential" in batch.keys(), "steps_to_next_obs" in batch.keys()
        (torch.Size([32]), True, True)
        >>> replay.sample_actor(batch, ["observation"]).shape  # + 8 demo states
        torch.Size([40])
        >>> replay.clear_nstep()
        >>> len(replay.nstep_buffer)
        0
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
        demo_critic_fraction: float = 0.0,
        device: torch.device | str = "cpu",
    ) -> None:
        if nstep < 1:
            raise ValueError(f"nstep must be >= 1, got {nstep}")
        if not 0.0 <= demo_critic_fraction < 1.0:
            raise ValueError(f"demo_critic_fraction must be in [0, 1), got {demo_critic_fraction}")
        if demos is not None:  # one validator for every entry point (data/validation.py)
            validate_demos(demos, observation_dim=getattr(potential, "observation_dim", None),
                           action_dim=getattr(potential, "action_dim", None),
                           where="ShapingReplay")
        self.nstep = nstep
        self.batch_size = batch_size
        #: (observation, action) widths of the demos; every collected batch must match
        self._widths = None if demos is None else (demos.get("observation").shape[-1],
                                                   demos.get("action").shape[-1])
        demo_critic_batch = int(round(demo_critic_fraction * batch_size))
        rl_batch = batch_size - demo_critic_batch
        one_step_batch = rl_batch if nstep == 1 else rl_batch - batch_size // 2
        if one_step_batch < 1:
            raise ValueError(f"batch_size {batch_size} leaves no 1-step RL transitions with "
                             f"demo_critic_fraction={demo_critic_fraction} and nstep={nstep}")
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
        self.demo_transitions = None
        if demo_critic_batch > 0:
            if demos is None:
                raise ValueError("demo_critic_fraction > 0 needs demos")
            keys = ["observation", "action", ("next", "observation"), ("next", "reward"),
                    ("next", "done"), ("next", "terminated")]
            missing = [k for k in keys if k not in demos.keys(True)]
            if missing:
                raise ValueError(f"demo_critic_fraction > 0 needs demo transitions; the demos "
                                 f"lack {missing} (demos of (s, a) pairs only: set "
                                 "demo_critic_fraction=0, td3.demo_critic_fraction=0 or "
                                 "sac.demo_critic_fraction=0 in the recipes)")
            data = demos.select(*keys).reshape(-1).to(device)
            if potential is not None:
                data = add_potential(potential, data, cache_key)
            self._demo_data, self._demo_critic_batch, self._device = data, demo_critic_batch, device
            self.demo_transitions = make_replay_buffer(data.shape[0], demo_critic_batch,
                                                       device=device)
            self.demo_transitions.extend(data)
        self._bootstrap_cache: Callable[[TensorDictBase], dict] | None = None

    def set_bootstrap_cache(self, fn: Callable[[TensorDictBase], dict] | None) -> None:
        """Store ``fn(transitions)`` (``{key: tensor [*B, ...]}``, e.g. a TD3 loss's
        :meth:`~rlshape.objectives.fused_td3.FusedTD3.bootstrap_cache`) with every
        1-step transition from now on, and with the demo transitions (recomputed
        here: call it again when what ``fn`` reads changes). The n-step buffer gets
        none of it (its next state is n steps on), so a batch mixed with n-step rows
        carries none of these keys and the loss computes them instead. If the
        1-step buffer already holds rows without them (a run resumed from a
        checkpoint written without the cache), nothing is stored either.
        ``None`` stops it."""
        if fn is not None and len(self.buffer) > 0:
            stored = set(self.buffer[:1].keys(True, True))
            if not set(fn(self.buffer[:1]).keys()) <= stored:
                fn = None
        self._bootstrap_cache = fn
        if self.demo_transitions is not None:
            data = self._demo_data
            if fn is not None:
                data = data.clone(False).update(fn(data))
            self.demo_transitions = make_replay_buffer(data.shape[0], self._demo_critic_batch,
                                                       device=self._device)
            self.demo_transitions.extend(data)

    def __len__(self) -> int:
        return len(self.buffer)

    def extend(self, data: TensorDictBase) -> None:
        """Store collected transitions (time dimension last) in B and Bⁿ."""
        if self._widths is not None:
            widths = (data.get("observation").shape[-1], data.get("action").shape[-1])
            if widths != self._widths:
                raise ValueError(
                    f"ShapingReplay.extend: collected transitions have observation/action "
                    f"widths {widths}, but the demos have {self._widths}: the demos do not "
                    "come from this env")
        if self.potential is not None:
            data = add_potential(self.potential, data, self.cache_key)
        one_step = data
        if self._bootstrap_cache is not None:
            one_step = data.clone(False).update(self._bootstrap_cache(data))
        self.buffer.extend(one_step.reshape(-1))
        if self.nstep_buffer is not None:
            self.nstep_buffer.extend(data)

    def clear_nstep(self) -> None:
        """Empty the n-step buffer Bⁿ (Algorithm 2 line 23: once per epoch, so its
        n-step returns come from the current policy); a no-op without n-step."""
        if self.nstep_buffer is not None:
            self.nstep_buffer.empty()

    def sample_critic(self) -> TensorDictBase:
        """A critic batch: 1-step transitions, mixed with n-step ones and demo
        transitions if enabled (only the keys all parts share are kept)."""
        parts = [self.buffer.sample()]
        if self.nstep_buffer is not None and len(self.nstep_buffer) > 0:
            parts.append(self.nstep_buffer.sample())
        if self.demo_transitions is not None:
            parts.append(self.demo_transitions.sample())
        return mix_batches(*parts)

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
