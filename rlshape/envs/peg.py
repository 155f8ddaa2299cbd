"""Gym-PegInsertion and Gym-PegInsertion-2D (thesis Table 5.1) on the Fetch robot.

The model is gymnasium-robotics' Fetch robot with a peg and a hole added:
``assets/peg_fetch.xml`` is a template of Fetch's ``pick_and_place.xml`` scene
without the block (floor, the Fetch robot from gymnasium-robotics'
``robot.xml``/``shared.xml`` and meshes, the 0.5 × 0.7 m table with its top at
z = 0.4) plus a square hole (4 box walls, inner half-width 2.5 cm, 6 cm deep)
centred at :data:`HOLE_XY`. :func:`asset_path` fills in the absolute paths of
the installed Fetch assets and writes, once per process, the scene and a copy of
Fetch's ``robot.xml`` with ``assets/peg_fetch_peg.xml`` included inside
``robot0:gripper_link`` into a temporary directory: a rigid 3×3×15 cm peg held
between the fingers (which a position servo keeps closed on it), its tip 12 cm
below ``robot0:grip``. The peg's contacts are stiff (``priority`` 1, solref 4 ms)
so the walls and the table stop it rather than being squeezed into.

:class:`PegFetchEnv` subclasses gymnasium-robotics' ``MujocoFetchEnv``, driven as
the Fetch tasks are: ``mujoco_utils.mocap_set_action`` moves the ``robot0:mocap``
body (welded to the gripper link, fixed downward rotation) by
``0.05 m × clip(action[:3], -1, 1)`` from the gripper, then 20 MuJoCo substeps of
2 ms (``n_substeps``). ``action[3]`` (the gripper channel) is ignored, as in the
original PegInsertion; the mocap target is clipped to the workspace
(:data:`WORKSPACE_LOW`/:data:`WORKSPACE_HIGH`, for the grip site).

* observation (6-d): gripper (``robot0:grip``) position and linear velocity × dt
  (the Fetch convention, metres per step); :class:`PegInsertionGymEnv` is the flat
  view of the env's ``GoalEnv`` dict (``achieved_goal`` = peg tip, ``desired_goal``
  = :data:`GOAL`);
* success: ``‖peg_tip − goal‖ < 0.03`` with ``goal`` the bottom centre of the
  hole — the tip at least 3 cm inside the hole; reward ``is_success − 1``;
* start: the arm is moved (through the mocap) so the gripper is at :data:`START_3D`
  (peg tip 3 cm below the top of the walls, so the peg must be lifted over them);
  with ``start_noise`` > 0 every reset moves it to a uniform ±``start_noise``
  offset of that (15 settling steps) and zeroes the velocities;
* ``planar=True`` (``peg2d``): start at the hole's y, the y action zeroed and the
  mocap target held at that y, so all motion is in the x–z plane (the arm sways
  < 1 mm in y);
* horizon 40 (``StepCounter``); presets use γ = 0.975.

Scripted experts (:mod:`rlshape.envs.peg_expert`): ``optimal`` lifts just over the walls while moving straight to
above the hole, then inserts; ``suboptimal-lift`` exaggerates the lift (first
straight up by ``lift`` = 0.15 m ± 3 cm, drawn per episode, above the walls, then
across, then down; thesis Fig. 5.6 red arrows); ``suboptimal`` is that set plus
*push-away* demonstrations (Fig. 5.6 green arrows): a quarter of its episodes
follow the optimal path for 1–2 steps and then turn straight up into the
exaggerated lift. Only the pairs from the turn on are kept, so they sit where the
optimal trajectory passes and point away from it (the RL and IL objectives
clash there, §5.5). Every reset starts ±``start_noise`` (default 2 cm, uniform)
from the nominal start, so no two demo episodes are the same.
"""
from __future__ import annotations

import atexit
import os
import shutil
import tempfile
from importlib import resources
from pathlib import Path
from string import Template

import gymnasium as gym
import gymnasium_robotics
import mujoco
import numpy as np
import torch
from gymnasium_robotics.envs.fetch import MujocoFetchEnv

from rlshape.envs.gym_utils import vector_env, wrap_gym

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
LIFT_JITTER = 0.03  # the sub-optimal lift of each demo episode is lift ± this (uniform)
START_NOISE = 0.02  # default start offset: uniform ±2 cm per axis (±x, ±z on peg2d)
PUSH_AWAY_FRACTION = 0.25  # share of "suboptimal" episodes that are push-away demos
# Fetch's fixed end-effector rotation (gripper pointing down) and base placement
GRIPPER_ROTATION = (1.0, 0.0, 1.0, 0.0)
INITIAL_QPOS = {"robot0:slide0": 0.405, "robot0:slide1": 0.48, "robot0:slide2": 0.0}
# the fingers are held (position actuators) clamping the 3 cm peg: inner faces at ±1.5 cm
FINGER_HOLD = 0.0141
SETTLE_STEPS = 15  # env steps (x N_SUBSTEPS) to move the arm to a start pose

ASSETS = resources.files("rlshape.envs") / "assets"


def fetch_assets_dir() -> Path:
    """gymnasium-robotics' Fetch asset folder (``robot.xml``, ``shared.xml``)."""
    return Path(gymnasium_robotics.__file__).resolve().parent / "envs" / "assets" / "fetch"


_MODEL_DIR: str | None = None


def asset_path() -> str:
    """Path of the compiled-ready scene XML (written once per process).

    ``assets/peg_fetch.xml`` is a template: the absolute paths of the installed
    gymnasium-robotics Fetch assets (``shared.xml``, meshes, textures) are filled
    in, and a copy of Fetch's ``robot.xml`` with ``assets/peg_fetch_peg.xml``
    included inside ``robot0:gripper_link`` is written next to it.
    """
    global _MODEL_DIR
    if _MODEL_DIR is None or not os.path.exists(os.path.join(_MODEL_DIR, "peg_fetch.xml")):
        fetch_dir = fetch_assets_dir()
        assets_root = fetch_dir.parent
        tmp = tempfile.mkdtemp(prefix="rlshape_peg_")
        atexit.register(shutil.rmtree, tmp, True)
        peg_xml = os.path.join(tmp, "peg_fetch_peg.xml")
        with open(peg_xml, "w") as f:
            f.write((ASSETS / "peg_fetch_peg.xml").read_text())
        robot = (fetch_dir / "robot.xml").read_text()
        anchor = '<site name="robot0:grip"'
        if robot.count(anchor) != 1:
            raise RuntimeError(f"unexpected Fetch robot.xml at {fetch_dir}: no unique {anchor!r}")
        robot = robot.replace(anchor, f'<include file="{peg_xml}"></include>\n{anchor}')
        robot_xml = os.path.join(tmp, "robot_with_peg.xml")
        with open(robot_xml, "w") as f:
            f.write(robot)
        scene = Template((ASSETS / "peg_fetch.xml").read_text()).substitute(
            fetch_dir=str(fetch_dir),
            mesh_dir=str(assets_root / "stls" / "fetch"),
            texture_dir=str(assets_root / "textures"),
            robot_xml=robot_xml,
        )
        with open(os.path.join(tmp, "peg_fetch.xml"), "w") as f:
            f.write(scene)
        _MODEL_DIR = tmp
    return os.path.join(_MODEL_DIR, "peg_fetch.xml")


class PegFetchEnv(MujocoFetchEnv):
    """gymnasium-robotics' ``MujocoFetchEnv`` on the peg scene (a ``GoalEnv``).

    Same control as the Fetch tasks: ``_set_action`` builds Fetch's
    ``[0.05 × pos, fixed rotation, gripper]`` action and applies it with
    ``mujoco_utils.mocap_set_action`` (mocap ``robot0:mocap`` moved relative to
    ``robot0:gripper_link``), then ``n_substeps = 20`` MuJoCo steps of 2 ms.
    Differences: the gripper channel is ignored (the fingers hold the peg), the
    mocap target is clipped to the workspace (and kept at the start y when
    ``planar``), the observation is the 6-d gripper position and velocity,
    ``achieved_goal`` is the peg tip and ``desired_goal`` the fixed :data:`GOAL`.
    """

    metadata = {"render_modes": ["human", "rgb_array", "depth_array"], "render_fps": 25}

    def __init__(self, planar: bool = False, start_noise: float = START_NOISE, **kwargs) -> None:
        self.planar = planar
        self.start_noise = float(start_noise)
        self.start = np.asarray(START_2D if planar else START_3D, dtype=np.float64)
        self.goal_pos = np.asarray(GOAL, dtype=np.float64)
        super().__init__(
            model_path=asset_path(),
            n_substeps=N_SUBSTEPS,
            gripper_extra_height=0.0,
            block_gripper=False,
            has_object=False,
            target_in_the_air=False,
            target_offset=0.0,
            obj_range=0.0,
            target_range=0.0,
            distance_threshold=SUCCESS_THRESHOLD,
            initial_qpos=dict(INITIAL_QPOS),
            reward_type="sparse",
            **kwargs,
        )

    # -- ids (after the model is loaded) -------------------------------------------
    def _cache_ids(self) -> None:
        m = self.model
        self._grip = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "robot0:grip")
        self._tip = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "peg_tip")
        self._hand = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "robot0:gripper_link")
        self._fingers = [
            mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, f"robot0:{s}_gripper_finger_joint")
            for s in ("l", "r")
        ]
        self._low = np.asarray(WORKSPACE_LOW)
        self._high = np.asarray(WORKSPACE_HIGH)
        self._vel = np.zeros(6)

    def _move_gripper_to(self, target: np.ndarray, steps: int = SETTLE_STEPS) -> None:
        """Drive the grip site to ``target`` through the mocap weld (Fetch's ``_env_setup``)."""
        correction = np.zeros(3)  # integral term: cancels the weld's steady-state sag
        for i in range(steps):
            offset = self.data.xpos[self._hand] - self.data.site_xpos[self._grip]
            if i >= steps // 2:
                correction += target - self.data.site_xpos[self._grip]
            self.data.mocap_pos[0] = target + offset + correction
            self.data.mocap_quat[0] = GRIPPER_ROTATION
            mujoco.mj_step(self.model, self.data, nstep=self.n_substeps)

    def _hold_peg(self) -> None:
        self.data.ctrl[self._fingers] = FINGER_HOLD

    # -- RobotEnv hooks ------------------------------------------------------------
    def _env_setup(self, initial_qpos):
        self._cache_ids()
        for name, value in initial_qpos.items():
            self._utils.set_joint_qpos(self.model, self.data, name, value)
        for side in ("l", "r"):
            self._utils.set_joint_qpos(self.model, self.data, f"robot0:{side}_gripper_finger_joint",
                                       FINGER_HOLD)
        self._utils.reset_mocap_welds(self.model, self.data)
        self._hold_peg()
        mujoco.mj_forward(self.model, self.data)
        self._move_gripper_to(self.start, steps=3 * SETTLE_STEPS)
        self.data.qvel[:] = 0.0
        mujoco.mj_forward(self.model, self.data)
        self.initial_gripper_xpos = self.data.site_xpos[self._grip].copy()

    def _reset_sim(self):
        mujoco.mj_resetData(self.model, self.data)
        self.data.time = self.initial_time
        self.data.qpos[:] = self.initial_qpos
        self.data.qvel[:] = self.initial_qvel
        self._hold_peg()
        mujoco.mj_forward(self.model, self.data)
        self._utils.reset_mocap2body_xpos(self.model, self.data)
        if self.start_noise > 0:
            offset = self.np_random.uniform(-self.start_noise, self.start_noise, 3)
            if self.planar:
                offset[1] = 0.0
            self._move_gripper_to(self.start + offset)
            self.data.qvel[:] = 0.0
            self.data.time = self.initial_time
            mujoco.mj_forward(self.model, self.data)
            self._utils.reset_mocap2body_xpos(self.model, self.data)
        return True

    def _sample_goal(self):
        return self.goal_pos.copy()

    def _set_action(self, action):
        action = np.asarray(action, dtype=np.float64).copy()
        action[3] = 0.0  # the gripper channel is ignored: the fingers keep holding the peg
        if self.planar:
            action[1] = 0.0
        fetch_action = super(MujocoFetchEnv, self)._set_action(action)  # Fetch's 0.05 scaling
        self._hold_peg()
        self._utils.mocap_set_action(self.model, self.data, fetch_action)
        # clip the grip-site target to the workspace (and to the x–z plane when planar)
        offset = self.data.xpos[self._hand] - self.data.site_xpos[self._grip]
        target = np.clip(self.data.mocap_pos[0] - offset, self._low, self._high)
        if self.planar:
            target[1] = self.start[1]
        self.data.mocap_pos[0] = target + offset

    def _step_callback(self):
        pass

    def _get_obs(self):
        mujoco.mj_objectVelocity(self.model, self.data, mujoco.mjtObj.mjOBJ_SITE,
                                 self._grip, self._vel, 0)
        grip = self.data.site_xpos[self._grip].copy()
        obs = np.concatenate([grip, self._vel[3:] * self.dt])
        return {
            "observation": obs,
            "achieved_goal": self.data.site_xpos[self._tip].copy(),
            "desired_goal": self.goal_pos.copy(),
        }

    def is_success(self) -> bool:
        tip = self.data.site_xpos[self._tip]
        return bool(np.linalg.norm(tip - self.goal_pos) < SUCCESS_THRESHOLD)


class PegInsertionGymEnv(gym.ObservationWrapper):
    """Flat-observation view of :class:`PegFetchEnv`: the 6-d ``"observation"``
    (float32), reward ``is_success − 1``, info ``is_success``."""

    def __init__(self, planar: bool = False, start_noise: float = START_NOISE) -> None:
        super().__init__(PegFetchEnv(planar=planar, start_noise=start_noise))
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (6,), np.float32)

    def observation(self, observation):
        return np.asarray(observation["observation"], dtype=np.float32)

    def reset(self, *, seed: int | None = None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        info = dict(info, is_success=float(self.env.unwrapped.is_success()))
        return self.observation(obs), info

    # the simulator, for tests and inspection
    @property
    def model(self):
        return self.env.unwrapped.model

    @property
    def data(self):
        return self.env.unwrapped.data

    @property
    def goal(self) -> np.ndarray:
        return self.env.unwrapped.goal_pos

    @property
    def start(self) -> np.ndarray:
        return self.env.unwrapped.start

    @property
    def dt(self) -> float:
        return self.env.unwrapped.dt

    def is_success(self) -> bool:
        return self.env.unwrapped.is_success()


def make(
    *,
    planar: bool = False,
    horizon: int = HORIZON,
    start_noise: float = START_NOISE,
    seed: int | None = None,
    device: torch.device | str = "cpu",
    num_envs: int = 1,
):
    """PegInsertion (``planar=False``) or PegInsertion-2D (``planar=True``) as a TorchRL
    env; ``num_envs > 1``: that many copies stepped together, batch size
    ``[num_envs]`` (:func:`~rlshape.envs.gym_utils.vector_env`)."""
    gym_env = vector_env(lambda: PegInsertionGymEnv(planar=planar, start_noise=start_noise),
                         num_envs)
    return wrap_gym(gym_env, horizon=horizon, success_info_key="is_success",
                    device=device, seed=seed,
                    name="PegInsertion-2D" if planar else "PegInsertion")


__all__ = ["make", "START_NOISE", "PegInsertionGymEnv", "PegFetchEnv", "GOAL",
           "HORIZON"]
