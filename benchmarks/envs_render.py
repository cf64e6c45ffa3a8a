"""Milliseconds per env step, rendering included, for each suite at 84 and 224 px, fast vs full quality.

``fast`` turns shadows and reflections off (spark-gym's default); ``full`` is the simulator's own
look. Fast and full envs of the same task step side by side, interleaved call by call, so the
ratio full / fast is measured under the same machine load. Target on this CPU: >= 4x for
Meta-World and Kitchen. Results: ``benchmarks/results/envs_render.json``.

Run: ``python benchmarks/envs_render.py`` (``--help`` for options).
"""

from __future__ import annotations

import os
import statistics
import time
from dataclasses import dataclass, field
from pathlib import Path

import gymnasium as gym
import numpy as np
import tyro
from results_io import ONE_TASK_PER_SUITE, write_results
from rich.console import Console
from rich.table import Table

import spark_gym.envs  # noqa: F401  (registers the SparkGym/* ids; sets MUJOCO_GL before mujoco loads)
from spark_gym.envs import ENV_IDS

RESULTS = Path(__file__).parent / "results"


@dataclass
class Args:
    env_ids: list[str] = field(default_factory=lambda: list(ONE_TASK_PER_SUITE))
    """One task per suite (ids that are not registered are skipped with a note)."""
    sizes: list[int] = field(default_factory=lambda: [84, 224])
    """Frame sides, pixels."""
    steps: int = 40
    """Timed steps per env (after 5 warm-up steps)."""
    out: str = str(RESULTS / "envs_render.json")
    """JSON output path."""


def measure(env_id: str, size: int, steps: int) -> dict:
    envs = {q: gym.make(env_id, image_size=size, render_quality=q) for q in ("fast", "full")}
    times: dict[str, list[float]] = {"fast": [], "full": []}
    try:
        for env in envs.values():
            env.reset(seed=0)
            env.action_space.seed(0)
        actions = [envs["fast"].action_space.sample() for _ in range(steps + 5)]
        for i, action in enumerate(actions):
            for quality in ("fast", "full") if i % 2 else ("full", "fast"):
                start = time.perf_counter()
                _, _, terminated, truncated, _ = envs[quality].step(action)
                elapsed = time.perf_counter() - start
                if i >= 5:
                    times[quality].append(elapsed)
                if terminated or truncated:
                    envs[quality].reset()
    finally:
        for env in envs.values():
            env.close()
    fast_ms, full_ms = (1000 * statistics.median(times[q]) for q in ("fast", "full"))
    return {"env_id": env_id, "size": size, "fast_ms": fast_ms, "full_ms": full_ms, "speedup": full_ms / fast_ms}


def main(args: Args) -> list[dict]:
    console = Console(width=140)
    rows = []
    for env_id in args.env_ids:
        if env_id not in ENV_IDS:
            console.print(f"[yellow]skipped {env_id}: not registered[/]")
            continue
        for size in args.sizes:
            rows.append(measure(env_id, size, args.steps))
    table = Table(
        title=f"step + render, median of {args.steps} steps ({os.cpu_count()} CPUs, "
        f"MUJOCO_GL={os.environ.get('MUJOCO_GL')})"
    )
    for column in ("env", "px", "fast ms", "full ms", "full / fast"):
        table.add_column(column, justify="right")
    for r in rows:
        table.add_row(r["env_id"], str(r["size"]), f"{r['fast_ms']:.1f}", f"{r['full_ms']:.1f}", f"{r['speedup']:.2f}x")
    console.print(table)
    write_results("envs_render", args, rows, args.out, numpy=np.__version__)
    return rows


if __name__ == "__main__":
    main(tyro.cli(Args))
