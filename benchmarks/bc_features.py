"""CLS against pooled patch tokens for one encoder: the cpu-quick BC protocol (5 Meta-World tasks, 3 seeds) on the
frozen shipped encoder with ``features="cls"`` and ``features="tokens:4x4"`` (a conv neck, CortexBench's
compression layer), the probe per kind, success and wall time side by side.

Run: ``python benchmarks/bc_features.py`` (a rerun continues where it stopped; ``--help`` for options). Writes
``benchmarks/results/bc_features.{md,json}``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path

import tyro
from paper import METAWORLD, profile_config

from spark_gym.study import run_study
from spark_gym.study.config import row_label
from spark_gym.study.tables import print_tables, results_markdown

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


def wall_times(record: dict, features: tuple[str, ...]) -> dict[str, float]:
    """BC seconds per feature kind, summed over tasks and seeds (this run's tasks only)."""
    timings = record["meta"]["timings_s"]
    out = {}
    for kind in features:
        prefix = f"bc_{row_label('baseline', kind)}_"
        out[kind] = round(sum(v for k, v in timings.items() if k.startswith(prefix)), 1)
    return out


def main(args: Args) -> dict:
    cfg = replace(profile_config("cpu-quick", args.encoder, Path(args.out_dir)), conditions=("baseline",),
                  features=tuple(args.features), tasks=tuple(args.tasks), out_dir=args.out_dir,
                  threads=args.threads)  # fmt: skip
    if args.seeds:
        cfg = replace(cfg, seeds=tuple(args.seeds))
    record = run_study(cfg)
    print_tables(record, title=f"BC on {args.encoder} (frozen): {' vs '.join(args.features)}")
    seconds = wall_times(record, tuple(args.features))
    header = (f"# CLS vs token features, {args.encoder} frozen, cpu-quick BC protocol\n\n"
              f"{len(cfg.tasks)} Meta-World tasks x seeds {list(cfg.seeds or ())}; BC wall time (training and "
              "evaluation, summed over tasks and seeds; 0 for tasks reused from an earlier run): "
              + ", ".join(f"{k} {v:.0f} s" for k, v in seconds.items()) + ".\n")  # fmt: skip
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"benchmark": "bc_features", "bc_seconds": seconds, "record": record}, indent=1))
    out.with_suffix(".md").write_text(header + "\n" + results_markdown(record))
    print(f"wrote {out} and {out.with_suffix('.md')}")
    return record


if __name__ == "__main__":
    main(tyro.cli(Args))
