"""Run the throughput benchmarks and write one summary: each measured ratio against its target.

Benchmarks (each also runs alone; see its docstring): ``wrapper_overhead.py`` (wrapped step / (env step + encoder
forward), target <= 1.03), ``envs_render.py`` (fast vs full rendering, target >= 4x for Meta-World and Kitchen),
``bc_speed.py`` (cached features vs encoding every minibatch, target >= 20x), ``trainer_throughput.py`` (SPARK step
pairs/s and step over the sum of its parts; recorded, no target). ``--no-run`` only rebuilds the summary from the
JSON files there.

Writes ``benchmarks/results/summary.md`` and ``summary.json``. Run: ``python benchmarks/run_all.py``.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import tyro

HERE = Path(__file__).parent
RESULTS = HERE / "results"


@dataclass
class Check:
    """One measured quantity against its target (``None``: recorded only)."""

    benchmark: str
    quantity: str
    value: float
    target: str | None
    ok: bool | None
    detail: str = ""


def _wrapper(record: dict[str, Any]) -> list[Check]:
    rows = record["results"]
    worst = max(rows, key=lambda r: r["ratio"])
    return [
        Check(
            "wrapper_overhead",
            f"wrapped / (env + encoder), {r['case']} {r['dtype']}",
            r["ratio"],
            "<= 1.03",
            r["ratio"] <= 1.03,
        )
        for r in rows
    ] + [
        Check(
            "wrapper_overhead",
            "worst case",
            worst["ratio"],
            "<= 1.03",
            worst["ratio"] <= 1.03,
            f"{worst['case']} {worst['dtype']}",
        )
    ]


def _render(record: dict[str, Any]) -> list[Check]:
    checks = []
    for r in record["results"]:
        # The target is for the suites whose full look is expensive (shadows, reflections); DMC's is recorded.
        targeted = "DMC-" not in r["env_id"]
        checks.append(Check("envs_render", f"full / fast ms per step, {r['env_id'].split('/')[-1]} {r['size']} px",
                            r["speedup"], ">= 4" if targeted else None, r["speedup"] >= 4 if targeted else None,
                            f"fast {r['fast_ms']:.1f} ms, full {r['full_ms']:.1f} ms"))  # fmt: skip
    return checks


def _bc(record: dict[str, Any]) -> list[Check]:
    checks = []
    for r in record["results"]:
        checks.append(Check("bc_speed", f"encoded / cached ms per step, {r['encoder']} {r['image_size']} px",
                            r["step_ratio"], ">= 20", r["step_ratio"] >= 20,
                            f"{r['encoded_step_ms']:.0f} vs {r['cached_step_ms']:.1f} ms"))  # fmt: skip
        checks.append(Check("bc_speed", f"{r['protocol_steps']}-step protocol incl. caching", r["protocol_ratio"],
                            ">= 20", r["protocol_ratio"] >= 20,
                            f"{r['protocol_encoded_s']:.0f} vs {r['protocol_cached_s']:.0f} s"))  # fmt: skip
    return checks


def _trainer(record: dict[str, Any]) -> list[Check]:
    return [
        Check(
            "trainer_throughput",
            f"pairs/s, {r['encoder']} {r['precision']} batch {r['batch']}",
            r["pairs_per_s"],
            None,
            None,
            f"step / sum of parts {r['step_over_parts']:.2f}, peak RSS {r['peak_rss_mb']:.0f} MB",
        )
        for r in record["results"]
    ]


@dataclass
class Benchmark:
    name: str
    args: list[str]
    summarise: Callable[[dict[str, Any]], list[Check]]

    @property
    def json(self) -> Path:
        return RESULTS / f"{self.name}.json"


BENCHMARKS = [
    Benchmark("wrapper_overhead", [], _wrapper),
    Benchmark("envs_render", [], _render),
    Benchmark("bc_speed", ["--threads", "1"], _bc),
    Benchmark("trainer_throughput", [], _trainer),
]


@dataclass
class Args:
    run: bool = True
    """Run the benchmarks (minutes each); ``--no-run`` summarises the JSON files already in benchmarks/results/."""
    only: list[str] = field(default_factory=list)
    """Run only these (names as above); the summary still covers every JSON file present."""
    out: str = str(RESULTS / "summary.md")


def when_written(path: Path) -> str:
    """The commit date of ``path`` when it is committed unchanged (a clone's file times are checkout times), else
    its modification time."""
    try:
        changed = subprocess.run(["git", "status", "--porcelain", "--", path.name], cwd=path.parent,
                                 capture_output=True, text=True, check=True).stdout.strip()  # fmt: skip
        date = subprocess.run(["git", "log", "-1", "--format=%cd", "--date=format:%Y-%m-%d %H:%M", "--", path.name],
                              cwd=path.parent, capture_output=True, text=True, check=True).stdout.strip()  # fmt: skip
        if date and not changed:
            return f"{date} (committed)"
    except (OSError, subprocess.CalledProcessError):
        pass
    stamp = datetime.fromtimestamp(path.stat().st_mtime, timezone.utc)
    return stamp.strftime("%Y-%m-%d %H:%M UTC")


def main(args: Args) -> list[Check]:
    unknown = sorted(set(args.only) - {b.name for b in BENCHMARKS})
    if unknown:
        raise SystemExit(f"unknown benchmark(s) {unknown}; choose from {[b.name for b in BENCHMARKS]}")
    timings: dict[str, float] = {}
    if args.run:
        for bench in BENCHMARKS:
            if args.only and bench.name not in args.only:
                continue
            print(f"== {bench.name} {' '.join(bench.args)}", flush=True)
            start = time.perf_counter()
            subprocess.run([sys.executable, str(HERE / f"{bench.name}.py"), *bench.args], check=True)
            timings[bench.name] = time.perf_counter() - start
    checks: list[Check] = []
    measured: dict[str, str] = {}
    for bench in BENCHMARKS:
        if bench.json.exists():
            checks += bench.summarise(json.loads(bench.json.read_text()))
            measured[bench.name] = when_written(bench.json)
    write_summary(checks, measured, timings, Path(args.out))
    return checks


def write_summary(checks: list[Check], measured: dict[str, str], timings: dict[str, float], out: Path) -> None:
    """summary.md (a table per benchmark, a verdict line) and summary.json beside it."""
    from rich.console import Console
    from rich.table import Table

    failed = [c for c in checks if c.ok is False]
    lines = [
        "# Throughput summary",
        "",
        f"{sum(c.ok is True for c in checks)} of {sum(c.ok is not None for c in checks)} targets met"
        + (f"; missed: {', '.join(c.quantity for c in failed)}" if failed else "")
        + ". Written by `python benchmarks/run_all.py`; each row comes from that benchmark's JSON.",
        "",
        "| benchmark | quantity | value | target | met | detail |",
        "|---|---|---|---|---|---|",
    ]
    table = Table(title="spark-gym throughput summary")
    for column in ("benchmark", "quantity", "value", "target", "met", "detail"):
        table.add_column(column)
    for c in checks:
        met = "" if c.ok is None else ("yes" if c.ok else "**no**")
        cells = [
            c.benchmark,
            c.quantity,
            f"{c.value:.3f}" if abs(c.value) < 10 else f"{c.value:.1f}",
            c.target or "recorded",
            met,
            c.detail,
        ]
        lines.append("| " + " | ".join(cells) + " |")
        table.add_row(*[cell.replace("**", "") for cell in cells])
    lines += ["", "Measured: " + "; ".join(f"{k} {v}" for k, v in measured.items()) + "."]
    if timings:
        lines.append("Run times: " + "; ".join(f"{k} {v:.0f} s" for k, v in timings.items()) + ".")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines) + "\n")
    out.with_suffix(".json").write_text(
        json.dumps({"checks": [c.__dict__ for c in checks], "measured": measured, "run_s": timings}, indent=1)
    )
    Console(width=180).print(table)
    print(f"wrote {out} and {out.with_suffix('.json')}")


if __name__ == "__main__":
    main(tyro.cli(Args))
