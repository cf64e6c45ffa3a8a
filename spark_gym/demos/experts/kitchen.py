"""Scripted experts for R3M's five Franka Kitchen tasks (``SparkGym/Kitchen-<task>-v0``).

Each task is a short list of :class:`Waypoint` s: an end-effector position (computed each step from the live
simulator, relative to the task's site or to its door's hinge), an orientation, a finger opening, and when to
move on (reached within a tolerance, a predicate on the task joint, or a timeout). One tracking core,
:class:`~spark_gym.demos.experts.kitchen_ik.ArmTracker`, turns the current waypoint into the env's action.

- ``light-on``: push the switch lever's tip from 8 cm right of it to 10 cm left of where it is, fingers closed,
  holding the lever's height.
- ``sdoor-open``: from left of the slide door's handle, push right, the target 15 cm ahead of the handle, the hand's
  orientation left free throughout.
- ``knob1-on``: grasp the knob bar with the hand pitched 0.8 rad down (more in a lowered kitchen), roll 2.5 rad
  about world +y.
- ``micro-open``, ``ldoor-open``: grasp the handle, pull the door part way round its hinge, let go, go round
  its free edge (the microwave's after backing off the handle, the left door's straight from it) and drag it open
  from the inside. A handle slipping out of the fingers (MuJoCo's soft contacts creep under load) is grasped
  again, or let go if the door is already open enough.

With ``DEMO_NOISE`` = 0.1 (the Gaussian action noise for demonstrations, in rad/s terms the same under either
velocity range) and the registered envs' R3M protocol (success: every scored object within 0.15 of its range of its
goal on more than 5 steps; joint reset noise; desk move; 2 pi rad/s range), seeds 0-49, mean (max) steps to
success (the 6th solved step): light 41 (53), sdoor 39 (47), knob1 72 (176), ldoor 113 (216), micro 133 (231)
(horizons 100, 150, 200, 400, 250); success: knob1, light, sdoor 50, ldoor 46, micro 45, the misses mostly
kitchens moved out of the arm's reach (``benchmarks/results/kitchen_reach.md``). Unmoved (``desk_noise=0``),
seeds 0-9 all succeed: light 40, sdoor 39, knob1 59, ldoor 106, micro 112 steps. R3M's 50 steps fit sdoor in
every moved kitchen (50 of 50) and light in 49 of 50; the knob turn and the door scripts need more: the hand's
trip to the knob or handle alone takes 20-35 steps, the knob turns at about 0.6 rad/s (joint 5 saturated; the
fastest roll the servos allow from this grasp still needs 22-39 steps to success, and flatter grips that roll
faster are out of reach: ``docs/protocols.md``), and a door needs its grasp, pull, trip round the edge and sweep.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ...envs.base import PixelTaskEnv
from .base import Expert
from .kitchen_ik import FINGER_OPEN, MAX_LINEAR, ArmTracker, rotation_about

DEMO_NOISE = 0.1  # action-noise std for demonstrations: 0.2 halved micro-open's and light-on's success
# The hand pointing forward (+y, towards the cabinets), fingers opening along world x: columns are the
# end-effector site's axes in world coordinates (its z axis is the approach direction).
FORWARD = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
# FORWARD pitched to point straight down (a quarter turn about x): in a door's frame, fingers down, opening
# along the door.
DOWN = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
CLOSED = 0.0
SLIPPED = 0.035  # m: the handle has slid this far out from its grasp point, out of the finger pads
FINGERTIP = 0.035  # m from the end-effector site along the approach to the middle of the fingertip pads
PULL_SPEED = 0.2
# m/s: the cap on legs through free space. The arm's servos (0.87 rad/s on joints 1-4) hold the hand to about
# 0.3-0.45 m/s whatever is asked, so a higher cap only stops the tracker slowing the hand before they do.
APPROACH_SPEED = 1.0
# Steps with the fingers closing before a grasped knob is turned (they close in about 2 steps at full action).
GRIP_STEPS = 3
# rad about world x: the hand points down into the knob (at -1.0 its palm brushes knob 3 above), the more so the
# further R3M's desk move has lowered the kitchen or moved it left: pitch = KNOB_PITCH + KNOB_PITCH_PER_M . (dx, dz)
# of the move. At a fixed -0.8, joint 6 reached its limit mid-turn in 2 of 20 lowered kitchens; at -0.9 the palm
# turned knob 3 in 2 of 50 kitchens moved right (seeds 0-49: 48/50 fixed at -0.9, 50/50 with the rule).
KNOB_PITCH = -0.8
KNOB_PITCH_PER_M = (0.3, 1.0)  # rad per m of the kitchen's move right (x) and up (z)
KNOB_GRIP_DEPTH = 0.031  # m: the end-effector site stops this far short of the knob site along the approach
# m: the end-effector site stops this far short of a door handle's axis, so the bar sits near the base of the
# finger pads (they span -1 to +4.5 cm from the site along the approach): under load the soft contacts let it
# creep towards the tips, and the deeper it starts the further the door opens before it slips out.
HANDLE_GRIP_DEPTH = 0.003
# rad about world +y (the knob opens to 1.57): the target runs ahead of the knob so the hand turns at its joints' top
# speed until the knob is solved, rather than slowing as it nears the goal.
KNOB_ROLL = 2.5
# The light push's height error is amplified this much more than the tracker's own gain (see height_first).
LIGHT_HEIGHT_GAIN = 3.0


class Scene:
    """What a waypoint may read: live site positions, the task joint, door geometry (world frame, m, rad)."""

    def __init__(self, env: PixelTaskEnv) -> None:
        import mujoco

        self.env = env
        self.model, self.data = env.kitchen.robot_env.model, env.kitchen.robot_env.data
        self.qpos_index = env.qpos_index
        self.joint_id = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, env.joint_name)
        self._start: dict[str, np.ndarray] = {}

    def reset(self) -> None:
        """Forget where the sites started; they are recorded again when first read this episode."""
        self._start = {}

    @property
    def desk_offset(self) -> np.ndarray:
        """How far this episode's reset moved the whole kitchen (R3M's desk move), m, world frame (3,)."""
        return np.asarray(self.env.desk_offset, dtype=np.float64)

    def site(self, name: str, live: bool = True) -> np.ndarray:
        """A site's world position, m: now (``live``) or where it was first read this episode (before the hand
        moves the kitchen's objects, which always start in the same place)."""
        if live:
            return self.data.site(name).xpos.copy()
        if name not in self._start:
            self._start[name] = self.data.site(name).xpos.copy()
        return self._start[name].copy()

    def hand(self) -> np.ndarray:
        """The end-effector site's world position, m."""
        return self.data.site("end_effector").xpos.copy()

    @property
    def angle(self) -> float:
        """The task joint's position (rad, or m for the slide door)."""
        return float(self.data.qpos[self.qpos_index])

    def door_frame(self, angle: float | None = None) -> np.ndarray:
        """The task door's frame, a world rotation (3, 3), with the door at ``angle`` rad (default: now)."""
        turn = 0.0 if angle is None else angle - self.angle
        body = self.model.jnt_bodyid[self.joint_id]
        return rotation_about(self.data.xaxis[self.joint_id], turn) @ self.data.xmat[body].reshape(3, 3)

    def door_point(self, local: np.ndarray, angle: float | None = None) -> np.ndarray:
        """A point fixed to the task door, world frame, m: ``local`` (3,) in the door's frame (x from the hinge
        along the door, -y out of its front face, z up), with the door at ``angle`` rad (default: now)."""
        body = self.model.jnt_bodyid[self.joint_id]
        point = self.data.xpos[body] + self.data.xmat[body].reshape(3, 3) @ np.asarray(local)
        hinge = self.data.xanchor[self.joint_id]
        turn = 0.0 if angle is None else angle - self.angle
        return hinge + rotation_about(self.data.xaxis[self.joint_id], turn) @ (point - hinge)


Target = Callable[[Scene], np.ndarray]


@dataclass(frozen=True)
class Waypoint:
    """One leg of a task script.

    Attributes:
        target: the end-effector position (3,), m, world frame, recomputed from the scene each step.
        rotation: the end-effector orientation (3, 3), or a function of the scene giving it, or ``None`` to
            leave it free.
        finger: each finger's target opening, m (0 closed, 0.04 open).
        tolerance: the leg ends when the end effector is this close to ``target``, m.
        until: if set, the leg ends when this holds instead (``tolerance`` is then ignored).
        timeout: the leg ends after this many steps regardless (a fallback against stalls).
        speed: the end effector's speed cap on this leg, m/s.
        frozen: evaluate ``target`` and ``rotation`` once, when the leg starts (a door-relative point that must
            not move when the hand bumps the door).
        retry: if set, when this holds the script starts again from its first leg (a grip that slipped).
    """

    target: Target
    rotation: np.ndarray | Callable[[Scene], np.ndarray] | None = field(default_factory=FORWARD.copy)
    finger: float = FINGER_OPEN
    tolerance: float = 0.02
    until: Callable[[Scene], bool] | None = None
    timeout: int = 40
    speed: float = MAX_LINEAR
    frozen: bool = False
    retry: Callable[[Scene], bool] | None = None


def at(site: str, dx: float = 0.0, dy: float = 0.0, dz: float = 0.0, live: bool = False) -> Target:
    """A target ``(dx, dy, dz)`` m from a site (world axes: +x right, +y into the kitchen, +z up), where the site
    started (default) or where it is now (``live``: the target moves with the handle)."""
    offset = np.array([dx, dy, dz])
    return lambda scene: scene.site(site, live) + offset


def height_first(target: Target, gain: float) -> Target:
    """``target`` with its height error to the hand amplified ``1 + gain`` times, so the tracker corrects the height
    first: its capped twist otherwise gives the height a small share of a long horizontal move."""

    def amplified(scene: Scene) -> np.ndarray:
        point = target(scene)
        point[2] += gain * (point[2] - scene.hand()[2])
        return point

    return amplified


def _light() -> tuple[list[Waypoint], int]:
    # The switch lever turns about a vertical axis; pushing its tip from the right to the left turns it on. The
    # first two points are passed through (loose tolerances, so the hand does not slow to a stop at each); the
    # push aims 10 cm left of the tip where it is now, so the hand keeps on it as it swings (aimed at where it
    # started, the hand slides off it in 2 of 10 resets with R3M's desk move). The first leg leaves the hand's
    # orientation free (held, the arm's reconfiguring slowed the trip in kitchens moved right: with the height hold,
    # 4 of seeds 0-49 over R3M's 50 steps, 1 free). The push holds the lever's height: the hand drifted 2-4 cm
    # under or over the lever while pushing and slid off it in 5 of 50 resets, each costing a second try of ~30
    # steps (R3M resets, seeds 0-49: 43 inside 50 steps before either change, 46 with the height hold alone, 49
    # with both; seeds 50-149, 99).
    return [
        Waypoint(at("light_site", 0.08, -0.14), rotation=None, finger=CLOSED, tolerance=0.03),
        Waypoint(at("light_site", 0.08, -0.04), finger=CLOSED, tolerance=0.02),
        Waypoint(
            height_first(at("light_site", -0.10, -0.04, live=True), LIGHT_HEIGHT_GAIN),
            finger=CLOSED,
            speed=0.4,
            timeout=20,
        ),
    ], 0


def _slide_door() -> tuple[list[Waypoint], int]:
    # Put the hand left of the vertical handle and push right, the target always 15 cm ahead of the handle. Every
    # leg leaves the hand's orientation free. Held on the way, turning the hand to FORWARD swings joints 1 and 3
    # through 2 rad at their servos' top speed and the hand crawls at 0.2-0.3 m/s (R3M resets, seeds 0-49: 42 of
    # 50 solved inside R3M's 50 steps, mean 44, max 83; free: 50 of 50, mean 39, max 47). Held on the push, the
    # wrist fights the handle's reaction and the push crawls at 0.15 m/s (door solved at step ~62 against ~36).
    return [
        Waypoint(at("slide_site", -0.08, -0.08), rotation=None, tolerance=0.05, speed=APPROACH_SPEED),
        Waypoint(at("slide_site", -0.07, 0.0), rotation=None, tolerance=0.05),
        Waypoint(
            at("slide_site", 0.15, 0.0, live=True), rotation=None, until=lambda s: s.angle > 0.38, timeout=60, speed=1.0
        ),
    ], 0


def _knob() -> tuple[list[Waypoint], int]:
    # Grasp the vertical knob bar between the fingers (they open along x), the hand pitched down so the wrist
    # (joint 6) stays clear of its limits through the turn, then roll the hand about the knob's axis (world +y);
    # over-rotate, since the grip slips a little.
    def pitched(scene: Scene) -> np.ndarray:
        move = scene.desk_offset
        pitch = KNOB_PITCH + KNOB_PITCH_PER_M[0] * move[0] + KNOB_PITCH_PER_M[1] * move[2]
        return rotation_about(np.array([1.0, 0.0, 0.0]), pitch) @ FORWARD

    def out(depth: float) -> Target:
        # On the approach line through the knob, ``depth`` m short of it.
        return lambda scene: scene.site("knob1_site", live=False) - depth * pitched(scene)[:, 2]

    grip = out(KNOB_GRIP_DEPTH)

    def turned(scene: Scene) -> np.ndarray:
        return rotation_about(np.array([0.0, 1.0, 0.0]), KNOB_ROLL) @ pitched(scene)

    # The fingers close from 1.5 cm short of the grasp (they open 8 cm apart and centre the bar; the last
    # centimetre to 0.8 cm took 6-9 steps), after a start 10 cm out along the approach (12 cm cost 2 more steps;
    # a start passed at 4 cm lets a finger land on the bar in a reset with R3M's desk move).
    return [
        Waypoint(out(0.10), rotation=pitched, tolerance=0.02, speed=APPROACH_SPEED),
        Waypoint(grip, rotation=pitched, tolerance=0.015),
        Waypoint(grip, rotation=pitched, finger=CLOSED, until=lambda s: False, timeout=GRIP_STEPS),
        Waypoint(grip, rotation=turned, finger=CLOSED, until=lambda s: s.angle < -1.45, timeout=50),
    ], 0


@dataclass(frozen=True)
class Door:
    """A hinged door's script, in the door body's frame (m, rad; see :meth:`Scene.door_point`)."""

    handle: tuple[float, float, float]  # where to grasp, on the vertical handle bar's axis
    edge: float  # x of the free edge
    pull_to: float  # pull by the handle until the door is this far open, then let go
    open_enough: float  # if the handle slips, the door is open enough to get round its edge from here
    sweep_to: float  # push from inside until the door is this far open
    grip: np.ndarray  # the hand's orientation grasping the handle, in the closed door's frame
    grip_turns: bool  # while pulling, the grip turns with the door (else it keeps its world orientation)
    sweep: np.ndarray  # the hand's orientation passing the free edge and sweeping, in the closed door's frame
    sweep_turns: bool  # the sweeping hand turns with the door
    # Fingertip waypoints (dx from the free edge, y) at height ``sweep_z``: round the edge to the door's inner
    # side, ending inside the edge (dx < 0), and the inner-side point that the sweep drags round ahead of the door.
    around: tuple[tuple[float, float], ...]
    drag: tuple[float, float]
    sweep_z: float
    pull_lead: float = -0.15  # rad: the pulling target runs this far ahead of the door
    depth: float = HANDLE_GRIP_DEPTH  # the end-effector site stops this far short of the handle's axis
    grip_tolerance: float = 0.008  # m: close the fingers once this near the grasp point
    back_off: float = 0.12  # m: after letting go, back out along the grip's approach first (0: straight round)


MICRO_GRIP_PITCH = -0.3  # rad about world x: the hand grasping the microwave handle points this far down
YAWED = rotation_about(np.array([0.0, 0.0, 1.0]), 0.6) @ FORWARD  # pointing forward-left
DOORS = {
    "micro-open": Door(
        # 8 cm above the middle of the bar (a capsule 26 cm long): with R3M's desk move a lowered, further kitchen
        # puts the middle out of the arm's reach where the upper part is not (out of reach in 3 of 50 resets, not
        # 8; seeds 0-49, going round 9 cm wide: 43 solved against 41).
        handle=(0.475, -0.108, 0.08),
        edge=0.518,
        pull_to=-0.35,
        open_enough=-0.25,
        sweep_to=-1.4,
        # Pitched down: with R3M's desk move the handle can sit 10 cm lower and further out, where the level grip
        # drives joints 2 and 7 into their limits short of it (grasping the bar's middle, seeds 0-19: 12 solved
        # against 8, of the 13 in reach; the unmoved kitchen 10 of 10 either way).
        grip=rotation_about(np.array([1.0, 0.0, 0.0]), MICRO_GRIP_PITCH) @ FORWARD,
        grip_turns=True,
        sweep=DOWN,
        sweep_turns=True,
        # Wide of the edge (12 cm out at the middle point): 6 cm wide, the fingers and link 7 touched the door on
        # the way round and shut it, let go at ~0.3 rad (seeds 0-49, grasping the bar's middle: 38 solved 6 cm wide,
        # 41 at 9 cm; with the higher grasp 43 at 9 cm, 45 as here).
        around=((0.09, -0.10), (0.12, 0.0), (0.09, 0.06), (-0.03, 0.05)),
        drag=(-0.05, 0.04),
        # Fingertips 3.5 cm below the door's top (at 0.185): the palm passes above it.
        sweep_z=0.15,
        grip_tolerance=0.02,
    ),
    "ldoor-open": Door(
        handle=(0.302, -0.128, -0.08),
        edge=0.377,
        # Let go at 0.35 rad: the hand gets round the edge from there, and pulling further is the slowest part.
        pull_to=-0.35,
        open_enough=-0.30,
        sweep_to=-1.4,
        # Pitched up and yawed left: the handle is at the edge of the arm's reach.
        grip=rotation_about(np.array([0.0, 0.0, 1.0]), 0.6) @ rotation_about(np.array([1.0, 0.0, 0.0]), 0.3) @ FORWARD,
        grip_turns=False,
        # Fingers forward-left, the hand's wide axis vertical, so it slips between the door's edge and the right
        # door.
        sweep=YAWED @ rotation_about(np.array([0.0, 0.0, 1.0]), np.pi / 2),
        sweep_turns=False,
        # From the handle itself (no back-off), the first point only needs to clear the edge.
        around=((0.06, -0.06), (0.06, 0.05), (-0.03, 0.05)),
        drag=(-0.05, 0.03),
        sweep_z=-0.15,
        depth=0.03,
        grip_tolerance=0.015,
        # Straight round the edge from the handle: the yawed grip is already clear of the door's front.
        back_off=0.0,
    ),
}


def _door(door: Door) -> tuple[list[Waypoint], int]:
    # Grasp the handle, pull it round the hinge part way (the arm cannot follow the handle all the way), let go,
    # go round the free edge (not through the door, which would shut it) and sweep it open from inside.
    handle = np.array(door.handle)

    def turning(local: np.ndarray, turns: bool, lead: float = 0.0) -> Callable[[Scene], np.ndarray]:
        if turns:
            return lambda scene: scene.door_frame(scene.angle + lead) @ local
        return lambda scene: scene.door_frame(0.0) @ local

    def grip(back: float = 0.0, lead: float = 0.0, toward_robot: float = 0.0) -> Target:
        # On the grip's approach line through the handle, ``back`` m further out than the grasp (and
        # ``toward_robot`` m further in -y).
        rotation = turning(door.grip, door.grip_turns, lead)
        offset = np.array([0.0, -toward_robot, 0.0])
        return lambda s: s.door_point(handle, s.angle + lead) - (door.depth + back) * rotation(s)[:, 2] + offset

    def slipped(scene: Scene) -> bool:
        return float(np.linalg.norm(scene.door_point(handle) - scene.hand())) > door.depth + SLIPPED

    sweep_rotation = turning(door.sweep, door.sweep_turns)

    def tip(point: tuple[float, float], lead: float = 0.0) -> Target:
        local = np.array([door.edge + point[0], point[1], door.sweep_z])
        return lambda s: s.door_point(local, s.angle + lead) - FINGERTIP * sweep_rotation(s)[:, 2]

    grasp = [
        # In front of the handle first (passed within 5 cm), so the hand does not sweep across the neighbouring
        # handles.
        Waypoint(
            grip(0.10, toward_robot=0.12),
            rotation=turning(door.grip, door.grip_turns),
            tolerance=0.05,
            speed=APPROACH_SPEED,
        ),
        Waypoint(grip(0.10), rotation=turning(door.grip, door.grip_turns), tolerance=0.01),
        # Near the edge of the arm's reach the last centimetre can take 40 steps: after 12 the open fingers
        # (8 cm apart) are round the bar anyway.
        Waypoint(grip(), rotation=turning(door.grip, door.grip_turns), tolerance=door.grip_tolerance, timeout=12),
        Waypoint(
            grip(),
            rotation=turning(door.grip, door.grip_turns),
            finger=CLOSED,
            until=lambda s: False,
            timeout=GRIP_STEPS,
        ),
        # Pull; if the handle slips out of the fingers, let go where it is if the door is open enough to get
        # round its edge, else grasp again.
        Waypoint(
            grip(lead=door.pull_lead),
            rotation=turning(door.grip, door.grip_turns, door.pull_lead),
            finger=CLOSED,
            until=lambda s: s.angle < door.pull_to or (slipped(s) and s.angle < door.open_enough),
            timeout=120,
            speed=PULL_SPEED,
            retry=lambda s: slipped(s) and s.angle >= door.open_enough,
        ),
        # Let go (the fingers open in about 2 steps).
        Waypoint(grip(), rotation=turning(door.grip, door.grip_turns), until=lambda s: False, timeout=2),
    ]
    back = []
    if door.back_off > 0:
        back = [Waypoint(grip(door.back_off), rotation=turning(door.grip, door.grip_turns), frozen=True)]
    sweep = [
        # Round the free edge, clear of it (its points passed within 4 cm), then drag the door open from inside,
        # the target leading it.
        *(
            Waypoint(tip(point), rotation=sweep_rotation, finger=CLOSED, tolerance=0.04, frozen=True)
            for point in door.around
        ),
        Waypoint(
            tip(door.drag, lead=-0.5),
            rotation=sweep_rotation,
            finger=CLOSED,
            until=lambda s: s.angle < door.sweep_to,
            timeout=80,
            speed=0.5,
        ),
    ]
    # A sweep that ends with the door not open enough starts again from going round the edge.
    return grasp + back + sweep, len(grasp)


SCRIPTS: dict[str, Callable[[], tuple[list[Waypoint], int]]] = {
    "knob1-on": _knob,
    "micro-open": lambda: _door(DOORS["micro-open"]),
    "ldoor-open": lambda: _door(DOORS["ldoor-open"]),
    "light-on": _light,
    "sdoor-open": _slide_door,
}


class KitchenExpert(Expert):
    """A waypoint script per Kitchen task, tracked in task space from the simulator state (never pixels).

    Args:
        env: the unwrapped ``SparkGym/Kitchen-<task>-v0`` env (a ``KitchenPixelEnv``).
        noise: action-noise std (see :class:`~spark_gym.demos.experts.base.Expert`) in FrankaKitchen-v1's
            action units (1 = 2 rad/s of an arm joint), whatever the env's ``velocity_range``: the expert adds
            ``noise x noise_scale`` action units, ``noise_scale = 2 / velocity_range`` (0.1 -> 0.032 under the
            default 2 pi), the same rad/s of jitter under either range.
            ``DEMO_NOISE`` (0.1) is the level demonstrations use and the one the success rates above were
            measured at.
        seed: seed of the noise generator.

    Raises:
        TypeError: ``env`` is not an unwrapped Kitchen env.
        ValueError: ``noise`` is negative or not finite.

    Example:
        >>> env = gym.make("SparkGym/Kitchen-light-on-v0", image_size=64)
        >>> expert = KitchenExpert(env.unwrapped, noise=DEMO_NOISE, seed=0)
        >>> obs, info = env.reset(seed=0)
        >>> expert.reset()
        >>> obs, reward, terminated, truncated, info = env.step(expert.act())
    """

    def __init__(self, env: PixelTaskEnv, *, noise: float = 0.0, seed: int | None = None) -> None:
        super().__init__(env, noise=noise, seed=seed)
        from ...envs.kitchen import FRANKA_KITCHEN_VELOCITY_RANGE, KitchenPixelEnv

        if not isinstance(env, KitchenPixelEnv):
            raise TypeError(
                f"KitchenExpert: env is a {type(env).__name__}; pass an unwrapped Kitchen env, "
                "gym.make('SparkGym/Kitchen-<task>-v0').unwrapped"
            )
        if env.task not in SCRIPTS:
            raise ValueError(f"KitchenExpert: no script for task {env.task!r}; scripted: {', '.join(SCRIPTS)}")
        # Noise is in FrankaKitchen-v1's action units (1 = 2 rad/s): under another velocity_range the same rad/s of
        # jitter is fewer action units, so demos shake the hand alike under either (at R3M's 2 pi, 0.1 unscaled is
        # 3.1x the hand motion and the door scripts fail).
        self.noise_scale = FRANKA_KITCHEN_VELOCITY_RANGE / env.velocity_range
        self.scene = Scene(env)
        # The posture the arm's redundancy returns to: FrankaKitchen-v1's start, before the env's reset noise.
        self.tracker = ArmTracker(env.kitchen.robot_env, rest=env.home_qpos[:7])
        self.waypoints, self.retry_from = SCRIPTS[env.task]()
        self.reset()

    def reset(self) -> None:
        """Start the task's script from its first leg; call right after ``env.reset``."""
        self.scene.reset()
        self._start_leg(0)

    def _start_leg(self, index: int) -> None:
        self.index = index
        self.steps_on_leg = 0
        leg = self.waypoints[index]
        self._frozen: tuple[np.ndarray, np.ndarray | None] | None = None
        if leg.frozen:
            self._frozen = (leg.target(self.scene), self._rotation(leg))

    def _rotation(self, leg: Waypoint) -> np.ndarray | None:
        if self._frozen is not None:
            return self._frozen[1]
        return leg.rotation(self.scene) if callable(leg.rotation) else leg.rotation

    def _target(self, leg: Waypoint) -> np.ndarray:
        return self._frozen[0] if self._frozen is not None else leg.target(self.scene)

    def _leg_done(self, leg: Waypoint) -> bool:
        if self.steps_on_leg >= leg.timeout:
            return True
        if leg.until is not None:
            return bool(leg.until(self.scene))
        position, _ = self.tracker.pose()
        return float(np.linalg.norm(self._target(leg) - position)) < leg.tolerance

    def expert_action(self) -> np.ndarray:
        leg = self.waypoints[self.index]
        if leg.retry is not None and leg.retry(self.scene):
            self._start_leg(0)
            leg = self.waypoints[0]
        elif self._leg_done(leg):
            if self.index < len(self.waypoints) - 1:
                self._start_leg(self.index + 1)
            else:
                # Done: hold the last leg while the task holds, or start again from the retry leg.
                self._start_leg(self.index if self.env.is_solved() else self.retry_from)
            leg = self.waypoints[self.index]
        self.steps_on_leg += 1
        return self.tracker.action(self._target(leg), self._rotation(leg), leg.finger, leg.speed)
