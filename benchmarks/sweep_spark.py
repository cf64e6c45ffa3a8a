"""Which of the knobs the paper leaves open make SPARK beat the frozen baseline? A small sweep on this CPU.

One study runs the frozen ``baseline`` (demos, BC per task x seed, the probe); then every setting post-trains the
encoder with SPARK and runs BC on the same demos, seeds and post-training video (the demos and the corpus are
linked from the baseline's folder, not rebuilt). The knobs (``PostTraining``): alpha (L_R's weight), lr,
trainable blocks, steps and the hint ratio r. ``--mode one-at-a-time`` (default) varies one knob at a time around
the defaults; ``grid`` runs every combination. Each setting's row: the mean success and its IQM with a 95%
stratified-bootstrap CI, P(setting > baseline) with its CI, and the probe's R^2, in
``benchmarks/results/sweep_spark.{md,json}``.

Run: ``python benchmarks/sweep_spark.py`` (a rerun continues where it stopped).
"""

from __future__ import annotations

import itertools
import json
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Literal

import tyro
from results_io import link_inputs

from spark_gym.study import PostTraining, StudyConfig, run_study
from spark_gym.study.stats import suite_intervals
from spark_gym.study.tables import print_tables, tables_title

RESULTS = Path(__file__).parent / "results"
KNOBS = ("alpha", "lr", "trainable", "steps", "visible_ratio")


@dataclass
class Args:
    tasks: tuple[str, ...] = ("SparkGym/Metaworld-hammer-v0", "SparkGym/Metaworld-button-press-topdown-v0")
    """Tasks (the cpu-quick table's most seed-stable differences were on these)."""
    encoder: str = "vit-mini-sim"
    """The pretrained starting point."""
    seeds: tuple[int, ...] = (100, 200, 300)
    """BC seeds (the same for every setting)."""
    alpha: tuple[float, ...] = (1.0, 0.25, 4.0)
    """L_R weights; the first value of each knob is its default."""
    lr: tuple[float, ...] = (1.5e-3, 5e-4)
    """Base learning rates per 256 pairs."""
    trainable: tuple[str, ...] = ("all", "last:2")
    """Trainable encoder blocks."""
    steps: tuple[int, ...] = (300, 900)
    """Post-training steps of 32 pairs."""
    visible_ratio: tuple[float, ...] = (0.1, 0.25)
    """Hint ratio r."""
    mode: Literal["one-at-a-time", "grid"] = "one-at-a-time"
    """Vary one knob at a time around the defaults, or every combination."""
    demos: int | None = None
    """Demos per task (default: the preset's 25)."""
    corpus_tasks: int = 15
    """Non-paper Meta-World tasks whose rollouts are the post-training video."""
    epochs: int = 30
    """BC epochs (cpu-quick's; one evaluation at the end)."""
    eval_episodes: int = 10
    """Evaluation episodes (CortexBench: 25)."""
    horizon: int = 200
    """Evaluation episode length."""
    threads: int | None = None
    """torch threads (1 beside other jobs)."""
    out_dir: str = "runs/sweep-spark"
    """Run folder: baseline/ and one folder per setting."""
    publish: bool = True
    """Write benchmarks/results/sweep_spark.{md,json}."""


def settings(args: Args) -> list[dict]:
    """The knob values of every setting, defaults first."""
    values = {k: list(getattr(args, k)) for k in KNOBS}
    default = {k: v[0] for k, v in values.items()}
    if args.mode == "grid":
        return [dict(zip(KNOBS, combo, strict=True)) for combo in itertools.product(*values.values())]
    out = [default]
    for knob in KNOBS:
        out += [{**default, knob: v} for v in values[knob][1:]]
    return out


def name(setting: dict) -> str:
    return "_".join(f"{k}={str(v).replace(':', '')}" for k, v in setting.items())


def base_config(args: Args, out: Path) -> StudyConfig:
    return StudyConfig(
        tasks=args.tasks, encoder=args.encoder, conditions=("baseline",), preset="cortexbench-metaworld",
        seeds=args.seeds, demos=args.demos, epochs=args.epochs, eval_every=args.epochs,
        eval_episodes=args.eval_episodes, horizon=args.horizon, centre_crop=False,
        post=PostTraining(video="corpus", corpus_tasks=args.corpus_tasks), threads=args.threads, out_dir=str(out),
    )  # fmt: skip


def study(cfg: StudyConfig) -> dict:
    """Run one study and print its tables."""
    record = run_study(cfg)
    print_tables(record, title=tables_title(record))
    return record


# Arguments that do not change a setting's numbers: a row published under other values of these is reused.
NOT_RESULTS = ("threads", "out_dir", "publish")


def published_rows(args: Args) -> dict[str, dict]:
    """Rows of ``benchmarks/results/sweep_spark.json`` measured under the same arguments, by setting name, so a
    sweep spread over several sessions (whose run folders are gone) measures each setting once."""
    path = RESULTS / "sweep_spark.json"
    if not args.publish or not path.exists():
        return {}
    summary = json.loads(path.read_text())
    ours = {k: v for k, v in json.loads(json.dumps(asdict(args))).items() if k not in NOT_RESULTS}
    theirs = {k: v for k, v in summary["args"].items() if k not in NOT_RESULTS}
    if ours != theirs:
        return {}
    return {name(row["setting"]): row for row in summary["settings"]}


def main(args: Args) -> dict:
    root = Path(args.out_dir)
    base = base_config(args, root / "baseline")
    baseline = study(base)
    base_probe = [p["r2"] for p in baseline["probe"]]
    summary = {
        "args": asdict(args),
        "baseline": {**suite_intervals(baseline["runs"])["baseline"], "probe_r2": sum(base_probe) / len(base_probe)},
        "settings": [],
        "settings_planned": len(settings(args)),
    }
    done = published_rows(args)
    for setting in settings(args):
        if name(setting) in done:
            summary["settings"].append(done[name(setting)])
            continue
        folder = root / name(setting)
        link_inputs(root / "baseline", folder)
        post = replace(base.post, **setting)
        record = study(replace(base, conditions=("spark",), post=post, out_dir=str(folder)))
        stats = suite_intervals(baseline["runs"] + record["runs"])
        probe = [p["r2"] for p in record["probe"]]
        summary["settings"].append({"setting": setting, **stats["spark"], "probe_r2": sum(probe) / len(probe)})
        if args.publish:  # after every setting: a sweep stopped by the end of a session keeps what it measured
            publish(summary)
    if args.publish:
        publish(summary)
    return summary


def publish(summary: dict) -> None:
    RESULTS.mkdir(parents=True, exist_ok=True)
    args = summary["args"]

    def cells(row: dict) -> str:
        iqm = f"{100 * row['iqm']:.1f} [{100 * row['iqm_ci'][0]:.1f}, {100 * row['iqm_ci'][1]:.1f}]"
        improve = "–"
        if "p_improve" in row:
            improve = f"{row['p_improve']:.2f} [{row['p_improve_ci'][0]:.2f}, {row['p_improve_ci'][1]:.2f}]"
        return f"{100 * row['mean']:.1f} | {iqm} | {improve} | {row['probe_r2']:.3f}"

    lines = [
        f"# SPARK knob sweep: {args['encoder']} on {', '.join(t.split('/')[-1] for t in args['tasks'])}",
        "",
        f"BC seeds {args['seeds']}, {args['epochs']} epochs, one evaluation of {args['eval_episodes']} episodes of "
        f"{args['horizon']} steps; success % (best = final), IQM and P(improve over the frozen baseline) with 95% "
        "stratified-bootstrap CIs over tasks x seeds.",
        "",
        "| setting | mean | IQM [CI] | P(improve) [CI] | probe R² |",
        "|---|---|---|---|---|",
        "| frozen baseline | " + cells(summary["baseline"]) + " |",
    ]
    for row in summary["settings"]:
        knobs = ", ".join(f"{k} {v}" for k, v in row["setting"].items())
        lines.append(f"| {knobs} | {cells(row)} |")
    done, planned = len(summary["settings"]), summary.get("settings_planned", len(summary["settings"]))
    if done < planned:
        lines += ["", f"Partial: {done} of {planned} settings measured so far (a rerun continues)."]
    (RESULTS / "sweep_spark.md").write_text("\n".join(lines) + "\n")
    (RESULTS / "sweep_spark.json").write_text(json.dumps(summary, indent=1))
    print(f"wrote {RESULTS / 'sweep_spark.md'} and .json")


if __name__ == "__main__":
    from spark_gym.errors import show_status_lines

    show_status_lines()
    main(tyro.cli(Args))
