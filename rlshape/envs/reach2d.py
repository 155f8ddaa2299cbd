"""Reach-2D (thesis §5.4, Fig. 5.1): a point mass driven to the origin.

State ``s = (x, y)``, action ``v`` (target velocity) clipped to ``[-1, 1]^2``,
``s' = s + 0.1·clip(v)``. Start ``(-0.8, -0.8)``, goal ``g = (0, 0)``, goal set
``‖s - g‖ < 0.05``, horizon 20 (truncation; no termination: the task asks the
mass to reach *and stay*). Reward ``r_t = -1`` while ``s_{t+1}`` is outside the
goal set and ``0`` once inside, so the optimal return from the start is ``-7``
(8 full-speed steps, the last of which lands on the goal).

The env is written in torch and batched: ``make(batch_size=[B])`` steps ``B``
independent point masses at once.
"""
from __future__ import annotations

from typing import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import EnvBase, StepCounter, TransformedEnv

from rlshape.envs._rollout import collect_demos

START = (-0.8, -0.8)
GOAL = (0.0, 0.0)
RADIUS = 0.05
STEP_SIZE = 0.1
HORIZON = 20


class Reach2DEnv(EnvBase):
    """Batched Reach-2D point-mass env (no time limit; see :func:`make`).

    Keys: ``"observation"`` ``[*B, 2]`` position; ``"action"`` ``[*B, 2]``;
    ``("next", "reward")`` ``[*B, 1]`` in {-1, 0}; ``("next", "is_success")``
    ``[*B, 1]`` bool; ``"terminated"`` is always false.

    Args:
        batch_size: number of parallel point masses (``()`` for a single one).
        start: start position; ``start_noise`` adds uniform noise in
            ``[-start_noise, start_noise]`` per coordinate at reset.
        goal, radius, step_size: task geometry.
        device: torch device.
    """

    batch_locked = True

    def __init__(
        self,
        batch_size: Sequence[int] | torch.Size = (),
        *,
        start: Sequence[float] = START,
        goal: Sequence[float] = GOAL,
        radius: float = RADIUS,
        step_size: float = STEP_SIZE,
        start_noise: float = 0.0,
        device: torch.device | str = "cpu",
        seed: int | None = None,
    ) -> None:
        super().__init__(device=device, batch_size=torch.Size(batch_size))
        self.start = torch.tensor(start, dtype=torch.float32, device=self.device)
        self.goal = torch.tensor(goal, dtype=torch.float32, device=self.device)
        self.radius, self.step_size, self.start_noise = radius, step_size, start_noise
        bs = self.batch_size
        self.observation_spec = Composite(
            observation=Unbounded((*bs, 2), dtype=torch.float32, device=self.device),
            shape=bs,
        )
        self.action_spec = Bounded(-1.0, 1.0, (*bs, 2), dtype=torch.float32, device=self.device)
        self.reward_spec = Unbounded((*bs, 1), dtype=torch.float32, device=self.device)
        self.full_done_spec = Composite(
            done=Bounded(False, True, (*bs, 1), dtype=torch.bool, device=self.device),
            terminated=Bounded(False, True, (*bs, 1), dtype=torch.bool, device=self.device),
            truncated=Bounded(False, True, (*bs, 1), dtype=torch.bool, device=self.device),
            is_success=Bounded(False, True, (*bs, 1), dtype=torch.bool, device=self.device),
            shape=bs,
        )
        self._position = self.start.expand(*bs, 2).clone()
        self._generator = torch.Generator(device=self.device)
        self._set_seed(seed if seed is not None else 0)

    def _set_seed(self, seed: int | None) -> None:
        self._generator.manual_seed(int(seed) if seed is not None else 0)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        bs = self.batch_size
        fresh = self.start.expand(*bs, 2).clone()
        if self.start_noise > 0:
            noise = torch.rand(fresh.shape, generator=self._generator, device=self.device)
            fresh = fresh + (2 * noise - 1) * self.start_noise
        mask = None
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict.get("_reset").reshape(*bs, 1)
        self._position = fresh if mask is None else torch.where(mask, fresh, self._position)
        return TensorDict(
            {
                "observation": self._position.clone(),
                **self._flags(self._position),
            },
            batch_size=bs,
            device=self.device,
        )

    def _flags(self, position: torch.Tensor) -> dict:
        """Done flags (never terminated: the task is to reach *and stay*) and success."""
        inside = self.is_inside(position)
        false = torch.zeros_like(inside)
        return {"done": false, "terminated": false, "truncated": false, "is_success": inside}

    def is_inside(self, position: torch.Tensor) -> torch.Tensor:
        """``‖s - g‖ < radius`` as a ``[*B, 1]`` bool tensor."""
        return (position - self.goal).norm(dim=-1, keepdim=True) < self.radius

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action")
        if action.shape[-1] != 2:
            raise ValueError(f"Reach-2D expects actions of size 2, got shape {tuple(action.shape)}")
        if not torch.isfinite(action).all():
            raise ValueError("Reach-2D received a non-finite (NaN/inf) action")
        self._position = self._position + self.step_size * action.clamp(-1.0, 1.0)
        flags = self._flags(self._position)
        reward = flags["is_success"].to(torch.float32) - 1.0
        return TensorDict(
            {"observation": self._position.clone(), "reward": reward, **flags},
            batch_size=self.batch_size,
            device=self.device,
        )


START_NOISE = 0.02  # default start offset (uniform ±0.02 per coordinate)


def make(
    batch_size: Sequence[int] | torch.Size = (),
    *,
    horizon: int = HORIZON,
    start_noise: float = START_NOISE,
    device: torch.device | str = "cpu",
    num_envs: int = 1,
    **kwargs,
) -> TransformedEnv:
    """Reach-2D with the thesis's 20-step horizon (a ``StepCounter`` truncation).

    Every reset starts uniformly ±``start_noise`` (default 0.02) from (−0.8, −0.8),
    so demo episodes differ; up to ±0.035 the optimal return stays −7 (7 full-speed
    steps leave the mass ≥ 0.11 from the goal, the 8th lands within 0.03).
    ``num_envs > 1`` is ``batch_size=[num_envs]`` (the other tasks' name for it)."""
    if num_envs != 1:
        if tuple(batch_size):
            raise ValueError(f"give batch_size={tuple(batch_size)} or num_envs={num_envs}, "
                             "not both")
        batch_size = (num_envs,)
    return TransformedEnv(
        Reach2DEnv(batch_size, device=device, start_noise=start_noise, **kwargs),
        StepCounter(max_steps=horizon),
    )


def expert_action(
    position: torch.Tensor, quality: str = "optimal", goal: Sequence[float] = GOAL
) -> torch.Tensor:
    """Scripted expert velocity.

    ``"optimal"``: straight line to the goal at full speed, then stop (7 steps of
    reward -1 from the start). ``"suboptimal"``: an L-shaped detour, first
    straight up to the goal's height, then right (15 steps of reward -1).
    """
    goal_t = torch.as_tensor(goal, dtype=position.dtype, device=position.device)
    target = goal_t.expand_as(position)
    if quality == "suboptimal":
        # first straight up until within half a goal radius of the goal's height
        below = (goal_t[1] - position[..., 1]) > RADIUS / 2
        waypoint = torch.stack([position[..., 0], goal_t[1].expand_as(position[..., 1])], -1)
        target = torch.where(below.unsqueeze(-1), waypoint, target)
    return ((target - position) / STEP_SIZE).clamp(-1.0, 1.0)


def expert_demos(
    num_episodes: int,
    *,
    quality: str = "optimal",
    noise: float = 0.0,
    seed: int = 0,
    only_success: bool = True,
    return_success_rate: bool = False,
    **env_kwargs,
):
    """Demonstrations of the scripted Reach-2D expert (see :func:`expert_action`).

    ``noise`` is the std of Gaussian noise added to the expert's actions.
    """
    generator = torch.Generator().manual_seed(seed)
    env = make(batch_size=(num_episodes,), **env_kwargs)
    env.set_seed(seed)

    def policy(td: TensorDictBase) -> TensorDictBase:
        action = expert_action(td["observation"], quality)
        if noise > 0:
            action = action + noise * torch.randn(action.shape, generator=generator)
        return td.set("action", action.clamp(-1.0, 1.0))

    demos, rate = collect_demos(
        env, policy, num_episodes, max_steps=env_kwargs.get("horizon", HORIZON),
        only_success=only_success,
    )
    return (demos, rate) if return_success_rate else demos
