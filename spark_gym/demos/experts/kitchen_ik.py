"""Task-space tracking for the Franka Kitchen arm: an end-effector pose target -> the env's 9-D action.

``FrankaKitchen-v1`` (gymnasium-robotics 1.4.2) turns an action ``a`` in [-1, 1] into the position target
``observed_qpos + r * a * dt`` (``r`` = its ``act_rng``: R3M's 2 pi, the default ``velocity_range``, or
FrankaKitchen-v1's 2; ``dt`` = 0.08 s, 40 physics steps; the observation carries +-0.001 rad of noise),
clipped to its config's position bounds, for MuJoCo position servos (arm joints 1-4: kp 870, damping 100; 5-7:
kp 120, damping 10; fingers kp 500). Measured here, a naive "action = joint velocity" controller falls short:

- Servo lag and gravity. At zero action the hand sags 6.6 cm in 10 steps, and a raw action of 0.5 (nominally
  1 rad/s) moves joint 1 at 0.5 rad/s. Over one control step a servo moving at a steady ``qd`` lags its target
  by ``qd * (dt/2 + damping/kp)`` and needs ``qfrc_bias / kp`` more to carry gravity, so a joint velocity ``qd``
  is sent as ``u = qd * (dt/2 + damping/kp) + qfrc_bias/kp`` and ``a = u / (r dt)``, aimed from the true joint
  positions rather than the noisy reading the controller adds ``a`` to. The hand then holds still to 1 mm and a
  commanded 0.5 rad/s comes out at 0.49. The gains are read from the model, not hard-coded.
- Joint limits. The pose error becomes joint velocities by 6-D damped least squares (lambda 0.05) on the
  ``end_effector`` site's Jacobian, with a pull towards a rest posture in its null space. Joint 2 starts past its
  lower limit and joint 6's target is clipped at 0 (the config's bound, tighter than the model's), so joints
  pressed against a limit are dropped from the solve and the others take up the motion: without that the
  microwave pull stalls (0 of 3 episodes succeed; the other tasks are unaffected).
- Fingers are driven with a high gain, so "closed" is a saturated action that action noise cannot loosen.
"""

from __future__ import annotations

from typing import Any

import numpy as np

ARM_DOF = 7
FINGER_OPEN = 0.04  # m, each finger's travel
# 6-D damped least squares and its proportional gains and caps (a probe's values, kept after checking them here).
DAMPING = 0.05
POS_GAIN = 6.0  # 1/s
ROT_GAIN = 4.0  # 1/s
MAX_LINEAR = 0.5  # m/s
MAX_ANGULAR = 1.5  # rad/s
POSTURE_GAIN = 1.0  # 1/s: pull towards the rest posture in the Jacobian's null space
LIMIT_MARGIN = 0.02  # rad: a joint this close to a limit, moving towards it, is dropped from the solve
FINGER_GAIN = 10.0  # m of position-target offset per m of finger error (the controller clips it to the range)
SITE = "end_effector"


def rotation_error(current: np.ndarray, target: np.ndarray) -> np.ndarray:
    """The rotation vector (3,), rad, world frame, that turns the 3x3 rotation ``current`` into ``target``."""
    delta = target @ current.T
    angle = np.arccos(np.clip((np.trace(delta) - 1.0) / 2.0, -1.0, 1.0))
    axis = np.array([delta[2, 1] - delta[1, 2], delta[0, 2] - delta[2, 0], delta[1, 0] - delta[0, 1]])
    norm = np.linalg.norm(axis)
    if norm < 1e-9:
        if angle < 1e-6:
            return np.zeros(3)
        # A half turn: the axis is the eigenvector of the symmetric part with eigenvalue 1.
        values, vectors = np.linalg.eigh((delta + delta.T) / 2.0)
        return vectors[:, np.argmax(values)] * angle
    return axis / norm * angle


def rotation_about(axis: np.ndarray, angle: float) -> np.ndarray:
    """The 3x3 rotation of ``angle`` rad about the unit vector ``axis`` (Rodrigues)."""
    x, y, z = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * (k @ k)


def _cap(vector: np.ndarray, limit: float) -> np.ndarray:
    norm = float(np.linalg.norm(vector))
    return vector * (limit / norm) if norm > limit else vector


class ArmTracker:
    """Drives the Franka's end-effector site towards a pose by the env's joint-velocity actions.

    Args:
        robot_env: ``KitchenEnv.robot_env`` (gymnasium-robotics' ``FrankaRobot``): its ``model``, ``data``, ``dt``
            and ``robot_pos_bound`` are read.
        rest: the arm posture (7,), rad, that the redundant degree of freedom is pulled towards.

    Example:
        >>> tracker = ArmTracker(env.kitchen.robot_env, rest=env.kitchen.robot_env.data.qpos[:7])
        >>> position, rotation = tracker.pose()
        >>> action = tracker.action(position + [0.0, 0.05, 0.0], rotation, finger=0.04)  # 5 cm forward, open
    """

    def __init__(self, robot_env: Any, rest: np.ndarray) -> None:
        import mujoco

        self._mujoco = mujoco
        self.robot_env = robot_env
        self.model, self.data = robot_env.model, robot_env.data
        self.dt = float(robot_env.dt)
        self.site = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, SITE)
        if self.site < 0:
            raise RuntimeError(f"the Kitchen model has no site {SITE!r}: the expert needs gymnasium-robotics 1.4.2")
        dofs = self.model.jnt_dofadr[:ARM_DOF]
        kp = self.model.actuator_gainprm[:ARM_DOF, 0]
        self._kp = kp.copy()
        # Steady-state lag of a servo at unit velocity over one control step, s.
        self._lag = self.dt / 2.0 + self.model.dof_damping[dofs] / kp
        # The servo's reach is bounded by both the joint range and the controller's clip of its target.
        bound = np.asarray(robot_env.robot_pos_bound[:ARM_DOF])
        joint_range = self.model.jnt_range[:ARM_DOF]
        self.low = np.maximum(joint_range[:, 0], bound[:, 0])
        self.high = np.minimum(joint_range[:, 1], bound[:, 1])
        self.rest = np.clip(np.asarray(rest, dtype=np.float64)[:ARM_DOF], self.low + 0.1, self.high - 0.1)
        # The env's action scale, rad/s (m/s for a finger) per unit action: FrankaRobot.act_rng, which
        # KitchenPixelEnv sets from its velocity_range (R3M's 2 pi, the default, or FrankaKitchen-v1's 2).
        self._scale = np.asarray(robot_env.act_rng, dtype=np.float64)[:9].copy()
        self._jacp = np.zeros((3, self.model.nv))
        self._jacr = np.zeros((3, self.model.nv))

    def pose(self) -> tuple[np.ndarray, np.ndarray]:
        """The end-effector site's world position (3,), m, and rotation (3, 3), float64 copies."""
        return self.data.site_xpos[self.site].copy(), self.data.site_xmat[self.site].reshape(3, 3).copy()

    def twist(self, position: np.ndarray, rotation: np.ndarray | None, max_linear: float = MAX_LINEAR) -> np.ndarray:
        """The capped proportional twist (6,): linear m/s then angular rad/s, world frame, towards the pose.

        ``rotation=None`` leaves the orientation free (the angular rows are dropped from the solve).
        """
        current_pos, current_rot = self.pose()
        linear = _cap(POS_GAIN * (np.asarray(position, dtype=np.float64) - current_pos), max_linear)
        if rotation is None:
            return np.concatenate([linear, np.full(3, np.nan)])
        angular = _cap(ROT_GAIN * rotation_error(current_rot, np.asarray(rotation, dtype=np.float64)), MAX_ANGULAR)
        return np.concatenate([linear, angular])

    def joint_velocity(self, twist: np.ndarray) -> np.ndarray:
        """Damped-least-squares arm joint velocities (7,), rad/s, for ``twist`` (6,; NaN rows are unconstrained).

        Joints at a limit that the solution would push further are frozen and the solve repeated without them.
        """
        mujoco = self._mujoco
        mujoco.mj_jacSite(self.model, self.data, self._jacp, self._jacr, self.site)
        rows = ~np.isnan(twist)
        jac = np.vstack([self._jacp, self._jacr])[rows][:, :ARM_DOF]
        target = twist[rows]
        q = self.data.qpos[:ARM_DOF]
        free = np.ones(ARM_DOF, dtype=bool)
        qd = np.zeros(ARM_DOF)
        for _ in range(ARM_DOF):
            j = jac[:, free]
            pinv = j.T @ np.linalg.inv(j @ j.T + DAMPING**2 * np.eye(len(target)))
            posture = POSTURE_GAIN * (self.rest - q)[free]
            qd = np.zeros(ARM_DOF)
            qd[free] = pinv @ target + (np.eye(int(free.sum())) - pinv @ j) @ posture
            at_low = (q <= self.low + LIMIT_MARGIN) & (qd < 0)
            at_high = (q >= self.high - LIMIT_MARGIN) & (qd > 0)
            blocked = free & (at_low | at_high)
            if not blocked.any():
                break
            free &= ~blocked
        return qd

    def joint_action(self, qd: np.ndarray, finger: float) -> np.ndarray:
        """The env action, float32 (9,) in [-1, 1], for arm velocities ``qd`` (7,), rad/s, and a finger opening, m.

        ``finger`` is each finger's target position (0 closed, ``FINGER_OPEN`` open). The fingers are driven
        with a high gain, so closed means a saturated action: the controller's clip at the finger range then
        sets the grip force (kp * opening, ~10 N on a 4 cm bar), and action noise cannot loosen it.
        """
        dofs = self.model.jnt_dofadr[:ARM_DOF]
        # The controller adds the action to its last noisy joint reading; aim from the true joints instead.
        observed = np.asarray(getattr(self.robot_env, "_last_robot_qpos", self.data.qpos[:9]))[:9]
        true_q = self.data.qpos[:9]
        u = np.empty(9)
        u[:ARM_DOF] = qd * self._lag + self.data.qfrc_bias[dofs] / self._kp + (true_q[:ARM_DOF] - observed[:ARM_DOF])
        u[ARM_DOF:] = FINGER_GAIN * (float(np.clip(finger, 0.0, FINGER_OPEN)) - observed[ARM_DOF:])
        return np.clip(u / (self._scale * self.dt), -1.0, 1.0).astype(np.float32)

    def action(
        self, position: np.ndarray, rotation: np.ndarray | None, finger: float, max_linear: float = MAX_LINEAR
    ) -> np.ndarray:
        """The env action, float32 (9,), that moves the end effector towards ``position`` (3,), m, world frame,
        and ``rotation`` (3, 3; ``None``: free), with the fingers at ``finger`` m."""
        return self.joint_action(self.joint_velocity(self.twist(position, rotation, max_linear)), finger)
