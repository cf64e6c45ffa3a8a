"""Which Kitchen resets put the task out of the arm's reach: R3M's desk move against the Franka's joint limits.

R3M's reset moves the whole kitchen by ``U(-0.1, 0.1)^3`` m (``KitchenFrankaRandomDesk``; the default of the
registered envs). For each task and seeded reset this finds the closest the end-effector site can get to the point
the task's scripted expert must reach first (``CONTACT_LEG``: the knob's or a handle's grasp point, the start of the
light switch's or the slide door's push), over every arm configuration inside the joint limits and any hand
orientation: a bounded least-squares solve of the 7 joint angles from the reset pose and from ``starts`` - 1 random
ones (``scipy.optimize.least_squares``, MuJoCo forward kinematics: a local search, so a shortfall is the best its
starts found, an upper bound on the true one). A shortfall above 1 cm means the site cannot get to that one point;
the fingertip pads reach about 4.5 cm beyond the site, and a shortfall beyond that leaves the point out of their
reach too. It says where the script's grasp cannot work, not that the task is impossible: a policy may grip
the handle elsewhere or push the door from its edge (the left-door expert succeeds in some resets beyond the
fingertips). The same solve with the kitchen unmoved is the check that the search finds reachable points (0 cm).

Run: ``python benchmarks/kitchen_reach.py`` (``--help`` for options). Writes
``benchmarks/results/kitchen_reach.{json,md}``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import gymnasium as gym
import numpy as np
import tyro
from results_io import write_results
from rich.console import Console
from rich.table import Table

import spark_gym.envs  # noqa: F401  (registers the SparkGym/* ids; sets MUJOCO_GL before mujoco loads)
from spark_gym.demos.experts.kitchen import KitchenExpert, Scene
from spark_gym.envs import kitchen

RESULTS = Path(__file__).parent / "results"
# The script leg whose target the hand must reach before the task can start (KitchenExpert's SCRIPTS).
CONTACT_LEG = {"knob1-on": 1, "light-on": 1, "sdoor-open": 1, "ldoor-open": 2, "micro-open": 2}
CONTACT_POINT = {"knob1-on": "knob grasp", "light-on": "push start", "sdoor-open": "push start",
                 "ldoor-open": "handle grasp", "micro-open": "handle grasp"}  # fmt: skip
SHORT = 0.01  # m: a shortfall above this is out of reach
FINGERTIP_REACH = 0.045  # m: the finger pads span -1 to +4.5 cm from the site along the approach


@dataclass
class Args:
    tasks: list[str] = field(default_factory=lambda: list(kitchen.TASKS))
    """Kitchen tasks."""
    resets: int = 50
    """Seeded resets per task (seeds 0 .. resets - 1)."""
    desk_noise: float = kitchen.R3M_DESK_NOISE
    """Half-width of the kitchen's move, m (R3M's 0.1, the default); the unmoved kitchen is always measured too."""
    starts: int = 10
    """Starts of the joint-angle search per reset: the reset pose, then random configurations."""
    seed: int = 0
    """Seed of the random starts."""
    out: str = str(RESULTS / "kitchen_reach.json")
    """JSON output (the Markdown beside it)."""


def shortfall(scene: Scene, target: np.ndarray, starts: int, rng: np.random.Generator) -> float:
    """The smallest distance, m, from the end-effector site to ``target`` (3,) over the arm's joint ranges."""
    import mujoco
    from scipy.optimize import least_squares

    model, data = scene.model, scene.data
    scratch = mujoco.MjData(model)
    scratch.qpos[:] = data.qpos
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "end_effector")
    low, high = model.jnt_range[: kitchen.ARM_DOF, 0], model.jnt_range[: kitchen.ARM_DOF, 1]

    def offset(q: np.ndarray) -> np.ndarray:
        scratch.qpos[: kitchen.ARM_DOF] = q
        mujoco.mj_kinematics(model, scratch)
        return scratch.site_xpos[site] - target

    best = np.inf
    for k in range(starts):
        start = data.qpos[: kitchen.ARM_DOF] if k == 0 else rng.uniform(low, high)
        solution = least_squares(offset, np.clip(start, low + 1e-6, high - 1e-6), bounds=(low, high))
        best = min(best, float(np.linalg.norm(solution.fun)))
        if best < 1e-4:
            break
    return best


def measure(task: str, desk_noise: float, args: Args) -> dict:
    env = gym.make(f"SparkGym/Kitchen-{task}-v0", image_size=16, desk_noise=desk_noise)
    env.unwrapped.render_pixels = False
    expert = KitchenExpert(env.unwrapped)
    short = []
    try:
        for seed in range(args.resets):
            env.reset(seed=seed)
            expert.reset()
            target = expert.waypoints[CONTACT_LEG[task]].target(expert.scene)
            # One generator per reset, so each seed's row reproduces alone (--resets or --tasks changed).
            short.append(shortfall(expert.scene, target, args.starts, np.random.default_rng([args.seed, seed])))
    finally:
        env.close()
    short_arr = np.array(short)
    return {"task": task, "desk_noise": desk_noise, "contact": CONTACT_POINT[task], "resets": args.resets,
            "out_of_reach": int((short_arr > SHORT).sum()),
            "beyond_fingertips": int((short_arr > FINGERTIP_REACH).sum()),
            "worst_m": float(short_arr.max()), "seeds_out_of_reach": np.nonzero(short_arr > SHORT)[0].tolist(),
            "shortfall_m": short_arr.round(4).tolist()}  # fmt: skip


def main(args: Args) -> list[dict]:
    rows = []
    for task in args.tasks:
        for desk in (0.0, args.desk_noise):
            rows.append(measure(task, desk, args))
            print(f"{task} desk {desk}: {rows[-1]['out_of_reach']}/{args.resets} out of reach", flush=True)
    columns = ("task", "desk move, m", "point", "resets", "site short by > 1 cm",
               "> 4.5 cm (beyond the fingertips too)", "worst, cm", "seeds out of reach")  # fmt: skip
    title = "Kitchen: resets where the end-effector site cannot reach the task's first contact point"
    table = Table(title=title)
    for column in columns:
        table.add_column(column, justify="right")
    lines = [f"# {title}", "", "`python benchmarks/kitchen_reach.py`: the smallest end-effector-site distance to the "
             "point over all joint configurations inside the limits and any hand orientation (bounded least squares, "
             f"{args.starts} starts per reset); seeds are the registered envs' reset seeds.", "",
             "| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]  # fmt: skip
    for r in rows:
        cells = (r["task"], f"{r['desk_noise']:g}", r["contact"], str(r["resets"]), str(r["out_of_reach"]),
                 str(r["beyond_fingertips"]), f"{100 * r['worst_m']:.1f}",
                 ", ".join(map(str, r["seeds_out_of_reach"])) or "-")  # fmt: skip
        table.add_row(*cells)
        lines.append("| " + " | ".join(cells) + " |")
    Console().print(table)
    out = write_results("kitchen_reach", args, rows, args.out)
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print(f"wrote {out.with_suffix('.md')}")
    return rows


if __name__ == "__main__":
    main(tyro.cli(Args))
