"""Gym-PegInsertion and Gym-PegInsertion-2D (thesis Table 5.1).

What was built (a *faithful simplified* model rather than the full Fetch arm, as
the issue allows): ``assets/peg_insertion.xml`` is a MuJoCo scene in the Fetch
frame (table top at z = 0.4) with a gripper body on three slide joints, welded to
a mocap body exactly as gymnasium-robotics drives the Fetch end effector, holding
a rigid 3×3×10 cm peg, and a square hole (4 walls, inner half-width 2.5 cm, i.e.
1 cm clearance, 6 cm deep) on the table. Each env step sets the mocap target to
``gripper + 0.05 m × clip(action[:3], -1, 1)`` and runs 20 MuJoCo substeps of
2 ms (Fetch's ``n_substeps``/timestep); ``action[3]`` (the gripper channel) is
ignored, as in the original PegInsertion.

* observation (6-d): gripper position and gripper linear velocity × dt (the
  Fetch convention, metres per step);
* success: ``‖peg_tip − goal‖ < 0.03`` with ``goal`` the bottom centre of the
  hole — the tip at least 3 cm inside the hole; reward ``is_success − 1``;
* start: gripper at :data:`START_3D` (peg tip 3 cm below the top of the walls, so
  the peg must be lifted over them), plus uniform noise of ±``start_noise``;
* ``planar=True`` (``peg2d``): start at the hole's y and the y action zeroed, so
  all motion is in the x–z plane;
* horizon 40 (``StepCounter``); presets use γ = 0.975.

Scripted experts: ``optimal`` lifts just over the walls while moving straight to
above the hole, then inserts; ``suboptimal`` exaggerates the lift (first straight
up by ``lift`` = 0.15 m above the walls, then across, then down; thesis Fig. 5.6).
"""
from __future__ import annotations

from importlib import resources

import gymnasium as gym
import mujoco
import numpy as np
import torch
from tensordict import TensorDictBase

from rlshape.envs._rollout import collect_demos
from rlshape.envs.gym_utils import add_action_noise, wrap_gym

HORIZON = 40
N_SUBSTEPS = 20
STEP_SIZE = 0.05
HOLE_XY = (1.30, 0.75)
GOAL = (1.30, 0.75, 0.40)  # bottom centre of the hole (the table top)
WALL_TOP = 0.46
PEG_TIP_OFFSET = 0.12  # peg tip is this far below the gripper site
START_3D = (1.15, 0.60, 0.55)
START_2D = (1.15, 0.75, 0.55)
SUCCESS_THRESHOLD = 0.03
WORKSPACE_LOW = (1.05, 0.45, 0.40)
WORKSPACE_HIGH = (1.55, 1.05, 0.85)
SUBOPTIMAL_LIFT = 0.15


def asset_path() -> str:
    return str(resources.files("rlshape.envs") / "assets" / "peg_insertion.xml")


class PegInsertionGymEnv(gym.Env):
    """Gymnasium env of the peg scene (see module docstring); info ``is_success``."""

    metadata = {"render_modes": []}

    def __init__(self, planar: bool = False, start_noise: float = 0.0) -> None:
        self.planar = planar
        self.start_noise = float(start_noise)
        self.model = mujoco.MjModel.from_xml_path(asset_path())
        self.data = mujoco.MjData(self.model)
        self.dt = self.model.opt.timestep * N_SUBSTEPS
        self._grip = self.model.site("grip").id
        self._tip = self.model.site("peg_tip").id
        self.goal = np.asarray(GOAL)
        self.start = np.asarray(START_2D if planar else START_3D)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (6,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (4,), np.float32)
        self._vel = np.zeros(6)

    def _obs(self) -> np.ndarray:
        mujoco.mj_objectVelocity(self.model, self.data, mujoco.mjtObj.mjOBJ_SITE,
                                 self._grip, self._vel, 0)
        pos = self.data.site_xpos[self._grip]
        return np.concatenate([pos, self._vel[3:] * self.dt]).astype(np.float32)

    def is_success(self) -> bool:
        return bool(np.linalg.norm(self.data.site_xpos[self._tip] - self.goal) < SUCCESS_THRESHOLD)

    def reset(self, *, seed: int | None = None, options=None):
        super().reset(seed=seed)
        mujoco.mj_resetData(self.model, self.data)
        start = self.start.copy()
        if self.start_noise > 0:
            offset = self.np_random.uniform(-self.start_noise, self.start_noise, 3)
            if self.planar:
                offset[1] = 0.0
            start = start + offset
        self.data.qpos[:3] = start
        self.data.mocap_pos[0] = start
        mujoco.mj_forward(self.model, self.data)
        return self._obs(), {"is_success": float(self.is_success())}

    def step(self, action):
        action = np.clip(np.asarray(action, dtype=np.float64).reshape(-1), -1.0, 1.0)
        delta = STEP_SIZE * action[:3]  # action[3] (gripper) ignored
        if self.planar:
            delta[1] = 0.0
        target = np.clip(self.data.site_xpos[self._grip] + delta, WORKSPACE_LOW, WORKSPACE_HIGH)
        self.data.mocap_pos[0] = target
        mujoco.mj_step(self.model, self.data, nstep=N_SUBSTEPS)
        success = self.is_success()
        return self._obs(), float(success) - 1.0, False, False, {"is_success": float(success)}


def make(
    *,
    planar: bool = False,
    horizon: int = HORIZON,
    start_noise: float = 0.0,
    seed: int | None = None,
    device: torch.device | str = "cpu",
):
    """PegInsertion (``planar=False``) or PegInsertion-2D (``planar=True``) as a TorchRL env."""
    gym_env = PegInsertionGymEnv(planar=planar, start_noise=start_noise)
    return wrap_gym(gym_env, horizon=horizon, success_info_key="is_success",
                    device=device, seed=seed)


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


def expert_demos(
    num_episodes: int,
    *,
    planar: bool = False,
    quality: str = "optimal",
    noise: float = 0.0,
    obs_noise: float = 0.0,
    seed: int = 0,
    horizon: int = HORIZON,
    start_noise: float = 0.0,
    lift: float = SUBOPTIMAL_LIFT,
    only_success: bool = True,
    return_success_rate: bool = False,
    progress=None,
):
    """Demonstrations of the scripted peg-insertion expert (:func:`expert_action`).

    ``noise``/``obs_noise``: std of Gaussian noise on the actions / on the
    expert's inputs (thesis §5.3); ``lift``: the sub-optimal expert's extra lift.
    """
    env = make(planar=planar, horizon=horizon, start_noise=start_noise, seed=seed)
    rng = np.random.default_rng(seed)

    def policy(td: TensorDictBase) -> TensorDictBase:
        if progress is not None and int(td["step_count"].reshape(-1)[0]) == 0:
            progress()
        o = td["observation"].numpy().astype(np.float64)
        if obs_noise > 0:
            o = o + rng.normal(0.0, obs_noise, size=o.shape)
        action = torch.as_tensor(expert_action(o, quality, lift=lift, planar=planar),
                                 dtype=torch.float32)
        action = add_action_noise(action, noise, rng)
        if planar:
            action[1] = 0.0
        return td.set("action", action)

    demos, rate = collect_demos(
        env, policy, num_episodes, max_steps=horizon, only_success=only_success
    )
    env.close()
    return (demos, rate) if return_success_rate else demos


__all__ = ["make", "expert_demos", "expert_action", "PegInsertionGymEnv", "GOAL", "HORIZON"]
