"""What the Ray launcher costs and gains against the local one: one reduced cpu-quick study, run from scratch on each.

The same study (demos, corpus, post-training, BC per condition x task x seed, the probe) in three fresh folders:
``local`` (one task after another in this process), ``ray-1cpu`` (a local Ray cluster of one CPU: the same serial
order, so the difference is Ray's own cost: starting the cluster, a worker process per task, importing the library
there) and ``ray`` (a local cluster of every core: tasks side by side). Every run uses 1 torch thread per task, so
the rows must be identical; the script checks it. Writes ``benchmarks/results/launcher_overhead.{json,md}``.

Run: ``python benchmarks/launcher_overhead.py`` (about 15 minutes on this 2-core machine).
"""

from __future__ import annotations

import os
import shutil
import time
from dataclasses import dataclass, replace
from pathlib import Path

import tyro
from results_io import write_results

from spark_gym.study import LaunchConfig, PostTraining, StudyConfig, run_study

RESULTS = Path(__file__).parent / "results"


@dataclass
class Args:
    tasks: tuple[str, ...] = ("SparkGym/Metaworld-hammer-v0", "SparkGym/Metaworld-button-press-topdown-v0")
    """Two of cpu-quick's five Meta-World tasks."""
    encoder: str = "vit-mini-sim"
    """The shipped pretrained encoder (cpu-quick's)."""
    seeds: tuple[int, ...] = (100, 200)
    """BC seeds (cpu-quick: 3)."""
    demos: int = 5
    """Demos per task (cpu-quick: 25)."""
    epochs: int = 10
    """BC epochs, one evaluation at the end (cpu-quick: 30)."""
    eval_episodes: int = 5
    """Evaluation rollouts (cpu-quick: 10)."""
    horizon: int = 100
    """Steps per evaluation rollout (cpu-quick: 200)."""
    post_steps: int = 40
    """Post-training steps of 32 pairs (cpu-quick: 400)."""
    corpus_tasks: int = 3
    """Non-paper tasks of the post-training corpus, 4 clips each (cpu-quick: 15; one step needs 8 clips)."""
    launchers: tuple[str, ...] = ("local", "ray-1cpu", "ray")
    """Which runs: ``local``, ``ray-1cpu`` (a 1-CPU local Ray cluster), ``ray`` (every core)."""
    out_dir: str = "runs/launcher-overhead"
    """Run folders (emptied first: every launcher starts from scratch)."""
    out: str = str(RESULTS / "launcher_overhead.json")
    """The JSON record (the markdown table beside it)."""


def study(args: Args, name: str) -> StudyConfig:
    launch = {"local": LaunchConfig(), "ray-1cpu": LaunchConfig(launcher="ray", cpus=1),
              "ray": LaunchConfig(launcher="ray")}[name]  # fmt: skip
    return StudyConfig(
        tasks=args.tasks,
        encoder=args.encoder,
        conditions=("baseline", "spark"),
        preset="cortexbench-metaworld",
        seeds=args.seeds,
        demos=args.demos,
        epochs=args.epochs,
        eval_every=args.epochs,
        eval_episodes=args.eval_episodes,
        horizon=args.horizon,
        centre_crop=False,
        post=PostTraining(steps=args.post_steps, video="corpus", corpus_tasks=args.corpus_tasks),
        workers=1,
        threads=1,
        launch=replace(launch, demo_cpus=1, post_cpus=1),
        out_dir=str(Path(args.out_dir) / name),
        progress=False,
    )


def main(args: Args) -> list[dict]:
    rows, records = [], {}
    for name in args.launchers:
        cfg = study(args, name)
        shutil.rmtree(cfg.out_dir, ignore_errors=True)
        started = time.perf_counter()
        record = run_study(cfg)
        wall = time.perf_counter() - started
        records[name] = record
        tasks = record["meta"]["tasks"]["ran"]
        rows.append({"launcher": name, "wall_s": round(wall, 1), "tasks": tasks, "load_after": os.getloadavg()[0]})
        print(f"{name}: {wall:.0f} s for {tasks} tasks")
    base = next((r for r in rows if r["launcher"] == "local"), None)
    for row in rows:
        if base is not None:
            row["wall_over_local"] = round(row["wall_s"] / base["wall_s"], 3)
            row["seconds_per_task_over_local"] = round((row["wall_s"] - base["wall_s"]) / row["tasks"], 2)
        if "local" in records:
            row["rows_equal_local"] = comparable_rows(records[row["launcher"]]) == comparable_rows(records["local"])
    write_results("launcher_overhead", args, rows, args.out, torch_threads_per_task=1)
    Path(args.out).with_suffix(".md").write_text(markdown(args, rows))
    print(markdown(args, rows))
    return rows


def comparable_rows(record: dict) -> tuple[list, list]:
    """A study's runs and probe rows, its own folder out of the post-trained encoders' paths (each launcher ran in
    its own folder)."""
    out = record["meta"]["config"]["out_dir"]
    return record["runs"], [{**p, "encoder": p["encoder"].replace(out, "<out>")} for p in record["probe"]]


def markdown(args: Args, rows: list[dict]) -> str:
    lines = [
        "# Launcher overhead: local vs Ray on one reduced cpu-quick study",
        "",
        f"{len(args.tasks)} Meta-World tasks x baseline and SPARK x seeds {list(args.seeds)}, {args.demos} demos, "
        f"{args.post_steps} post-training steps, BC {args.epochs} epochs and {args.eval_episodes} rollouts of "
        f"{args.horizon} steps; each run from scratch in its own folder, 1 torch thread per task, on {os.cpu_count()} "
        "CPUs. Target: Ray on one CPU (the local launcher's serial order) within 5% of local wall time.",
        "",
        "| launcher | wall (s) | tasks | wall / local | s per task over local | rows = local's |",
        "|---|---|---|---|---|---|",
    ]
    for row in rows:
        lines.append(
            f"| {row['launcher']} | {row['wall_s']:.0f} | {row['tasks']} | {row.get('wall_over_local', '–')} | "
            f"{row.get('seconds_per_task_over_local', '–')} | {row.get('rows_equal_local', '–')} |"
        )
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    from spark_gym.errors import show_status_lines

    show_status_lines()
    main(tyro.cli(Args))
