"""Franka Kitchen (gymnasium-robotics 1.4.2, ``FrankaKitchen-v1``'s model) pixel tasks: ``SparkGym/Kitchen-<task>-v0``.

One task per episode, R3M's five: ``knob1-on``, ``light-on``, ``sdoor-open``, ``ldoor-open``, ``micro-open``.

- Success: our own per-joint predicate, ``|qpos[joint] - target| < TOLERANCE`` with R3M's targets (``TASK_SPECS``)
  and ``TOLERANCE = 0.3`` (gymnasium-robotics' ``BONUS_THRESH``; rad for the hinges, m for the slide door). R3M's
  targets sit at (or near) the joint limits, which a gripper pushing a handle does not reach exactly: a scripted
  expert's left door stalls at -1.035 rad, the arm's reach, so a tight tolerance would make ``ldoor-open``
  unsolvable. gymnasium-robotics' own subtasks are not used: they score other joints or other goals (its
  ``microwave`` completes at -0.75 rad, its ``hinge cabinet`` is the right door, its ``bottom burner`` knob 2).
- Reward: dense, ``-|qpos[joint] - target|`` (rad, or m for ``sdoor-open``): 0 at the target, never positive.
  Episodes never terminate on success; ``info["success"]`` (bool) says when the predicate holds.
- Reset: ``FrankaKitchen-v1`` always resets to one fixed state, so every reset adds uniform noise of
  +-``reset_noise`` rad (default ``RESET_NOISE`` = 0.05 rad, about 3 degrees) to the 7 arm joints, clipped to
  their limits (``reset_noise=0`` gives FrankaKitchen-v1's start). Everything random (that noise, and the seed
  of the simulator's observation noise, which its velocity controller integrates) is drawn from
  ``reset(seed=...)``, so a seed fixes the pixels and the trajectory.
- Observations: pixels and ``proprio`` = the 9 robot joint positions (7 arm hinges in rad, 2 finger slides in m),
  float32, read noise-free from the simulator. ``info["state"]`` holds the full simulator state, float64 (59,):
  ``qpos`` (30: robot 0-8, knobs and burners 9-16, light 17-18, slide door 19, hinge doors 20-21, microwave 22,
  kettle free joint 23-29) then ``qvel`` (29). ``info["goal_distance"]`` is ``|qpos[joint] - target|``.
- Actions: float32 (9,) in [-1, 1], gymnasium-robotics' normalised joint velocities (it doubles them: 1 means
  2 rad/s for an arm joint, 2 m/s for a finger, integrated into position targets); one control step = 40
  physics steps = 0.08 s.
- Cameras: ``left_cap`` (default; R3M's), ``right_cap`` and ``default``: MuJoCo's free camera placed like
  gymnasium-robotics' default Kitchen view (distance 2.2, azimuth 70, elevation -35). gymnasium-robotics' model
  puts the two cap cameras at z = 1.8 m, 0.2 m above the left counter, where their frames show counters, oven
  and kettle but not the arm; we move them (``CAP_CAMERA_POSITIONS``, orientation unchanged) to the poses they
  have in robohive's kitchen model, which R3M rendered: from there they see the arm, the knobs, the microwave
  and the cabinets. Moving a camera changes no dynamics.
- Episodes (``HORIZONS``, applied by registration's TimeLimit): R3M's 50-step episodes were run in mj_envs'
  kitchen, not this env; with this env's 0.08 s velocity steps the scripted expert (``KitchenExpert``, no noise)
  needs on average light 35, sdoor 43, knob1 65, micro 103 and ldoor 149 steps. Each horizon is at least twice
  that (rounded up to a multiple of 50) so a policy slower than the script, or starting from a perturbed arm,
  still has room to succeed (with the demos' action noise 0.1, micro-open takes 147 on average, 187 at most).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from gymnasium import spaces

from ..errors import require
from .base import PixelTaskEnv, unknown_name

TASKS = ("knob1-on", "light-on", "sdoor-open", "ldoor-open", "micro-open")
# (joint name in the model, R3M's target: rad, or m for the slide door)
TASK_SPECS: dict[str, tuple[str, float]] = {
    "knob1-on": ("knob_Joint_1", -1.57),
    "light-on": ("light_switch", -0.7),
    "sdoor-open": ("slide_cabinet", 0.44),
    "ldoor-open": ("left_hinge_cabinet", -1.25),
    "micro-open": ("microwave", -1.25),
}
HORIZONS: dict[str, int] = {"knob1-on": 200, "light-on": 100, "sdoor-open": 150, "ldoor-open": 400, "micro-open": 250}
TOLERANCE = 0.3
RESET_NOISE = 0.05
CAMERAS = ("left_cap", "right_cap", "default")
DEFAULT_CAMERA = "left_cap"
FREE_CAMERA = "default"
# Where R3M's cap cameras look from (the poses of the same cameras in robohive's kitchen model, which R3M
# rendered; right_cap mirrored in x). gymnasium-robotics' copy of the model places them at (-+1.2, -0.5, 1.8),
# 0.2 m above the left counter, from where the arm is out of view. Orientations are the model's own.
CAP_CAMERA_POSITIONS = {"left_cap": (-1.4, -0.75, 3.0), "right_cap": (1.4, -0.75, 3.0)}
PROPRIO_DIM = 9
ARM_DOF = 7

# gymnasium-robotics' FrankaKitchen subtask names, which people pass by habit, and what they mean here.
GYMNASIUM_ROBOTICS_SUBTASKS = {
    "microwave": "'microwave' -> 'micro-open' (same door; gymnasium-robotics completes it at -0.75 rad, "
    "ours at R3M's -1.25 rad)",
    "light switch": "'light switch' -> 'light-on'",
    "slide cabinet": "'slide cabinet' -> 'sdoor-open'",
    "hinge cabinet": "'hinge cabinet' checks the RIGHT hinge door, which has no spark-gym task; "
    "ours 'ldoor-open' is the LEFT door",
    "bottom burner": "'bottom burner' is knob 2, which has no spark-gym task; ours 'knob1-on' is knob 1 "
    "(bottom right), which has no gymnasium-robotics subtask",
    "top burner": "'top burner' is knob 4, which has no spark-gym task; the knob task is 'knob1-on' (knob 1)",
    "kettle": "'kettle' has no spark-gym task",
}


def _check_task(task: Any) -> str:
    if not isinstance(task, str):
        raise TypeError(f"task={task!r} must be a str, one of: {', '.join(TASKS)}")
    if task in TASKS:
        return task
    if task in GYMNASIUM_ROBOTICS_SUBTASKS:
        raise ValueError(
            f"task={task!r} is a gymnasium-robotics FrankaKitchen subtask, not a spark-gym Kitchen task: "
            f"{GYMNASIUM_ROBOTICS_SUBTASKS[task]}. Valid: {', '.join(TASKS)}"
        )
    # R3M's / mj_envs' ids, e.g. "kitchen_micro_open-v3".
    hint = task.removeprefix("kitchen_").removesuffix("-v3").removesuffix("-v2").replace("_", "-")
    if hint in TASKS:
        raise ValueError(f"task={task!r}: pass the spark-gym task name, task={hint!r}")
    raise unknown_name("Kitchen task", task, TASKS, "task")


class KitchenPixelEnv(PixelTaskEnv):
    """One R3M Franka Kitchen task observed from a camera.

    Args:
        task: one of ``TASKS``, e.g. ``"micro-open"``.
        image_size, camera, render_quality, render_mode: see :class:`PixelTaskEnv`; ``camera`` is one of
            ``CAMERAS`` (default ``"left_cap"``).
        reset_noise: half-width, rad, of the uniform noise added to each of the 7 arm joints at reset
            (>= 0; 0 gives FrankaKitchen-v1's fixed start).

    Attributes:
        joint_name: the model joint the task scores, e.g. ``"microwave"``.
        qpos_index: that joint's index in ``data.qpos``.
        target: R3M's target for it (rad, or m for ``sdoor-open``).

    Example:
        >>> env = gym.make("SparkGym/Kitchen-micro-open-v0")
        >>> obs, info = env.reset(seed=0)
        >>> obs["pixels"].shape, obs["proprio"].shape, info["success"]
        ((224, 224, 3), (9,), False)
    """

    suite = "Kitchen"

    def __init__(
        self,
        task: str,
        *,
        image_size: int = 224,
        camera: str | None = None,
        render_quality: str = "fast",
        render_mode: str | None = "rgb_array",
        reset_noise: float = RESET_NOISE,
    ) -> None:
        super().__init__(image_size=image_size, camera=camera, render_quality=render_quality, render_mode=render_mode)
        self.task = _check_task(task)
        if camera is not None and camera not in CAMERAS:
            raise unknown_name("Kitchen camera", str(camera), CAMERAS, "camera")
        if (
            isinstance(reset_noise, bool)
            or not isinstance(reset_noise, (int, float, np.integer, np.floating))
            or not math.isfinite(reset_noise)
            or reset_noise < 0
        ):
            raise ValueError(
                f"KitchenPixelEnv: reset_noise={reset_noise!r} must be a finite number >= 0 (rad of uniform noise "
                f"on each arm joint at reset, e.g. {RESET_NOISE}; 0 for FrankaKitchen-v1's fixed start)"
            )
        self.reset_noise = float(reset_noise)
        require("gymnasium_robotics", "kitchen")
        import mujoco
        from gymnasium_robotics.envs.franka_kitchen.franka_env import DEFAULT_CAMERA_CONFIG
        from gymnasium_robotics.envs.franka_kitchen.kitchen_env import KitchenEnv

        # No gymnasium-robotics subtasks and no termination: we score the task joint ourselves.
        self.kitchen = KitchenEnv(tasks_to_complete=[], terminate_on_tasks_completed=False)
        model = self.kitchen.robot_env.model
        self.joint_name, self.target = TASK_SPECS[self.task]
        joint_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, self.joint_name)
        if joint_id < 0:
            raise RuntimeError(
                f"the Kitchen model has no joint {self.joint_name!r}: spark-gym's Kitchen tasks need the "
                'FrankaKitchen-v1 model of gymnasium-robotics 1.4.2 (pip install "spark-gym[kitchen]")'
            )
        self.qpos_index = int(model.jnt_qposadr[joint_id])
        self._init_qpos = np.array(self.kitchen.robot_env.init_qpos, dtype=np.float64)
        # Noise stays within the joint limits, except that FrankaKitchen-v1's start already has joint 2 0.006 rad
        # past its limit: widen to the start so reset_noise=0 reproduces it exactly.
        arm_start, arm_range = self._init_qpos[:ARM_DOF], model.jnt_range[:ARM_DOF]
        self._arm_low = np.minimum(arm_range[:, 0], arm_start)
        self._arm_high = np.maximum(arm_range[:, 1], arm_start)
        self._seeded = False
        for name, position in CAP_CAMERA_POSITIONS.items():
            model.cam_pos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, name)] = position
        self._setup(
            cameras=list(CAMERAS),
            default_camera=DEFAULT_CAMERA,
            action_space=spaces.Box(-1.0, 1.0, (PROPRIO_DIM,), np.float32),
            proprio_dim=PROPRIO_DIM,
            # The model has no camera called "default": it is MuJoCo's free camera, placed like gymnasium-robotics'.
            views={FREE_CAMERA: dict(DEFAULT_CAMERA_CONFIG)},
        )

    @property
    def home_qpos(self) -> np.ndarray:
        """FrankaKitchen-v1's start configuration before reset noise, float64 (nq,) (a copy): arm, gripper, objects."""
        return self._init_qpos.copy()

    # -- scoring -------------------------------------------------------------------------------
    def goal_distance(self) -> float:
        """``|qpos[qpos_index] - target|`` now: rad, or m for ``sdoor-open``."""
        return abs(float(self.kitchen.robot_env.data.qpos[self.qpos_index]) - self.target)

    def is_success(self) -> bool:
        """Whether the task joint is within ``TOLERANCE`` of its target now."""
        return self.goal_distance() < TOLERANCE

    def _info(self) -> dict[str, Any]:
        data = self.kitchen.robot_env.data
        distance = self.goal_distance()
        return {
            "success": bool(distance < TOLERANCE),
            "goal_distance": distance,
            "state": np.concatenate([data.qpos, data.qvel]),
        }

    # -- simulator hooks -----------------------------------------------------------------------
    def _sim_model_data(self) -> tuple[Any, Any]:
        return self.kitchen.robot_env.model, self.kitchen.robot_env.data

    def _sim_proprio(self) -> np.ndarray:
        return self.kitchen.robot_env.data.qpos[:PROPRIO_DIM].astype(np.float32)

    def _sim_reset(self, seed: int | None, options: dict[str, Any] | None) -> dict[str, Any]:
        # The simulator's RNG drives its observation noise, which its velocity controller integrates; seed it
        # from ours so reset(seed=s) fixes the whole trajectory.
        kitchen_seed = None
        if seed is not None or not self._seeded:
            kitchen_seed = int(self.np_random.integers(2**31 - 1))
            self._seeded = True
        qpos = self._init_qpos.copy()
        noise = self.np_random.uniform(-self.reset_noise, self.reset_noise, size=ARM_DOF)
        qpos[:ARM_DOF] = np.clip(qpos[:ARM_DOF] + noise, self._arm_low, self._arm_high)
        # Set through init_qpos so the env's reset also refreshes the joint reading its controller starts from.
        self.kitchen.robot_env.init_qpos = qpos
        self.kitchen.reset(seed=kitchen_seed)
        return self._info()

    def _sim_step(self, action: np.ndarray) -> tuple[float, bool, bool, dict[str, Any]]:
        self.kitchen.step(action.astype(np.float64))
        info = self._info()
        return -info["goal_distance"], False, False, info

    def close(self) -> None:
        super().close()
        self.kitchen.close()
