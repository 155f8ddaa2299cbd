"""Scripted peg-insertion experts and their demonstrations (see :mod:`rlshape.envs.peg`).

``optimal`` lifts just over the walls while moving straight to above the hole, then
inserts; ``suboptimal-lift`` exaggerates the lift (0.15 m ± 3 cm per episode);
``suboptimal`` adds push-away demonstrations (thesis §5.5, fig 5.6).
"""
from __future__ import annotations

import numpy as np
import torch

from rlshape.envs._rollout import collect_demos
from rlshape.envs.gym_utils import noisy_expert_policy
from rlshape.envs.peg import (
    GOAL,
    HORIZON,
    LIFT_JITTER,
    PEG_TIP_OFFSET,
    PUSH_AWAY_FRACTION,
    START_NOISE,
    STEP_SIZE,
    SUBOPTIMAL_LIFT,
    WALL_TOP,
    make,
)


def expert_action(obs: np.ndarray, quality: str = "optimal", *, lift: float = SUBOPTIMAL_LIFT,
                  planar: bool = False) -> np.ndarray:
    """Scripted peg-insertion action from the 6-d observation (stateless)."""
    grip = obs[:3]
    tip = grip - np.array([0.0, 0.0, PEG_TIP_OFFSET])
    goal = np.asarray(GOAL)
    dxy = goal[:2] - tip[:2]
    # above the hole (or already in it): insert, correcting xy on the way down
    in_column = np.linalg.norm(dxy) < (0.012 if tip[2] < WALL_TOP else 0.006)
    safe_z = WALL_TOP + 0.015
    insert = goal - np.array([0.0, 0.0, 0.01])
    across = np.array([goal[0], goal[1], max(tip[2], safe_z)])
    if in_column:
        target = insert
    elif quality == "optimal":
        target = across
    else:
        high = safe_z + lift
        if tip[2] < high - 0.01 and np.linalg.norm(dxy) > 0.03:
            target = np.array([tip[0], tip[1], high])  # straight up first
        else:
            target = across
    action = np.zeros(4)
    action[:3] = np.clip((target - tip) / STEP_SIZE, -1.0, 1.0)
    if planar:
        action[1] = 0.0
    return action


QUALITIES = ("optimal", "suboptimal", "suboptimal-lift")


def expert_demos(
    num_episodes: int,
    *,
    planar: bool = False,
    quality: str = "optimal",
    noise: float = 0.0,
    obs_noise: float = 0.0,
    seed: int = 0,
    horizon: int = HORIZON,
    start_noise: float = START_NOISE,
    lift: float = SUBOPTIMAL_LIFT,
    lift_jitter: float = LIFT_JITTER,
    push_away_fraction: float = PUSH_AWAY_FRACTION,
    only_success: bool = True,
    return_success_rate: bool = False,
    progress=None,
):
    """Demonstrations of the scripted peg-insertion expert (:func:`expert_action`).

    ``quality``: ``"optimal"``, ``"suboptimal-lift"`` or ``"suboptimal"`` (the lift
    demos plus push-away demos, see the module docstring). ``noise``/``obs_noise``:
    std of Gaussian noise on the actions / on the expert's inputs (thesis §5.3);
    ``lift``/``lift_jitter``: the sub-optimal expert's extra lift and its per-episode
    uniform spread; ``push_away_fraction``: share of push-away episodes in
    ``"suboptimal"``.
    """
    if quality not in QUALITIES:
        raise ValueError(f"unknown peg demo quality {quality!r}; expected one of {QUALITIES}")
    env = make(planar=planar, horizon=horizon, start_noise=start_noise, seed=seed)
    rng = np.random.default_rng(seed)
    episode = {"lift": lift, "turn": 0}

    def expert(o: np.ndarray, step: int) -> np.ndarray:
        if step == 0:  # per-episode randomisation: lift height, push-away turn step
            episode["lift"] = lift + rng.uniform(-lift_jitter, lift_jitter)
            push = quality == "suboptimal" and rng.random() < push_away_fraction
            episode["turn"] = int(rng.integers(1, 3)) if push else 0
        if quality == "optimal" or step < episode["turn"]:
            return expert_action(o, "optimal", planar=planar)
        return expert_action(o, "suboptimal", lift=episode["lift"], planar=planar)

    def lock_y(action: torch.Tensor) -> torch.Tensor:
        if planar:
            action[1] = 0.0
        return action

    noisy = noisy_expert_policy(expert, noise=noise, obs_noise=obs_noise, rng=rng,
                                progress=progress, after_noise=lock_y)

    def policy(td):
        td = noisy(td)  # mark the optimal prefix of push-away episodes (dropped below)
        step = int(td.get("step_count", torch.zeros(1)).reshape(-1)[0])
        return td.set("demo_keep", torch.tensor([step >= episode["turn"]]))

    demos, rate = collect_demos(
        env, policy, num_episodes, max_steps=horizon, only_success=only_success
    )
    env.close()
    keep = demos.get("demo_keep").reshape(-1)
    demos = demos[keep].exclude("demo_keep")
    return (demos, rate) if return_success_rate else demos


# ``make`` is re-exported: the task registry (rlshape.envs) reads both from this module
__all__ = ["expert_action", "expert_demos", "make", "QUALITIES"]
