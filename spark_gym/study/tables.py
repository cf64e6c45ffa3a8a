"""Study results in the paper's format: per-task success (or DMC score) for each condition, the average, and the
gain over the frozen baseline (Tables 1-3; Table 6 for the post-training recipes), as markdown and bar plots.

A results file is JSON: ``{"meta": {...}, "runs": [row, ...], "probe": [...]}``, one row per BC training seed:
``{"suite", "env_id", "condition", "seed", "metric", "best", "final"}`` (best over the online evaluations and the
last one, as fractions; DMC scores in [0, 1]).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..plotting import subplots
from .labels import BASELINE, baseline_of, kind_of, row_label  # noqa: F401  (BASELINE, row_label: used by callers)
from .stats import interval_table

STATS = ("best", "final")


def load_results(path: str | Path) -> dict[str, Any]:
    """Read a results file; ``ValueError`` naming what is missing when it is not one."""
    record = json.loads(Path(path).read_text())
    if not isinstance(record, dict) or not isinstance(record.get("runs"), list):
        raise ValueError(f"{str(path)!r} is not a study results file (no 'runs' list)")
    return record


def _short(env_id: str) -> str:
    name = env_id.split("/")[-1]
    for prefix in ("Metaworld-", "Kitchen-", "DMC-"):
        name = name.removeprefix(prefix)
    return name.removesuffix("-v0")


def ordered(values: Sequence[str]) -> list[str]:
    """Unique values in first-seen order."""
    return list(dict.fromkeys(values))


def aggregate(runs: Sequence[dict[str, Any]], stat: str = "best") -> dict[tuple[str, str], tuple[float, float, int]]:
    """{(condition, env_id): (mean, population std, seeds)} of ``stat`` over seeds."""
    if stat not in STATS:
        raise ValueError(f"stat={stat!r} is unknown; use one of {STATS}")
    groups: dict[tuple[str, str], list[float]] = {}
    for row in runs:
        groups.setdefault((row["condition"], row["env_id"]), []).append(float(row[stat]))
    return {key: (float(np.mean(v)), float(np.std(v)), len(v)) for key, v in groups.items()}


def _scale(metric: str) -> float:
    return 1.0 if metric == "score" else 100.0


def suite_table(runs: Sequence[dict[str, Any]], suite: str, stat: str = "best") -> str:
    """A markdown table for one suite: a row per condition (mean +- std over seeds), the average over tasks, and a
    ``gain`` row per post-trained condition (its per-task mean minus the baseline's), as in the paper."""
    rows = [r for r in runs if r["suite"] == suite]
    if not rows:
        raise ValueError(f"no runs for suite {suite!r}")
    metric = rows[0]["metric"]
    scale = _scale(metric)
    tasks = ordered([r["env_id"] for r in rows])
    conditions = ordered([r["condition"] for r in rows])
    stats = aggregate(rows, stat)
    unit = "normalised score" if metric == "score" else f"success % ({metric})"
    lines = [
        f"**{suite}**: {unit}, {stat} over training, mean ± std over seeds",
        "",
        "| method | " + " | ".join(_short(t) for t in tasks) + " | average |",
        "|---|" + "---|" * (len(tasks) + 1),
    ]
    means: dict[str, list[float]] = {}
    for condition in conditions:
        cells, values = [], []
        for task in tasks:
            if (condition, task) in stats:
                mean, std, _ = stats[(condition, task)]
                cells.append(f"{_fmt(mean * scale, metric)} ± {_fmt(std * scale, metric)}")
                values.append(mean * scale)
            else:
                cells.append("–")
                values.append(math.nan)
        means[condition] = values
        lines.append(f"| {condition} | " + " | ".join(cells) + f" | {_fmt(_nanmean(values), metric)} |")
        base = baseline_of(condition)
        if condition != base and base in means:
            gains = [v - b for v, b in zip(values, means[base], strict=True)]
            lines.append(
                f"| gain ({condition}) | "
                + " | ".join(_signed(g, metric) for g in gains)
                + f" | {_signed(_nanmean(values) - _nanmean(means[base]), metric)} |"
            )
    return "\n".join(lines)


def _nanmean(values: Sequence[float]) -> float:
    finite = [v for v in values if not math.isnan(v)]
    return float(np.mean(finite)) if finite else math.nan


def _fmt(value: float, metric: str) -> str:
    if math.isnan(value):
        return "–"
    return f"{value:.3f}" if metric == "score" else f"{value:.1f}"


def _signed(value: float, metric: str) -> str:
    if math.isnan(value):
        return "–"
    return f"{'+' if value >= 0 else '−'} {_fmt(abs(value), metric)}"


def results_markdown(record: dict[str, Any], stats: Sequence[str] | None = None) -> str:
    """Every suite's table for each statistic (default: best and final; best only when every run was evaluated
    once, so that best = final), each followed by its IQM / confidence-interval table when the record holds
    ``intervals`` (``stats.record_intervals``), then the probe table when the record has one."""
    runs = record["runs"]
    parts = []
    if stats is None:
        single = all(len(r.get("curve", [None, None])) <= 1 for r in runs)
        stats = ("best",) if single else STATS
        if single:
            parts.append("One online evaluation, at the end of training: best = final.")
    intervals = record.get("intervals") or {}
    for stat in stats:
        for suite in ordered([r["suite"] for r in runs]):
            parts.append(suite_table(runs, suite, stat))
            if stat in intervals.get(suite, {}):
                metric = next(r["metric"] for r in runs if r["suite"] == suite)
                parts.append(interval_table(intervals[suite][stat], suite, stat, _scale(metric)))
    if record.get("probe"):
        parts.append(probe_markdown(record["probe"]))
    return "\n\n".join(parts) + "\n"


def probe_markdown(probe: Sequence[dict[str, Any]]) -> str:
    """Held-out ridge R^2 per task (columns) and condition (rows)."""
    tasks = ordered([p["env_id"] for p in probe])
    conditions = ordered([p["condition"] for p in probe])
    r2 = {(p["condition"], p["env_id"]): p["r2"] for p in probe}
    # A row labelled with a feature kind ("baseline (tokens:4x4)") was probed on that kind, the others on CLS.
    labelled = any(kind_of(c) != "cls" for c in conditions)
    kinds = "each row's features (CLS unless the row names a kind)" if labelled else "CLS features"
    lines = [
        f"**Representation probe**: ridge R² from {kinds} to the true state, held-out episodes",
        "",
        "| method | " + " | ".join(_short(t) for t in tasks) + " | average |",
        "|---|" + "---|" * (len(tasks) + 1),
    ]
    for condition in conditions:
        values = [r2.get((condition, t), math.nan) for t in tasks]
        cells = ["–" if math.isnan(v) else f"{v:.3f}" for v in values]
        lines.append(f"| {condition} | " + " | ".join(cells) + f" | {_nanmean(values):.3f} |")
    return "\n".join(lines)


def bar_plot(record: dict[str, Any], path: str | Path, stat: str = "best") -> Path | None:
    """Grouped bars per task (one colour per condition, error bars = std over seeds), a panel per suite; ``None``
    without matplotlib."""
    runs = record["runs"]
    suites = ordered([r["suite"] for r in runs])
    made = subplots(len(suites), figsize=(1.2 + 2.2 * max(3, _max_tasks(runs)), 3.6))
    if made is None:
        return None
    fig, axes = made
    for ax, suite in zip(axes[0], suites, strict=True):
        rows = [r for r in runs if r["suite"] == suite]
        tasks = ordered([r["env_id"] for r in rows])
        conditions = ordered([r["condition"] for r in rows])
        stats = aggregate(rows, stat)
        scale = _scale(rows[0]["metric"])
        width = 0.8 / len(conditions)
        x = np.arange(len(tasks) + 1)
        for j, condition in enumerate(conditions):
            means = [stats.get((condition, t), (math.nan, 0, 0))[0] * scale for t in tasks]
            stds = [stats.get((condition, t), (0, 0, 0))[1] * scale for t in tasks]
            ax.bar(x + (j - (len(conditions) - 1) / 2) * width, [*means, _nanmean(means)], width,
                   yerr=[*stds, 0.0], capsize=2, label=condition)  # fmt: skip
        ax.set_xticks(x, [_short(t) for t in tasks] + ["average"], rotation=20, fontsize=8)
        ax.set_ylabel("score" if scale == 1.0 else f"success % ({stat})")
        ax.set_title(suite, fontsize=10)
        ax.legend(fontsize=7)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path


def _max_tasks(runs: Sequence[dict[str, Any]]) -> int:
    return max(
        len(ordered([r["env_id"] for r in runs if r["suite"] == s])) for s in ordered([r["suite"] for r in runs])
    )


def tables_title(record: dict[str, Any]) -> str:
    """The heading of a study's terminal tables: ``<encoder>: baseline vs post-trained (best over training)``."""
    return f"{record['meta']['config']['encoder']}: baseline vs post-trained (best over training)"


def format_tables(record: dict[str, Any], stat: str = "best", title: str = "") -> Any:
    """The suite tables of ``stat`` (and the probe) as one rich renderable: a rule with ``title`` (none when empty),
    then the markdown tables."""
    from rich.console import Group
    from rich.markdown import Markdown
    from rich.rule import Rule

    tables = Markdown(results_markdown(record, stats=(stat,)))
    return Group(Rule(title), tables) if title else tables


def print_tables(record: dict[str, Any], stat: str = "best", title: str = "") -> None:
    """Print :func:`format_tables` to the terminal, at least 140 columns wide; for command lines (library
    functions return records and leave printing to them)."""
    from rich.console import Console

    Console(width=max(Console().width, 140)).print(format_tables(record, stat, title))
