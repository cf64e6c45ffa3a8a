"""How good each expert is, and how long its demos take to generate on this CPU.

Per task: the expert's success rate over ``episodes`` seeded episodes (success at the final step, the
CortexBench criterion; Meta-World's 5 paper tasks and Kitchen's 5 tasks, 50 episodes each by default) or,
for DMC, its normalised score (return / 1000) over ``dmc_episodes`` episodes; then the wall time of
``spark-gym demos collect`` (states only, ``workers`` processes) for ``timing_demos`` demos, extrapolated
to the protocol's 25 (Meta-World, Kitchen) or 100 (DMC) demos where fewer were timed (the output says
which): each further demo costs the success-rate run's wall time per episode (same workers, start-up
amortised) divided by the success rate. Experts that are missing (not written yet, no DMC weights) are
skipped with a note. DMC rows also say what training the expert cost (from its weights' ``.json``).
Results: ``benchmarks/results/experts.json`` and ``experts.md``; rows of envs this run does not measure are
kept from the existing JSON (``--no-keep-others`` drops them), so ``--suites dmc`` updates only DMC.

Run: ``python benchmarks/experts.py`` (``--help`` for options), e.g. ``--suites metaworld``.
"""

from __future__ import annotations

import json
import os
import statistics
import tempfile
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import gymnasium as gym
import numpy as np
import tyro
from results_io import write_results
from rich.console import Console
from rich.table import Table

import spark_gym.envs  # noqa: F401  (registers the SparkGym/* ids; sets MUJOCO_GL before mujoco loads)
from spark_gym.demos.collect import _init_worker, _run_attempt, collect_demos
from spark_gym.demos.experts import make_expert
from spark_gym.demos.parallel import check_workers, ordered_map
from spark_gym.demos.render import make_render_env, render_episode
from spark_gym.demos.storage import load_demos, read_meta
from spark_gym.envs import dmc, kitchen
from spark_gym.envs import metaworld as mw

RESULTS = Path(__file__).parent / "results"
TARGETS = {"metaworld": 25, "kitchen": 25, "dmc": 100}  # demos per task in the BC protocols
# The issue's aims for the DMC experts' mean normalised score.
DMC_AIMS = {"walker-stand": 0.9, "walker-walk": 0.9, "reacher-easy": 0.9, "finger-spin": 0.8, "cheetah-run": 0.6}


@dataclass
class Args:
    suites: list[str] = field(default_factory=lambda: ["metaworld", "kitchen", "dmc"])
    """Suites to measure: metaworld, kitchen, dmc."""
    metaworld_tasks: list[str] = field(default_factory=lambda: list(mw.PAPER_TASKS))
    """Meta-World tasks (default: the paper's 5)."""
    kitchen_tasks: list[str] = field(default_factory=lambda: list(kitchen.TASKS))
    """Kitchen tasks (default: all 5)."""
    dmc_tasks: list[str] = field(default_factory=lambda: [f"{d}-{t}" for d, t in dmc.PAPER_TASKS])
    """DMC tasks as domain-task (default: the paper's 5)."""
    episodes: int = 50
    """Seeded episodes per Meta-World / Kitchen task for the success rate."""
    dmc_episodes: int = 10
    """Episodes per DMC task for the normalised score."""
    seed: int = 0
    """Episode i resets with seed + i."""
    noise: float = 0.0
    """The experts' action noise (std, the experts' action units; Kitchen: FrankaKitchen-v1's, 1 = 2 rad/s; demos
    use 0.1)."""
    timing_demos: int = 5
    """Demos actually collected per task to time generation (extrapolated to 25 / 100 when fewer)."""
    render_size: int | None = 224
    """Also time re-rendering one stored episode at this size (the file's camera), extrapolated to the
    target demos over the workers; None skips it."""
    workers: int | None = None
    """Worker processes for both measurements (default: one per core)."""
    out: str = str(RESULTS / "experts.json")
    """JSON output path; the Markdown table goes beside it (.md)."""
    keep_others: bool = True
    """Keep the rows (and skip notes) of envs this run does not measure from the existing ``out`` file."""


def env_ids(args: Args) -> list[tuple[str, str]]:
    ids = []
    for suite in args.suites:
        if suite == "metaworld":
            ids += [("metaworld", f"SparkGym/Metaworld-{task}-v0") for task in args.metaworld_tasks]
        elif suite == "kitchen":
            ids += [("kitchen", f"SparkGym/Kitchen-{task}-v0") for task in args.kitchen_tasks]
        elif suite == "dmc":
            ids += [("dmc", f"SparkGym/DMC-{name.replace('_', '-')}-v0") for name in args.dmc_tasks]
        else:
            raise ValueError(f"suites: {suite!r} is not one of metaworld, kitchen, dmc")
    return ids


def expert_or_note(env_id: str, noise: float) -> str | None:
    """None if the env's expert can be built here, else why not."""
    try:
        env = gym.make(env_id, image_size=16)
    except Exception as exc:
        return f"env not available: {exc}"
    try:
        make_expert(env.unwrapped, noise=noise)
    except Exception as exc:  # a missing module, missing weights, a task without an expert
        return f"no expert: {type(exc).__name__}: {exc}"
    finally:
        env.close()
    return None


def measure(suite: str, env_id: str, args: Args, workers: int) -> dict:
    n = args.dmc_episodes if suite == "dmc" else args.episodes
    kwargs = {"image_size": 16, "render_quality": "fast"}
    start = time.perf_counter()
    episodes = list(
        ordered_map(
            _run_attempt,
            range(args.seed, args.seed + n),
            workers=min(workers, n),
            initializer=_init_worker,
            initargs=(env_id, kwargs, args.noise, False),
        )
    )
    rate_s = time.perf_counter() - start
    row: dict = {"suite": suite, "env_id": env_id, "episodes": n, "noise": args.noise, "workers": workers}
    row["steps_per_episode"] = statistics.mean(e.length for e in episodes)
    row["rate_wall_s"] = rate_s
    row["date"] = time.strftime("%Y-%m-%d %H:%M")
    if suite == "dmc":
        scores = [float(e.score) for e in episodes]
        row.update(score_mean=statistics.mean(scores), score_std=statistics.pstdev(scores), scores=scores)
        row["training"] = dmc_training(env_id)
    else:
        wins = sum(bool(e.success) for e in episodes)
        row.update(successes=wins, success_rate=wins / n)
        if wins == 0:
            row["note"] = "expert never succeeded: generation not timed"
            return row
    target = TARGETS[suite]
    timed = min(args.timing_demos, target)
    with tempfile.TemporaryDirectory() as folder:
        start = time.perf_counter()
        path = collect_demos(env_id, episodes=timed, out=folder, seed=args.seed, noise=args.noise, workers=workers)
        collect_s = time.perf_counter() - start
        if args.render_size:
            row.update(render_timing(path, args.render_size, target, workers))
    # Each demo past the timed ones costs the steady-state wall time per episode of the rate run (same workers,
    # start-up amortised over its episodes) divided by the success rate.
    per_demo_s = rate_s / n / row.get("success_rate", 1.0)
    row.update(
        timed_demos=timed,
        timed_collect_s=collect_s,
        target_demos=target,
        marginal_demo_s=per_demo_s,
        collect_s_for_target=collect_s + (target - timed) * per_demo_s,
        extrapolated=timed < target,
    )
    return row


def dmc_training(env_id: str) -> dict:
    """What the DMC expert's training cost, from the ``.json`` beside its weights."""
    env = gym.make(env_id, image_size=16)
    try:
        meta = make_expert(env.unwrapped).meta
    finally:
        env.close()
    repeat = int(meta.get("action_repeat", 1))
    return {
        "task": meta.get("task"),
        "decisions": meta.get("training_steps"),
        "action_repeat": repeat,
        "control_steps": meta.get("control_steps", meta.get("training_steps", 0) * repeat),
        "wall_time_s": meta.get("wall_time_s"),
        "stop_reason": meta.get("stop_reason"),
        "check_mean_score": meta.get("final_mean_score"),
        "aim": DMC_AIMS.get(meta.get("task", "")),
    }


def merge_previous(rows: list[dict], notes: list[str], args: Args) -> tuple[list[dict], list[str]]:
    """Rows and notes of the existing results file for envs this run neither measured nor skipped."""
    path = Path(args.out)
    if not args.keep_others or not path.exists():
        return rows, notes
    previous = json.loads(path.read_text())
    skipped_now = {note.split(":", 1)[0] for note in notes}
    fresh = {r["env_id"]: r for r in rows}
    merged = []  # the previous order, a re-measured env in its old place, new envs after
    for old in previous.get("results", []):
        if old["env_id"] in fresh:
            merged.append(fresh.pop(old["env_id"]))
        elif old["env_id"] not in skipped_now:
            merged.append({**old, "kept": True})  # measured by an earlier run
    merged += fresh.values()
    suites = ("metaworld", "kitchen", "dmc")
    merged.sort(key=lambda r: suites.index(r["suite"]) if r["suite"] in suites else len(suites))
    measured = {r["env_id"] for r in rows} | skipped_now
    kept_notes = [n for n in previous.get("machine", {}).get("skipped", []) if n.split(":", 1)[0] not in measured]
    return merged, kept_notes + notes


def render_timing(path: Path, size: int, target: int, workers: int) -> dict:
    """Seconds per frame re-rendering one stored episode at ``size`` (GL context made before timing)."""
    meta = read_meta(path)
    episode = load_demos(path, pixels=False)[0]
    env = make_render_env(meta.env_id, meta.env_kwargs)
    renderer = env.make_camera(None, size)
    try:
        render_episode(env, replace(episode, sim_states=episode.sim_states[:2]), renderer=renderer)  # warm-up
        start = time.perf_counter()
        frames = render_episode(env, episode, renderer=renderer)
        frame_s = (time.perf_counter() - start) / len(frames)
    finally:
        renderer.close()
        env.close()
    return {
        "render_size": size,
        "render_ms_per_frame": 1000 * frame_s,
        "render_s_for_target": frame_s * len(frames) * target / workers,  # extrapolated: one episode timed
    }


def reach_note(path: Path) -> list[str]:
    """A paragraph on the Kitchen resets out of the arm's reach, from ``benchmarks/kitchen_reach.py``'s JSON."""
    if not path.exists():
        return []
    moved = [r for r in json.loads(path.read_text())["results"] if r["desk_noise"] > 0 and r["out_of_reach"]]
    if not moved:
        return []
    parts = [f"{r['task']} {r['out_of_reach']} of {r['resets']} (seeds {', '.join(map(str, r['seeds_out_of_reach']))}; "
             f"{r['beyond_fingertips']} beyond the fingertips too)" for r in moved]  # fmt: skip
    return [
        "Kitchen rows use the registered envs' R3M protocol, desk move included: in some resets the moved kitchen "
        "puts the task's first contact point out of the end-effector site's reach (`kitchen_reach.md`: "
        + "; ".join(parts)
        + "): there the script's grasp or push point is beyond the site, and the expert succeeds only where a grip "
        "with the fingertips, or its sweep from the door's edge, still works.",
        "",
    ]


def markdown(rows: list[dict], notes: list[str], workers: int, load: tuple[float, float]) -> str:
    lines = [
        "# Expert success and demo generation time",
        "",
        f"CPU: {os.cpu_count()} cores (1-min load average {load[0]:.1f} at the start, {load[1]:.1f} at the end: "
        f"times grow with other work on the machine), {workers} worker processes, states only (no pixels; "
        "`spark-gym demos render` adds them later). Success: at the final step (CortexBench; Kitchen's is R3M's, "
        "solved on more than 5 steps so far, inside the registered horizon). Action noise: the experts' Gaussian "
        "action-noise std (Kitchen's in FrankaKitchen-v1's units; its demos use 0.1). "
        "DMC: mean normalised score (return / 1000). Generation time: wall time of `collect_demos`, "
        "including worker start-up; *extrapolated*: the timed demos plus, for each further demo, the success-rate "
        "run's wall time per episode divided by the success rate. Rendering: one stored episode re-rendered at the "
        "file's camera, its time per frame scaled to all demos' frames over the workers.",
        "",
    ]
    lines += reach_note(RESULTS / "kitchen_reach.json")
    if any(r.get("kept") for r in rows):
        lines += [
            "Rows measured at another time than this run were kept from an earlier run (`--keep-others`); "
            "the load average is this run's.",
            "",
        ]
    lines += [
        "| env | episodes | action noise | success / score | s per episode | demos timed | time for 25 / 100 demos | "
        "+ rendering them (extrapolated) | measured |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        quality = (
            f"{r['score_mean']:.3f} +- {r['score_std']:.3f}"
            if "score_mean" in r
            else f"{r['successes']}/{r['episodes']} ({r['success_rate']:.0%})"
        )
        per_episode = r["rate_wall_s"] * r["workers"] / r["episodes"]
        if "collect_s_for_target" in r:
            kind = "extrapolated" if r["extrapolated"] else "measured"
            timing = f"{r['collect_s_for_target']:.0f} s for {r['target_demos']} ({kind})"
            timed = f"{r['timed_demos']} in {r['timed_collect_s']:.0f} s"
        else:
            timing, timed = r.get("note", "-"), "-"
        render = (
            f"{r['render_s_for_target']:.0f} s at {r['render_size']} px ({r['render_ms_per_frame']:.0f} ms/frame)"
            if "render_s_for_target" in r
            else "-"
        )
        row = (
            f"| {r['env_id']} | {r['episodes']} | {r.get('noise', 0.0):g} | {quality} | {per_episode:.1f} | {timed} "
            f"| {timing} | {render} | {r.get('date', '-')} |"
        )
        lines.append(row)
    dmc_rows = [r for r in rows if "training" in r]
    if dmc_rows:
        lines += [
            "",
            "## DMC experts: score and what training cost",
            "",
            "SB3 SAC on states (`benchmarks/dmc_experts.py`, one torch thread on one core of this CPU). "
            "Decisions: SAC steps (one update each); with an action repeat k each decision is held for k control "
            "steps. Check: the shipped actor's mean over fresh seeds during training (the first actor to pass the "
            "accept bar, else the best-checked one); score: the table above (the registered env).",
            "",
            "| task | aim | score | check | decisions | action repeat | control steps | training wall time | stop |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for r in dmc_rows:
            t = r["training"]
            aim = f">= {t['aim']}" if t.get("aim") is not None else "-"
            wall = f"{t['wall_time_s'] / 60:.0f} min" if t.get("wall_time_s") else "-"
            check = f"{t['check_mean_score']:.3f}" if t.get("check_mean_score") is not None else "-"
            lines.append(
                f"| {t['task']} | {aim} | {r['score_mean']:.3f} | {check} | {t['decisions']} | {t['action_repeat']} | "
                f"{t['control_steps']} | {wall} | {t['stop_reason']} |"
            )
    if notes:
        lines += ["", "Skipped:", ""] + [f"- {note}" for note in notes]
    return "\n".join(lines) + "\n"


def main(args: Args) -> list[dict]:
    console = Console(width=160)
    workers = check_workers(args.workers)
    load_start = os.getloadavg()[0]
    rows, notes = [], []
    for suite, env_id in env_ids(args):
        note = expert_or_note(env_id, args.noise)
        if note is not None:
            console.print(f"[yellow]skipped {env_id}: {note}[/]")
            notes.append(f"{env_id}: {note}")
            continue
        row = measure(suite, env_id, args, workers)
        console.print(row)
        rows.append(row)
    table = Table(title=f"experts ({workers} workers, {os.cpu_count()} CPUs)")
    for column in ("env", "episodes", "success / score", "timed demos", "time for target"):
        table.add_column(column, justify="right")
    for r in rows:
        quality = f"{r['score_mean']:.3f}" if "score_mean" in r else f"{r['success_rate']:.0%}"
        target = (
            f"{r['collect_s_for_target']:.0f} s / {r['target_demos']}{' (extrap.)' if r['extrapolated'] else ''}"
            if "collect_s_for_target" in r
            else r.get("note", "-")
        )
        table.add_row(r["env_id"], str(r["episodes"]), quality, str(r.get("timed_demos", "-")), target)
    console.print(table)
    load = (load_start, os.getloadavg()[0])
    rows, notes = merge_previous(rows, notes, args)
    out = write_results(
        "experts", args, rows, args.out, numpy=np.__version__, workers=workers, skipped=notes, load_average=load
    )
    md = Path(out).with_suffix(".md")
    md.write_text(markdown(rows, notes, workers, load))
    print(f"wrote {md}")
    return rows


if __name__ == "__main__":
    main(tyro.cli(Args))
