"""Franka Kitchen (gymnasium-robotics 1.4.2, ``FrankaKitchen-v1``'s model) pixel tasks: ``SparkGym/Kitchen-<task>-v0``.

One task per episode, R3M's five: ``knob1-on``, ``light-on``, ``sdoor-open``, ``ldoor-open``, ``micro-open``, with
R3M's evaluation protocol (robohive ``v0.0.5``, the release R3M's evaluation pins; files under
``mj_envs/envs/relay_kitchen/``):

- Success, R3M's: a state is *solved* when every object joint R3M scores (``R3M_OBJECT_JOINTS``: the 4 knobs, the
  light switch, the slide door, both hinge doors, the microwave, and the kettle) is within ``SOLVED_FRACTION``
  (0.15) of its joint range of its goal (``kitchen_multitask_v2.py``, line 167): the task joint's goal is R3M's
  target (``TASK_SPECS``), every other object's is where it started, so knocking another door or the kettle open
  fails the task. An episode succeeds once it was solved on more than ``SUCCESS_STEPS`` (5) steps
  (``env_base.evaluate_success``). ``info["solved"]`` is the predicate now, ``info["solved_steps"]`` the count so
  far and ``info["success"]`` (bool) is ``solved_steps > 5``, so "success at any step" is R3M's rule. Tolerances
  per task joint: knob 0.236 rad, light 0.105 rad, slide door 0.066 m, left door 0.236 rad, microwave 0.314 rad.
  The kettle is one free joint here and six (3 slides of range 3 m, 3 hinges of range 2 x 3.14 rad) in robohive's
  model: its position must stay within 0.45 m per axis and its orientation within 0.942 rad (rotation angle) of
  its start.
- Reset, R3M's ``KitchenFrankaRandomDesk`` (lines 323-335): the 9 robot joints start at ``qpos + joint_noise x (U -
  0.5) x joint range`` (``joint_noise`` = 0.05: +-2.5% of each range, not clipped, as R3M), and with
  ``desk_noise=R3M_DESK_NOISE`` (0.1) the whole kitchen (the ``desk`` body: counters, oven, cabinets, microwave; not
  the arm, not the kettle) is moved by ``U(-desk_noise, desk_noise)^3`` m, drawn again while the start state has
  more than ``DESK_MAX_CONTACTS`` (4) contacts, as R3M does; both are the defaults. Moved left, away and down, part
  of the kitchen is out of the arm's reach: no joint configuration inside the limits brings the end-effector site to
  the scripted expert's grasp point on the microwave handle in 3 of 50 resets (by 1.8-4.1 cm) or on the left door's
  handle in 15 of 50 (by 1.2-10.5 cm; the fingertips reach 4.5 cm beyond the site, so the door expert still grasps
  most of them); a policy that grips elsewhere or pushes a door by its edge is not bound by this
  (``benchmarks/results/kitchen_reach.md``). R3M draws the desk from
  numpy's global generator; here every draw comes from ``reset(seed=...)`` (with the seed of the simulator's
  observation noise, which its velocity controller integrates), so a seed fixes the pixels and the trajectory. The
  start pose is FrankaKitchen-v1's (R3M's is robohive's keyframe 1: the same posture within 0.12 rad).
- Reward: dense, ``-|qpos[joint] - target|`` (rad, or m for ``sdoor-open``): 0 at the target, never positive.
  Episodes never terminate on success.
- Observations: pixels and ``proprio`` = the 9 robot joint positions (7 arm hinges in rad, 2 finger slides in m),
  float32, read noise-free from the simulator. ``info["state"]`` holds the full simulator state, float64 (59,):
  ``qpos`` (30: robot 0-8, knobs and burners 9-16, light 17-18, slide door 19, hinge doors 20-21, microwave 22,
  kettle free joint 23-29) then ``qvel`` (29). ``info["goal_distance"]`` is ``|qpos[joint] - target|``.
- Actions: float32 (9,) in [-1, 1], normalised joint velocity commands: gymnasium-robotics' ``FrankaRobot.step``
  clips them, scales them by ``act_rng`` (``velocity_range``: R3M's, 1 commands 2 pi rad/s of an arm joint, 2 pi m/s
  of a finger) and sends the position servos the target ``observed qpos + act_rng x action x dt`` (the observation
  carries +-0.001 rad of noise), clipped to its config's position bounds; one control step = 40 physics steps of 2
  ms = 0.08 s, as in robohive (frame skip 40, MuJoCo's default 2 ms step). R3M's range (robohive v0.0.5
  ``franka_kitchen.config``, ``vel_range``, the same for all 9 actuators; robohive's ``process_actuator`` adds it,
  times dt, to the simulator's joint position) is ``R3M_VELOCITY_RANGE`` = 2 pi, the default here;
  FrankaKitchen-v1's own 2 is ``velocity_range=FRANKA_KITCHEN_VELOCITY_RANGE``. What a joint does is the servo's,
  and the servos are robohive's franka_sim ones in both (kp 870, force 87 N m, damping 100 on joints 1-4; kp 120, 12
  N m, damping 10 on 5-7): below the force limit a joint commanded at v moves at about 0.52 v (joints 1-4; the servo
  lags a target re-aimed from the joint each step), so 2 pi moves it pi times as far per step for the same action
  (tested), but a full action is capped by force / damping at 0.87 rad/s (1.2 on joints 5-7) under either range: no
  joint reaches 2 rad/s, let alone 2 pi. The scripted experts read ``act_rng`` and need the same steps under either
  range (they are not at the force limit); their demo noise is in rad/s (FrankaKitchen-v1's action units, rescaled
  to the env's range), since the same 0.1 action units under 2 pi shake the hand 3.1x more.
- Cameras (``CAMERAS``): ``left_cap2`` (default) and ``right_cap2``, R3M's two views (``PROTOCOL_CAMERAS``),
  added to the model as robohive v0.0.5 defines them (``franka_kitchen.xml``, lines 57-58: tracking cameras aimed
  at the body ``knob 1`` from (-1.4, -1.0, 1.8) and at the ``microwave`` from (1.3, -0.7, 3.4)); they follow the
  moved kitchen. ``left_cap`` / ``right_cap``: the model's fixed cameras moved (``CAP_CAMERA_POSITIONS``,
  orientation unchanged) to robohive HEAD's ``left_cam`` pose (gymnasium-robotics places them 0.2 m above the
  left counter, where the arm is out of view); not R3M's views. ``default``: MuJoCo's free camera placed like
  gymnasium-robotics' default Kitchen view (distance 2.2, azimuth 70, elevation -35). Cameras change no dynamics.
- Episodes (``HORIZONS``, applied by registration's TimeLimit): R3M's ids run 50 steps (4 s). The scripted expert
  (``KitchenExpert``, demo noise 0.1, R3M's rule and resets, seeds 0-49) needs on average light 41, sdoor 39, knob1
  72, ldoor 113 and micro 133 steps to success (at most 53, 47, 176, 216, 231; unmoved kitchen: 40, 39, 59, 106,
  112), so 50 steps fit sdoor-open in every reset (50 of 50), light-on in 49 of 50 and no other task. The arm
  is not what is slower: robohive v0.0.5's Franka has the same servos, joints, timestep and frame skip (``franka_sim``
  ``actuator0.xml``, ``assets.xml``; only joint 6's control range differs, outside its joint range), so R3M's arm
  is capped at the same 0.87 / 1.2 rad/s. The scripts' paths are: the knob turn saturates joint 5, and the door
  scripts grasp, pull part way, let go and sweep from inside. The horizons (100, 150, 200, 250, 400) leave a policy
  slower than the script, or starting from a perturbed arm, room to succeed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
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
# R3M's scored object joints (kitchen_multitask_v2.py, OBJ_JNT_NAMES) by their names in this model; the kettle's six
# robohive joints are this model's one free joint, KETTLE_JOINT.
R3M_OBJECT_JOINTS: dict[str, str] = {
    "knob1_joint": "knob_Joint_1",
    "knob2_joint": "knob_Joint_2",
    "knob3_joint": "knob_Joint_3",
    "knob4_joint": "knob_Joint_4",
    "lightswitch_joint": "light_switch",
    "slidedoor_joint": "slide_cabinet",
    "leftdoorhinge": "left_hinge_cabinet",
    "rightdoorhinge": "right_hinge_cabinet",
    "microjoint": "microwave",
}
KETTLE_JOINT = "kettle"
SOLVED_FRACTION = 0.15  # of each joint's range: R3M's "solved"
SUCCESS_STEPS = 5  # an episode succeeds when solved on more than this many steps (R3M's successful_steps)
# robohive's kettle joints: slides of range 3 m (Tx -1.25..1.75, Ty -1.5..1.5, Tz -0.1..2.9), hinges of 2 x 3.14 rad.
KETTLE_TOLERANCE = (SOLVED_FRACTION * 3.0, SOLVED_FRACTION * 6.28)  # (m per axis, rad)
JOINT_NOISE = 0.05  # R3M: qpos += JOINT_NOISE * (U - 0.5) * range, on the 9 robot joints
R3M_DESK_NOISE = 0.1  # m: R3M moves the kitchen by U(-0.1, 0.1)^3 at every reset
DESK_NOISE = R3M_DESK_NOISE
DESK_MAX_CONTACTS = 4  # R3M draws the desk offset again while the start state has more contacts
DESK_BODY = "desk"
PROTOCOL_CAMERAS = ("left_cap2", "right_cap2")
CAMERAS = (*PROTOCOL_CAMERAS, "left_cap", "right_cap", "default")
DEFAULT_CAMERA = "left_cap2"
FREE_CAMERA = "default"
# R3M's views (robohive v0.0.5 franka_kitchen.xml, lines 57-58): tracking cameras, (target body, world position).
CAP2_CAMERAS: dict[str, tuple[str, tuple[float, float, float]]] = {
    "left_cap2": ("knob 1", (-1.4, -1.0, 1.8)),
    "right_cap2": ("microwave", (1.3, -0.7, 3.4)),
}
# robohive HEAD's left_cam pose for the model's fixed cap cameras (right_cap mirrored in x). gymnasium-robotics'
# copy of the model places them at (-+1.2, -0.5, 1.8), 0.2 m above the left counter, from where the arm is out of
# view. Orientations are the model's own.
CAP_CAMERA_POSITIONS = {"left_cap": (-1.4, -0.75, 3.0), "right_cap": (1.4, -0.75, 3.0)}
PROPRIO_DIM = 9
ARM_DOF = 7
# rad/s (m/s for a finger) that an action of 1 commands: R3M's is robohive v0.0.5's franka_kitchen.config vel_range
# (4 pi / 2, all 9 actuators), the default; FrankaKitchen-v1's own is 2.
R3M_VELOCITY_RANGE = 2 * math.pi
FRANKA_KITCHEN_VELOCITY_RANGE = 2.0
VELOCITY_RANGE = R3M_VELOCITY_RANGE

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


def _check_fraction(name: str, value: Any, default: float, meaning: str) -> float:
    bad = isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating))
    if bad or not math.isfinite(value) or value < 0:
        raise ValueError(
            f"KitchenPixelEnv: {name}={value!r} must be a finite number >= 0 ({meaning}, e.g. {default}; 0 for "
            "FrankaKitchen-v1's fixed start)"
        )
    return float(value)


def _compile_with_cameras(path: str) -> tuple[Any, Any]:
    """FrankaKitchen-v1's model with R3M's two cameras added and the cap cameras moved: (MjModel, MjData)."""
    import mujoco

    spec = mujoco.MjSpec.from_file(path)
    for name, position in CAP_CAMERA_POSITIONS.items():
        spec.camera(name).pos = position
    for name, (target, position) in CAP2_CAMERAS.items():
        spec.worldbody.add_camera(
            name=name, mode=mujoco.mjtCamLight.mjCAMLIGHT_TARGETBODY, targetbody=target, pos=list(position)
        )
    model = spec.compile()
    return model, mujoco.MjData(model)


class KitchenPixelEnv(PixelTaskEnv):
    """One R3M Franka Kitchen task observed from a camera, with R3M's success rule and resets.

    Args:
        task: one of ``TASKS``, e.g. ``"micro-open"``.
        image_size, camera, cameras, render_quality, render_mode: see :class:`PixelTaskEnv`; cameras are
            ``CAMERAS`` (default ``"left_cap2"``; R3M's two views: ``cameras=["left_cap2", "right_cap2"]``).
        joint_noise: R3M's reset noise, a fraction of each robot joint's range: each of the 9 robot joints
            starts ``joint_noise x (U - 0.5) x range`` from FrankaKitchen-v1's start (>= 0; default 0.05).
        desk_noise: half-width, m, of the uniform offset of the whole kitchen at reset (>= 0; default
            ``R3M_DESK_NOISE`` = 0.1, R3M's; see the module notes). Both 0 give FrankaKitchen-v1's fixed start.
        velocity_range: rad/s (m/s for a finger) that an action of 1 commands (> 0; default
            ``R3M_VELOCITY_RANGE`` = 2 pi, R3M's; FrankaKitchen-v1's is ``FRANKA_KITCHEN_VELOCITY_RANGE`` = 2, see
            the module notes).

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
        cameras: Sequence[str] | None = None,
        render_quality: str = "fast",
        render_mode: str | None = "rgb_array",
        joint_noise: float = JOINT_NOISE,
        desk_noise: float = DESK_NOISE,
        velocity_range: float = VELOCITY_RANGE,
    ) -> None:
        super().__init__(image_size=image_size, camera=camera, cameras=cameras, render_quality=render_quality,
                         render_mode=render_mode)  # fmt: skip
        self.task = _check_task(task)
        if camera is not None and camera not in CAMERAS:
            raise unknown_name("Kitchen camera", str(camera), CAMERAS, "camera")
        self.joint_noise = _check_fraction(
            "joint_noise", joint_noise, JOINT_NOISE, "R3M's reset noise as a fraction of each robot joint's range"
        )
        self.desk_noise = _check_fraction(
            "desk_noise", desk_noise, R3M_DESK_NOISE, "m of uniform offset of the kitchen"
        )
        bad = isinstance(velocity_range, bool) or not isinstance(velocity_range, (int, float, np.integer, np.floating))
        if bad or not math.isfinite(velocity_range) or velocity_range <= 0:
            raise ValueError(
                f"KitchenPixelEnv: velocity_range={velocity_range!r} must be a finite number > 0 (rad/s that an "
                "action of 1 commands, e.g. R3M_VELOCITY_RANGE = 2 pi, R3M's, or "
                f"{FRANKA_KITCHEN_VELOCITY_RANGE}, FrankaKitchen-v1's)"
            )
        self.velocity_range = float(velocity_range)
        require("gymnasium_robotics", "kitchen")
        import mujoco
        from gymnasium_robotics.envs.franka_kitchen.franka_env import DEFAULT_CAMERA_CONFIG
        from gymnasium_robotics.envs.franka_kitchen.kitchen_env import KitchenEnv
        from gymnasium_robotics.utils.mujoco_utils import MujocoModelNames

        # No gymnasium-robotics subtasks and no termination: we score the task joint ourselves.
        self.kitchen = KitchenEnv(tasks_to_complete=[], terminate_on_tasks_completed=False)
        robot = self.kitchen.robot_env
        # The same model compiled again with the cameras added (cameras change no dynamics), swapped in everywhere
        # gymnasium-robotics keeps it. FrankaRobot's init_qvel was a view of the old data's qvel, which its reset
        # zeroes first: zeros are what it always held.
        model, data = _compile_with_cameras(robot.fullpath)
        robot.model, robot.data = model, data
        self.kitchen.model, self.kitchen.data = model, data
        robot.mujoco_renderer.model, robot.mujoco_renderer.data = model, data
        robot.model_names = MujocoModelNames(model)
        robot.init_qvel = np.zeros(model.nv)
        # FrankaRobot.step sends the servos the position target observed_qpos + act_rng * action * dt.
        robot.act_rng = np.full(PROPRIO_DIM, self.velocity_range)
        self.joint_name, self.target = TASK_SPECS[self.task]
        joint_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, self.joint_name)
        if joint_id < 0:
            raise RuntimeError(
                f"the Kitchen model has no joint {self.joint_name!r}: spark-gym's Kitchen tasks need the "
                'FrankaKitchen-v1 model of gymnasium-robotics 1.4.2 (pip install "spark-gym[kitchen]")'
            )
        self.qpos_index = int(model.jnt_qposadr[joint_id])
        self._init_qpos = np.array(robot.init_qpos, dtype=np.float64)
        self._robot_range = np.diff(model.jnt_range[:PROPRIO_DIM], axis=1)[:, 0]
        objects = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n) for n in R3M_OBJECT_JOINTS.values()]
        self._object_qpos = model.jnt_qposadr[objects].copy()
        self._object_tolerance = SOLVED_FRACTION * np.diff(model.jnt_range[objects], axis=1)[:, 0]
        self._kettle_qpos = int(model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, KETTLE_JOINT)])
        self._desk = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, DESK_BODY)
        self._desk_home = model.body_pos[self._desk].copy()
        self._start_qpos = self._init_qpos.copy()
        self._solved_steps = 0
        self._seeded = False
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

    @property
    def desk_offset(self) -> np.ndarray:
        """How far this episode's reset moved the kitchen from its place, m, float64 (3,)."""
        model, _ = self._sim_model_data()
        return model.body_pos[self._desk] - self._desk_home

    # -- scoring -------------------------------------------------------------------------------
    def goal_distance(self) -> float:
        """``|qpos[qpos_index] - target|`` now: rad, or m for ``sdoor-open``."""
        return abs(float(self.kitchen.robot_env.data.qpos[self.qpos_index]) - self.target)

    def object_errors(self) -> dict[str, float]:
        """Each scored object's distance from its goal now, as a fraction of R3M's tolerance (< 1: in place).

        Keys: R3M's joint names, then ``kettle_position`` (largest axis) and ``kettle_rotation`` (angle).
        """
        import mujoco

        qpos = self.kitchen.robot_env.data.qpos
        goal = self._start_qpos[self._object_qpos].copy()
        goal[list(R3M_OBJECT_JOINTS.values()).index(self.joint_name)] = self.target
        errors = np.abs(qpos[self._object_qpos] - goal) / self._object_tolerance
        out = dict(zip(R3M_OBJECT_JOINTS, errors.tolist(), strict=True))
        k = self._kettle_qpos
        out["kettle_position"] = float(np.max(np.abs(qpos[k : k + 3] - self._start_qpos[k : k + 3])))
        out["kettle_position"] /= KETTLE_TOLERANCE[0]
        turn = np.zeros(3)
        mujoco.mju_subQuat(turn, qpos[k + 3 : k + 7], self._start_qpos[k + 3 : k + 7])
        out["kettle_rotation"] = float(np.linalg.norm(turn)) / KETTLE_TOLERANCE[1]
        return out

    def is_solved(self) -> bool:
        """R3M's ``solved`` now: every scored object within 0.15 of its range of its goal."""
        return all(error < 1.0 for error in self.object_errors().values())

    def is_success(self) -> bool:
        """R3M's episode success so far: solved on more than ``SUCCESS_STEPS`` steps of this episode."""
        return self._solved_steps > SUCCESS_STEPS

    def _info(self, solved: bool) -> dict[str, Any]:
        data = self.kitchen.robot_env.data
        return {
            "success": self.is_success(),
            "solved": solved,
            "solved_steps": self._solved_steps,
            "goal_distance": self.goal_distance(),
            "state": np.concatenate([data.qpos, data.qvel]),
        }

    # -- simulator hooks -----------------------------------------------------------------------
    def _sim_model_data(self) -> tuple[Any, Any]:
        return self.kitchen.robot_env.model, self.kitchen.robot_env.data

    def _sim_proprio(self) -> np.ndarray:
        return self.kitchen.robot_env.data.qpos[:PROPRIO_DIM].astype(np.float32)

    def _place_desk(self, qpos: np.ndarray) -> None:
        """Move the kitchen by a fresh U(-desk_noise, desk_noise)^3 offset until ``qpos`` has few contacts."""
        import mujoco

        model, data = self._sim_model_data()
        if self.desk_noise == 0:
            model.body_pos[self._desk] = self._desk_home
            return
        for _ in range(1000):
            offset = self.np_random.uniform(-self.desk_noise, self.desk_noise, size=3)
            model.body_pos[self._desk] = self._desk_home + offset
            data.qpos[:] = qpos
            mujoco.mj_forward(model, data)
            if data.ncon <= DESK_MAX_CONTACTS:
                return
        raise RuntimeError(
            f"KitchenPixelEnv: no kitchen offset within +-{self.desk_noise} m left the start state with at most "
            f"{DESK_MAX_CONTACTS} contacts in 1000 draws; use a smaller desk_noise (R3M's is {R3M_DESK_NOISE})"
        )

    def _sim_reset(self, seed: int | None, options: dict[str, Any] | None) -> dict[str, Any]:
        # The simulator's RNG drives its observation noise, which its velocity controller integrates; seed it
        # from ours so reset(seed=s) fixes the whole trajectory.
        kitchen_seed = None
        if seed is not None or not self._seeded:
            kitchen_seed = int(self.np_random.integers(2**31 - 1))
            self._seeded = True
        qpos = self._init_qpos.copy()
        qpos[:PROPRIO_DIM] += self.joint_noise * (self.np_random.uniform(size=PROPRIO_DIM) - 0.5) * self._robot_range
        self._place_desk(qpos)
        # Set through init_qpos so the env's reset also refreshes the joint reading its controller starts from.
        self.kitchen.robot_env.init_qpos = qpos
        self.kitchen.reset(seed=kitchen_seed)
        self._start_qpos = self.kitchen.robot_env.data.qpos.copy()
        self._solved_steps = 0
        return self._info(self.is_solved())

    def _sim_step(self, action: np.ndarray) -> tuple[float, bool, bool, dict[str, Any]]:
        self.kitchen.step(action.astype(np.float64))
        solved = self.is_solved()
        self._solved_steps += int(solved)
        info = self._info(solved)
        return -info["goal_distance"], False, False, info

    def close(self) -> None:
        super().close()
        self.kitchen.close()
