"""CLS against pooled patch tokens for one encoder: the cpu-quick BC protocol (5 Meta-World tasks, 3 seeds) on the
frozen shipped encoder with ``features="cls"`` and ``features="tokens:4x4"`` (a conv neck, CortexBench's
compression layer), the probe per kind, success and wall time side by side.

Run: ``python benchmarks/bc_features.py`` (``--help`` for options). It runs one task at a time and rewrites
``benchmarks/results/bc_features.{md,json}`` after each, marked partial until the last; a rerun continues where it
stopped.
"""

from __future__ import annotations

import json
import statistics
from dataclasses import dataclass, replace
from pathlib import Path

import tyro
from paper import METAWORLD, profile_config

from spark_gym.study import run_study
from spark_gym.study.config import BASELINE, StudyConfig, row_label
from spark_gym.study.plan import bc_key
from spark_gym.study.tables import print_tables, results_markdown
from spark_gym.study.tasks import read_result

RESULTS = Path(__file__).parent / "results"


@dataclass
class Args:
    encoder: str = "vit-mini-sim"
    """The encoder (frozen: the cpu-quick baseline condition)."""
    features: tuple[str, ...] = ("cls", "tokens:4x4")
    """Feature kinds compared (vit-mini-sim: 64 px, 8 px patches, an 8 x 8 grid)."""
    tasks: tuple[str, ...] = METAWORLD
    """Tasks (default: cpu-quick's 5 Meta-World tasks)."""
    seeds: tuple[int, ...] | None = None
    """BC seeds (default: cpu-quick's 100, 200, 300)."""
    threads: int | None = 1
    """torch threads of the study (1 beside other jobs)."""
    out_dir: str = "runs/bc-features"
    """The study's folder."""
    out: str = str(RESULTS / "bc_features.json")
    """JSON output (the Markdown beside it)."""


def rows(cfg: StudyConfig, record: dict) -> list[dict]:
    """One row per task and feature kind that has finished runs: success per seed, BC seconds per run (training and
    evaluation, from each task's recorded result, so runs reused from an earlier session keep their time), the
    feature cache's size (MiB, float32) and the probe's R^2."""
    probe = {(p["env_id"], p["condition"]): p["r2"] for p in record["probe"]}
    out = []
    for task in cfg.tasks:
        for kind in cfg.features:
            label = row_label(BASELINE, kind)
            runs = sorted((r for r in record["runs"] if r["env_id"] == task and r["condition"] == label),
                          key=lambda r: r["seed"])  # fmt: skip
            if not runs:
                continue
            results = [read_result(cfg.out_dir, bc_key(BASELINE, task, r["seed"], kind)) for r in runs]
            out.append({"task": task.split("/")[-1], "features": kind, "seeds": [r["seed"] for r in runs],
                        "success": [r["best"] for r in runs], "seconds": [round(x["seconds"], 1) for x in results],
                        "cache_mib": round(results[0]["results"][0]["features"]["cache_bytes"] / 2**20, 1),
                        "probe_r2": probe.get((task, label))})  # fmt: skip
    return out


def kind_against_cls(record: dict, kinds: tuple[str, ...]) -> dict[str, dict]:
    """P(kind > CLS) on a random task, with its 95% stratified-bootstrap interval (rliable, as the study's
    P(improve)): each kind's runs against the CLS runs of the same tasks and seeds."""
    from spark_gym.study.stats import suite_intervals

    out = {}
    for kind in kinds:
        if kind == "cls":
            continue
        label = row_label(BASELINE, kind)
        runs = [dict(r, condition=kind) if r["condition"] == label else r for r in record["runs"]
                if r["condition"] in (BASELINE, label)]  # fmt: skip
        row = suite_intervals(runs, "best")[kind]
        out[kind] = {"p": row["p_improve"], "ci": row["p_improve_ci"], "runs": row["runs"]}
    return out


def table(found: list[dict]) -> str:
    lines = ["| task | features | success % per seed (best) | mean | probe R² | BC s per run (median) | cache MiB |",
             "|---|---|---|---|---|---|---|"]  # fmt: skip
    for row in found:
        success = [100 * s for s in row["success"]]
        r2 = "–" if row["probe_r2"] is None else f"{row['probe_r2']:.3f}"
        lines.append(f"| {row['task']} | {row['features']} | {', '.join(f'{s:.0f}' for s in success)} | "
                     f"{statistics.mean(success):.1f} | {r2} | {statistics.median(row['seconds']):.0f} | "
                     f"{row['cache_mib']} |")  # fmt: skip
    return "\n".join(lines) + "\n"


def against_cls(compared: dict[str, dict]) -> str:
    return "".join(f"\nP({kind} > cls) on a random task, best over training: {c['p']:.2f} [{c['ci'][0]:.2f}, "
                   f"{c['ci'][1]:.2f}] (95% stratified bootstrap over {c['runs']} (task, seed) runs)\n"
                   for kind, c in compared.items())  # fmt: skip


def publish(args: Args, cfg: StudyConfig, record: dict, complete: bool) -> None:
    """Write the JSON and the Markdown: the per-task table, then the study's own tables (IQM, CIs, probe)."""
    found = rows(cfg, record)
    state = "" if complete else f" (partial: {len(cfg.tasks)} of {len(args.tasks)} tasks so far; a rerun continues)"
    header = (f"# CLS vs token features, {args.encoder} frozen, cpu-quick BC protocol{state}\n\n"
              f"`python benchmarks/bc_features.py`: {len(cfg.tasks)} Meta-World tasks x seeds "
              f"{list(cfg.seeds or ())}; `tokens:4x4` goes through the conv neck (eai-vc's 2048-wide compression). "
              "BC seconds per run are training and evaluation, measured with one torch thread; runs beside other "
              "jobs take longer, so they are indicative.\n")  # fmt: skip
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    compared = kind_against_cls(record, cfg.features)
    out.write_text(json.dumps({"benchmark": "bc_features", "complete": complete, "rows": found,
                               "against_cls": compared, "record": record}, indent=1))  # fmt: skip
    out.with_suffix(".md").write_text(header + "\n" + table(found) + against_cls(compared) + "\n" +
                                      results_markdown(record))  # fmt: skip
    print(f"wrote {out} and {out.with_suffix('.md')}")


def main(args: Args) -> dict:
    cfg = replace(profile_config("cpu-quick", args.encoder, Path(args.out_dir)), conditions=(BASELINE,),
                  features=tuple(args.features), tasks=tuple(args.tasks), out_dir=args.out_dir,
                  threads=args.threads)  # fmt: skip
    if args.seeds:
        cfg = replace(cfg, seeds=tuple(args.seeds))
    tasks = tuple(cfg.tasks)
    for done in range(1, len(tasks) + 1):  # one task at a time, published after each: a stopped run keeps its rows
        part = replace(cfg, tasks=tasks[:done])
        record = run_study(part)
        publish(args, part, record, complete=done == len(tasks))
    print_tables(record, title=f"BC on {args.encoder} (frozen): {' vs '.join(args.features)}")
    return record


if __name__ == "__main__":
    main(tyro.cli(Args))
