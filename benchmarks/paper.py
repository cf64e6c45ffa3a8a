"""The paper's tables: tasks x encoders x {baseline, SPARK, the Table 6 objectives} x seeds.

For each encoder, one study (``spark_gym.study``): expert demos per task, one post-training run per objective,
behaviour cloning on the frozen features per (objective, task, seed) and the ridge probe of the true state. Writes
per-suite tables in the paper's format (success per task, average, gain over the baseline) as markdown and JSON,
and bar plots, to ``benchmarks/results/paper_<profile>.{json,md}`` and ``paper_<profile>_<encoder>.png``.

Profiles:
- ``cpu-quick`` (this 2-core CPU, about 1.5 hours): the 5 Meta-World paper tasks, ``vit-mini-sim`` (the shipped
  encoder pretrained here from scratch on the non-paper tasks: nothing is downloaded), baseline vs SPARK vs MAE vs
  SiamMAE post-trained on rollouts of the non-paper Meta-World tasks (Kinetics' role), 3 BC seeds, 30 epochs and one
  evaluation at the end, 10 episodes of 200 steps (CortexBench: 100 epochs, evaluations every 5, 25 episodes of 500
  steps; the scripted experts succeed by step 60-125, and rendering each step is most of the CPU time), so best =
  final; frames rendered at the encoder's 64 px, whole (CortexBench's 256 -> 224 centre crop is the paper
  profile's). ``--scratch`` adds Table 4's rows: encoders pretrained from scratch with each objective
  (``benchmarks/pretrain_sim.py``), each evaluated frozen.
- ``paper`` (GPUs, Hub weights, Kinetics-400 on disk: pass ``--post-data /data/kinetics400/train``): the 15 tasks,
  clip-b16, dinov2-b14 and siglip-b16 (Tables 1-3) and theia-b16 on the Kitchen tasks (Table 1 only), the paper's
  BC protocols and seeds, post-training at batch 1536 in bf16.

Run: ``python benchmarks/paper.py --profile cpu-quick`` (a rerun continues where it stopped).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal

import tyro
from results_io import link_inputs

from spark_gym.study import LaunchConfig, PostTraining, StudyConfig, run_studies
from spark_gym.study.tables import bar_plot, print_tables, results_markdown, tables_title

RESULTS = Path(__file__).parent / "results"
METAWORLD = tuple(
    f"SparkGym/Metaworld-{t}-v0" for t in ("assembly", "bin-picking", "button-press-topdown", "drawer-open", "hammer")
)
KITCHEN = tuple(f"SparkGym/Kitchen-{t}-v0" for t in ("knob1-on", "light-on", "sdoor-open", "ldoor-open", "micro-open"))
DMC = tuple(
    f"SparkGym/DMC-{t}-v0" for t in ("walker-stand", "walker-walk", "reacher-easy", "cheetah-run", "finger-spin")
)


@dataclass
class Args:
    profile: Literal["cpu-quick", "paper"] = "cpu-quick"
    """``cpu-quick``: this CPU, small random encoder, 5 Meta-World tasks; ``paper``: GPUs and real encoders."""
    encoders: tuple[str, ...] | None = None
    """Override the profile's encoders."""
    tasks: tuple[str, ...] | None = None
    """Override the profile's tasks."""
    conditions: tuple[str, ...] | None = None
    """Override the profile's conditions (baseline, spark, mae, siammae)."""
    seeds: tuple[int, ...] | None = None
    """Override the BC seeds."""
    post_data: tuple[str, ...] = ()
    """Post-training video (folders, list files, frame arrays); empty: the profile's (cpu-quick: rollouts of the
    non-paper tasks; paper: you pass Kinetics-400)."""
    scratch: tuple[str, ...] = ()
    """Encoders pretrained from scratch (saved directories, e.g. runs/pretrain-sim/dino/encoder), each evaluated
    frozen on the same tasks and seeds: the rows of Table 4."""
    post_steps: int | None = None
    """Override the post-training steps (instead of the paper profile's 50 epochs)."""
    out_dir: str | None = None
    """Run folder (default ``runs/paper-<profile>``)."""
    publish: bool = True
    """Copy the tables, JSON and plots to benchmarks/results/."""
    vectorization: Literal["auto", "sync", "async"] = "auto"
    """BC evaluation envs in each task's process (sync), one spawned process each (async), or auto (async for pixels
    from 200 vector steps on 2+ cores; benchmarks/results/eval_speed.md)."""
    launch: LaunchConfig = field(default_factory=LaunchConfig)
    """Where the tasks of every study run (``--launch.launcher ray --launch.address auto``: a Ray cluster); the
    encoders' studies run as one graph."""


def label(encoder: str) -> str:
    """A short name: the preset, or a saved encoder's run folder (``runs/pretrain-sim/dino/encoder`` -> ``dino``)."""
    path = Path(encoder)
    return path.parent.name if path.name == "encoder" and path.parent.name else path.name


def profile_config(profile: str, encoder: str, out_dir: Path) -> StudyConfig:
    """The study one encoder runs under ``profile``."""
    if profile == "cpu-quick":
        return StudyConfig(
            tasks=METAWORLD,
            encoder=encoder,
            conditions=("baseline", "spark", "mae", "siammae"),
            preset="cortexbench-metaworld",
            seeds=(100, 200, 300),
            epochs=30,
            eval_every=30,
            eval_episodes=10,
            horizon=200,
            # 64 px frames rendered whole, as the shipped encoder's pretraining corpus was (the 256 -> 224 crop is
            # the paper profile's).
            centre_crop=False,
            post=PostTraining(steps=400, video="corpus", corpus_tasks=15),
            out_dir=str(out_dir / label(encoder)),
        )
    if profile == "paper":
        return StudyConfig(
            tasks=PAPER_TASKS.get(encoder, METAWORLD + KITCHEN + DMC),
            encoder=encoder,
            conditions=("baseline", "spark", "mae", "siammae"),
            preset="paper",
            image_size=224,
            # Fast rendering (no shadows) moves features more than 5 env steps do (README, render quality).
            render_quality="full",
            # Section 4.2: AdamW, batch 1536, 224 px, 8-block decoder (width 512: ours, the paper leaves it open); 50
            # Kinetics-400 epochs with 4 repeats per clip (200 effective): ~31.3k steps for its ~240k clips.
            post=PostTraining(
                epochs=50,
                batch_size=1536,
                lr=1.5e-4,
                warmup_steps=1000,
                decoder_width=512,
                decoder_depth=8,
                decoder_heads=16,
                device="cuda",
                precision="bf16",
            ),
            num_envs=25,
            out_dir=str(out_dir / encoder.replace("/", "_")),
        )
    raise ValueError(f"unknown profile {profile!r}")


PROFILE_ENCODERS = {"cpu-quick": ("vit-mini-sim",), "paper": ("clip-b16", "dinov2-b14", "siglip-b16", "theia-b16")}
# The paper evaluates Theia on Franka Kitchen only (Table 1; Tables 2 and 3 have CLIP, DINOv2 and SigLIP).
PAPER_TASKS = {"theia-b16": KITCHEN}


def main(args: Args) -> list[dict]:
    out_dir = Path(args.out_dir or f"runs/paper-{args.profile}")
    cfgs = []
    for encoder in args.encoders or PROFILE_ENCODERS[args.profile]:
        cfg = replace(profile_config(args.profile, encoder, out_dir), launch=args.launch,
                      vectorization=args.vectorization)  # fmt: skip
        if args.tasks:
            cfg = replace(cfg, tasks=args.tasks)
        if args.conditions:
            cfg = replace(cfg, conditions=args.conditions)
        if args.seeds:
            cfg = replace(cfg, seeds=args.seeds)
        if args.post_data or args.post_steps:
            cfg = replace(cfg, post=replace(cfg.post, data=args.post_data or cfg.post.data,
                                            steps=args.post_steps or cfg.post.steps,
                                            epochs=None if args.post_steps else cfg.post.epochs))  # fmt: skip
        if args.profile == "paper" and not cfg.post.data:
            raise SystemExit("the paper profile post-trains on Kinetics-400: pass --post-data <video folder>")
        cfgs.append(cfg)
    records = studies(cfgs)
    scratch = []
    for encoder in args.scratch:
        cfg = replace(profile_config(args.profile, encoder, out_dir / "scratch"), conditions=("baseline",),
                      launch=args.launch, vectorization=args.vectorization)  # fmt: skip
        # The same demo files as the main encoders' rows (the first one's), not a second draw.
        link_inputs(Path(cfgs[0].out_dir), Path(cfg.out_dir), folders=("demos",))
        scratch.append(replace(cfg, tasks=args.tasks or cfg.tasks, seeds=args.seeds or cfg.seeds))
    if scratch:
        records += studies(scratch)
    if args.publish:
        publish(args.profile, records)
    return records


def studies(cfgs: list[StudyConfig]) -> list[dict]:
    """Run the studies as one graph and print each one's tables."""
    records = run_studies(cfgs)
    for record in records:
        print_tables(record, title=tables_title(record))
    return records


def publish(profile: str, records: list[dict]) -> None:
    """benchmarks/results/paper_<profile>.json (all records), .md (every encoder's tables), _<encoder>.png."""
    RESULTS.mkdir(parents=True, exist_ok=True)
    stem = f"paper_{profile.replace('-', '_')}"
    parts = [f"# Paper tables, profile `{profile}`\n"]
    for record in records:
        encoder = record["meta"]["config"]["encoder"]
        cfg, machine = record["meta"]["config"], record["meta"]["machine"]
        demos = cfg["demos"] or "the preset's"
        parts.append(
            f"## {encoder}\n\nBC seeds {list(cfg['seeds'] or [])}, {demos} demos per task, "
            f"post-training {cfg['post'].get('epochs') or cfg['post']['steps']} "
            f"{'epochs' if cfg['post'].get('epochs') else 'steps'} x {cfg['post']['batch_size']} pairs; "
            f"{machine['cpus']} CPUs, torch threads {machine['torch_threads']}; "
            f"wall {record['meta']['seconds']:.0f} s (this run; steps reused from an earlier run take ~0 s in "
            "`timings_s`).\n\n"
            "Versions: "
            + ", ".join(f"{k} {v}" for k, v in machine.get("versions", {}).items())
            + "; "
            + machine.get("platform", "platform not recorded")
            + ".\n"
        )
        parts.append(results_markdown(record))
        plot = bar_plot(record, RESULTS / f"{stem}_{label(encoder)}.png")
        if plot:
            parts.append(f"![{encoder}]({plot.name})\n")
    parts.append(summary_markdown(records))
    (RESULTS / f"{stem}.md").write_text("\n".join(parts))
    (RESULTS / f"{stem}.json").write_text(json.dumps(records, indent=1))
    print(f"wrote {RESULTS / stem}.md and .json")


def summary_markdown(records: list[dict]) -> str:
    """Table 4's shape: one row per (encoder, condition), the average over each suite's tasks (best over training)."""
    from spark_gym.study.tables import aggregate

    suites = list(dict.fromkeys(r["suite"] for record in records for r in record["runs"]))
    lines = ["## Summary (Table 4's layout: average over tasks, best over training)", "",
             "| encoder | method | " + " | ".join(suites) + " |", "|---|---|" + "---|" * len(suites)]  # fmt: skip
    for record in records:
        encoder = label(record["meta"]["config"]["encoder"])
        for condition in dict.fromkeys(r["condition"] for r in record["runs"]):
            cells = []
            for suite in suites:
                rows = [r for r in record["runs"] if r["suite"] == suite and r["condition"] == condition]
                scale = 1.0 if rows and rows[0]["metric"] == "score" else 100.0
                means = [m for m, _, _ in aggregate(rows).values()] if rows else []
                cells.append(f"{scale * sum(means) / len(means):.1f}" if means else "–")
            lines.append(f"| {encoder} | {condition} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    from spark_gym.errors import show_status_lines

    show_status_lines()
    main(tyro.cli(Args))
