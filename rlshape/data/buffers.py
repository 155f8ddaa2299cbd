"""Replay buffers for shaping: the RL buffer, the demonstration buffer (§4.4.2),
cached potentials, and batch mixing.

The critic never trains on demonstration pairs: demos have no reward and live in
their own :class:`~torchrl.data.TensorDictReplayBuffer`, which only feeds states
to the actor update (TorchRL's ``OfflineToOnlineReplayBuffer`` needs identical
keys in both buffers, which demos do not have).
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import Transform

from rlshape.data.nstep import one_step


def make_replay_buffer(
    capacity: int,
    batch_size: int,
    *,
    transform: Transform | None = None,
    device: torch.device | str = "cpu",
) -> TensorDictReplayBuffer:
    """A uniform-sampling ``TensorDictReplayBuffer`` over a ``LazyTensorStorage``.

    Pass a :class:`~rlshape.data.TerminalAwareMultiStep` as ``transform`` for the
    n-step buffer (it acts on ``extend``).
    """
    if capacity < 1 or batch_size < 1:
        raise ValueError(f"capacity and batch_size must be >= 1, got {capacity}, {batch_size}")
    return TensorDictReplayBuffer(
        storage=LazyTensorStorage(capacity, device=device),
        batch_size=batch_size,
        transform=transform,
    )


def make_demo_buffer(
    demos: TensorDictBase,
    batch_size: int,
    *,
    keys: tuple = ("observation", "action"),
    device: torch.device | str = "cpu",
) -> TensorDictReplayBuffer:
    """A ``TensorDictReplayBuffer`` holding the demonstration ``(s, a)`` pairs.

    Args:
        demos: demo TensorDict ``[N]`` with at least ``keys``.
        batch_size: number of demo states drawn per actor update.
    """
    if demos.batch_size.numel() == 0:
        raise ValueError("the demonstration set is empty")
    missing = [k for k in keys if k not in demos.keys(True)]
    if missing:
        raise ValueError(f"demonstrations lack the keys {missing}")
    data = demos.select(*keys).reshape(-1).to(device)
    buffer = make_replay_buffer(data.shape[0], batch_size, device=device)
    buffer.extend(data)
    return buffer


def evaluate_potential(
    potential: TensorDictModuleBase, tensordict: TensorDictBase
) -> torch.Tensor:
    """Φ of the ``(observation, action)`` pairs in ``tensordict``, shape ``[*B, 1]``.

    Works with any TensorDictModule whose in_keys are the potential's inputs and
    whose single out_key is the potential.
    """
    return potential(tensordict.select(*potential.in_keys)).get(potential.out_keys[0])


@torch.no_grad()
def add_potential(
    potential: TensorDictModuleBase, tensordict: TensorDictBase, key: str = "potential"
) -> TensorDictBase:
    """Cache the frozen potential Φ(s, a) of stored transitions under ``key``.

    Φ of a stored ``(s_t, a_t)`` never changes while Φ is frozen, so it is computed
    once at insertion; :class:`~rlshape.objectives.PotentialShapingLoss` reads it
    (scaled by ``k_t`` at use) instead of re-evaluating the potential. Root keys are
    left alone by the n-step transform, so the cache stays valid there too.

    Examples:
        >>> from rlshape.envs import expert_demos, make_env
        >>> from rlshape.potentials import FlowPotential
        >>> phi = FlowPotential(2, 2, num_transforms=1, hidden_features=[16])
        >>> _ = phi.fit(expert_demos("reach2d", 2), epochs=2, progress=False)
        >>> batch = add_potential(phi, make_env("reach2d").rollout(5))
        >>> batch["potential"].shape, batch["potential"].requires_grad
        (torch.Size([5, 1]), False)
    """
    return tensordict.set(key, evaluate_potential(potential, tensordict).detach())


def mix_batches(*batches: TensorDictBase) -> TensorDictBase:
    """Concatenate critic batches (e.g. a 1-step and an n-step one, §4.4.1).

    Each batch is marked 1-step where it has no ``"steps_to_next_obs"``, and only
    the keys all batches share are kept.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> one = TensorDict({"observation": torch.zeros(3, 2), "extra": torch.zeros(3)}, [3])
        >>> nstep = TensorDict({"observation": torch.ones(2, 2),
        ...                     "steps_to_next_obs": torch.full((2,), 5)}, [2])
        >>> batch = mix_batches(one, nstep)
        >>> batch.shape, sorted(batch.keys())  # "extra" is not in both
        (torch.Size([5]), ['observation', 'steps_to_next_obs'])
        >>> batch["steps_to_next_obs"].tolist()
        [1, 1, 1, 5, 5]
    """
    if not batches:
        raise ValueError("mix_batches needs at least one batch")
    batches = [one_step(b.reshape(-1)) for b in batches]
    common = set(batches[0].keys(True, True))
    for b in batches[1:]:
        common &= set(b.keys(True, True))
    return torch.cat([b.select(*common) for b in batches], 0)


def actor_states(
    rl_batch: TensorDictBase, demo_batch: TensorDictBase | None, keys: list
) -> TensorDictBase:
    """States for the actor update: RL-buffer states and demo states (§4.4.2).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> rl = TensorDict({"observation": torch.zeros(4, 2), "action": torch.zeros(4, 2)}, [4])
        >>> demos = TensorDict({"observation": torch.ones(2, 2), "action": torch.ones(2, 2)}, [2])
        >>> states = actor_states(rl, demos, ["observation"])
        >>> states.shape, list(states.keys()), states["observation"][:, 0].tolist()
        (torch.Size([6]), ['observation'], [0.0, 0.0, 0.0, 0.0, 1.0, 1.0])
    """
    parts = [rl_batch.reshape(-1).select(*keys)]
    if demo_batch is not None:
        parts.append(demo_batch.reshape(-1).select(*keys))
    return torch.cat(parts, 0)


__all__ = ["make_replay_buffer", "make_demo_buffer", "evaluate_potential", "add_potential",
           "mix_batches",
           "actor_states"]
