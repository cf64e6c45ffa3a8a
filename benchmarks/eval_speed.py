"""BC evaluation in a sync vector env (every env in this process) against an async one (one spawned worker per env),
side by side: the same agent, envs, seeds and steps, modes interleaved round by round so load drifts hit both.

Each measurement is what ``evaluate_agent`` does: ``agent.make_envs(num_envs, vectorization=mode)`` and a seeded
reset (``build``: for async, a process start per env), ``steps`` vector steps of ``agent.select_action`` (the
encoder runs once per step in this process on all envs' frames, ``SparkVectorObservationWrapper``), then ``close``.
The agent is a random-weight ``BCPolicy`` on the encoder's CortexBench features (3 frames, flare, proprio): speed
does not depend on the weights. Reported per task and mode: build s, ms per vector step, env steps/s, wall s, and
the break-even evaluation length, ``(async's extra build + close s) / (ms saved per step)``, "never" where async
saves nothing per step. This measurement chose ``vectorization="sync"`` as the default of ``evaluate_agent``,
``run_bc`` and the study (the numbers are in ``evaluate_agent``'s docstring). Each round also checks that both
modes gave the same returns per episode and one encoder forward per step.

torch, rich and tyro are imported inside the functions: spawned workers import the main script again, and a
script that imports torch at its top makes every worker load it (seconds each), which the library's own entry
points (``spark-gym bc``, ``run_bc``) do not.

Run: ``python benchmarks/eval_speed.py`` (``--help`` for options). Results: benchmarks/results/eval_speed.{json,md}.
"""

from __future__ import annotations

import os
import statistics
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from results_io import ONE_TASK_PER_SUITE, write_results

RESULTS = Path(__file__).parent / "results"
MODES = ("sync", "async")


@dataclass
class Args:
    env_ids: list[str] = field(default_factory=lambda: list(ONE_TASK_PER_SUITE))
    """Tasks (default: one paper task per suite: Meta-World, Kitchen, DMC)."""
    encoder: str = "vit-mini-sim"
    """Encoder spec (default: the shipped pretrained one, 64 px)."""
    image_size: int = 64
    """Rendered frame side, pixels."""
    render_quality: str = "fast"
    """``fast`` (no shadows or reflections: the study's default) or ``full`` (the paper profile's)."""
    num_envs: int = 10
    """Envs per vector env."""
    steps: int = 200
    """Vector steps per measurement."""
    rounds: int = 2
    """Rounds; each runs both modes (their order alternating)."""
    workers: int | None = None
    """Async envs stepping at once (default: one per core)."""
    oracle: bool = True
    """Also measure an oracle-state agent (no rendering) on the first task."""
    threads: int = 1
    """torch threads in this (the parent) process."""
    out: str = str(RESULTS / "eval_speed.json")


def make_agent(env_id: str, encoder: Any, args: Args, oracle: bool) -> Any:
    """A random-weight agent of ``env_id`` on ``encoder``'s features (or the oracle state)."""
    import gymnasium as gym
    import torch

    from spark_gym.bc import BCAgent, preset
    from spark_gym.bc.policy import BCPolicy

    env_kwargs = {"image_size": args.image_size, "render_quality": args.render_quality}
    env = gym.make(env_id, **env_kwargs)
    try:
        _, info = env.reset(seed=0)
        proprio = env.observation_space.spaces.get("proprio")
        action_space = env.action_space
    finally:
        env.close()
    pipeline = preset("cortexbench-metaworld").pipeline_options()
    pipeline["proprio_key"] = None if proprio is None else "proprio"
    features = 3 * encoder.embed_dim + (0 if proprio is None else proprio.shape[0])
    input_dim = len(info["state"]) if oracle else features
    torch.manual_seed(0)
    policy = BCPolicy(input_dim, action_space.shape[0], (256, 256, 256))
    return BCAgent.create(policy, env_id=env_id, env_kwargs=env_kwargs,
                          encoder=None if oracle else encoder, pipeline=pipeline, chunk=1,
                          action_space=action_space)  # fmt: skip


def measure(agent: Any, mode: str, args: Args) -> dict[str, Any]:
    """One evaluation's timings in ``mode``: build (make_envs + reset), steps, close; returns per env."""
    forwards = []
    hook = None if agent.encoder is None else agent.encoder.register_forward_hook(lambda *_: forwards.append(1))
    try:
        start = time.perf_counter()
        envs = agent.make_envs(args.num_envs, vectorization=mode, workers=args.workers)
        try:
            obs, info = envs.reset(seed=list(range(10_000, 10_000 + args.num_envs)))
            agent.reset()
            built = time.perf_counter()
            returns = np.zeros(args.num_envs)
            for _ in range(args.steps):
                obs, reward, _, _, info = envs.step(agent.select_action(obs, info))
                returns += reward
            stepped = time.perf_counter()
        finally:
            envs.close()
        closed = time.perf_counter()
    finally:
        if hook is not None:
            hook.remove()
    return {
        "build_s": built - start,
        "step_ms": 1e3 * (stepped - built) / args.steps,
        "close_s": closed - stepped,
        "wall_s": closed - start,
        "returns": returns.tolist(),
        "forwards_per_step": len(forwards) / (args.steps + 1) if agent.encoder is not None else None,
    }


def compare(env_id: str, agent: Any, args: Args) -> dict[str, Any]:
    """Both modes, ``args.rounds`` times (alternating which goes first); medians and their ratios."""
    runs: dict[str, list[dict[str, Any]]] = {mode: [] for mode in MODES}
    for round_ in range(args.rounds):
        for mode in MODES if round_ % 2 == 0 else MODES[::-1]:
            runs[mode].append(measure(agent, mode, args))
            print(f"  {env_id} {agent.config.inputs} {mode}: {runs[mode][-1]['wall_s']:.1f} s", flush=True)
    row: dict[str, Any] = {"env_id": env_id, "inputs": agent.config.inputs, "num_envs": args.num_envs,
                           "steps": args.steps}  # fmt: skip
    for mode in MODES:
        for key in ("build_s", "step_ms", "close_s", "wall_s"):
            row[f"{mode}_{key}"] = statistics.median(r[key] for r in runs[mode])
        row[f"{mode}_env_steps_per_s"] = 1e3 * args.num_envs / row[f"{mode}_step_ms"]
        row[f"{mode}_runs"] = [{k: v for k, v in r.items() if k != "returns"} for r in runs[mode]]
    row["same_returns"] = all(r["returns"] == runs["sync"][0]["returns"] for mode in MODES for r in runs[mode])
    row["forwards_per_step"] = {mode: runs[mode][0]["forwards_per_step"] for mode in MODES}
    row["step_speedup"] = row["sync_step_ms"] / row["async_step_ms"]
    row["wall_speedup"] = row["sync_wall_s"] / row["async_wall_s"]
    overhead = (row["async_build_s"] + row["async_close_s"]) - (row["sync_build_s"] + row["sync_close_s"])
    saved_ms = row["sync_step_ms"] - row["async_step_ms"]
    row["async_overhead_s"] = overhead
    row["break_even_steps"] = 1e3 * overhead / saved_ms if saved_ms > 0 else None
    return row


def markdown(rows: list[dict[str, Any]], args: Args, machine: dict[str, Any]) -> str:
    lines = [
        "# BC evaluation: sync vs async vector envs\n",
        f"{args.num_envs} envs, {args.steps} vector steps per evaluation, {args.image_size} px "
        f"({args.render_quality} rendering), `{args.encoder}` "
        f"features in the parent ({args.threads} torch thread); async: one spawned worker per env, "
        f"{machine['async_running']} stepping at once, {machine['worker_threads']} thread(s) each. Medians of "
        f"{args.rounds} rounds on {machine['cores']} cores (load average {machine['load_before']} before, "
        f"{machine['load_after']} after). Break-even: the evaluation length (vector steps) from which async's "
        "extra build + close time is paid back.\n",
        "| task | inputs | sync build s | async build s | sync ms/step | async ms/step | sync env steps/s | "
        "async env steps/s | step speedup | wall speedup | break-even steps | same returns |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        even = "never" if r["break_even_steps"] is None else f"{r['break_even_steps']:.0f}"
        lines.append(
            f"| {r['env_id']} | {r['inputs']} | {r['sync_build_s']:.1f} | {r['async_build_s']:.1f} | "
            f"{r['sync_step_ms']:.0f} | {r['async_step_ms']:.0f} | {r['sync_env_steps_per_s']:.0f} | "
            f"{r['async_env_steps_per_s']:.0f} | {r['step_speedup']:.2f}x | {r['wall_speedup']:.2f}x | {even} | "
            f"{'yes' if r['same_returns'] else 'NO'} |"
        )
    return "\n".join(lines) + "\n"


def main(args: Args) -> list[dict[str, Any]]:
    import torch
    from rich.console import Console
    from rich.table import Table

    torch.set_num_threads(args.threads)
    import spark_gym.envs  # noqa: F401  (registers the SparkGym/* ids; sets MUJOCO_GL before mujoco loads)
    from spark_gym.encoders import load_encoder
    from spark_gym.processes import available_cores, thread_share

    encoder = load_encoder(args.encoder)
    load_before = round(os.getloadavg()[0], 1)
    cases = [(env_id, False) for env_id in args.env_ids] + ([(args.env_ids[0], True)] if args.oracle else [])
    rows = [compare(env_id, make_agent(env_id, encoder, args, oracle), args) for env_id, oracle in cases]
    running = min(args.workers or available_cores(), args.num_envs)
    machine = {"cores": available_cores(), "load_before": load_before, "load_after": round(os.getloadavg()[0], 1),
               "async_running": running, "worker_threads": thread_share(running), "torch": torch.__version__,
               "threads": torch.get_num_threads()}  # fmt: skip
    table = Table(
        title=f"BC evaluation, {args.num_envs} envs x {args.steps} steps, {args.encoder} {args.image_size} px"
    )
    for column in ("task", "inputs", "mode", "build s", "ms / step", "env steps/s", "wall s", "speedup (wall)"):
        table.add_column(column, justify="right")
    for r in rows:
        for mode in MODES:
            speedup = f"{r['wall_speedup']:.2f}x" if mode == "async" else ""
            table.add_row(r["env_id"], r["inputs"], mode, f"{r[f'{mode}_build_s']:.1f}", f"{r[f'{mode}_step_ms']:.0f}",
                          f"{r[f'{mode}_env_steps_per_s']:.0f}", f"{r[f'{mode}_wall_s']:.1f}", speedup)  # fmt: skip
    Console(width=150).print(table)
    write_results("eval_speed", args, rows, args.out, **machine)
    Path(args.out).with_suffix(".md").write_text(markdown(rows, args, machine))
    return rows


if __name__ == "__main__":
    import tyro

    main(tyro.cli(Args))
