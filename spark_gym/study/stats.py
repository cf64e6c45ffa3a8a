"""Statistics that can carry a claim (Agarwal et al. 2021, "Deep RL at the edge of the statistical precipice"),
through ``rliable``: per condition the interquartile mean (IQM) and mean over all (task, seed) runs with 95%
stratified-bootstrap confidence intervals (seeds resampled within each task), and the probability that a condition
improves on the baseline, P(X > Y), with its interval.

The score matrix of a condition is (seeds, tasks): seed row i holds the i-th seed of every task, so conditions must
share their seeds and tasks (a study's do). Success rates enter as fractions and DMC scores as they are; suites are
not mixed in one matrix.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..errors import require
from .labels import BASELINE, baseline_of

__all__ = ["CONFIDENCE", "interval_table", "record_intervals", "score_matrices", "suite_intervals"]

CONFIDENCE = 0.95
REPS = 2000
"""Bootstrap resamples; rliable's default is 50,000, which takes minutes for a table and moves the interval ends
by less than the third decimal here."""


def score_matrices(runs: Sequence[dict[str, Any]], stat: str = "best") -> dict[str, np.ndarray]:
    """{condition: float (seeds, tasks)} of ``stat`` for one suite's runs, seeds and tasks in first-seen order.

    Raises:
        ValueError: a condition lacks a (task, seed) run another condition has.
    """
    tasks = list(dict.fromkeys(r["env_id"] for r in runs))
    seeds = list(dict.fromkeys(r["seed"] for r in runs))
    conditions = list(dict.fromkeys(r["condition"] for r in runs))
    cells = {(r["condition"], r["env_id"], r["seed"]): float(r[stat]) for r in runs}
    matrices = {}
    for condition in conditions:
        missing = [(t, s) for t in tasks for s in seeds if (condition, t, s) not in cells]
        if missing:
            raise ValueError(
                f"condition {condition!r} has no run for (task, seed) {missing[0]} (and {len(missing) - 1} more); "
                "the interval estimates need every condition on the same tasks and seeds"
            )
        matrices[condition] = np.array([[cells[(condition, t, s)] for t in tasks] for s in seeds])
    return matrices


def suite_intervals(
    runs: Sequence[dict[str, Any]], stat: str = "best", baseline: str = "baseline", *, reps: int = REPS, seed: int = 0
) -> dict[str, dict[str, Any]]:
    """IQM, mean and P(condition > baseline), each with its 95% stratified-bootstrap interval.

    Args:
        runs: one suite's rows (``suite``, ``env_id``, ``condition``, ``seed``, ``best``, ``final``).
        stat: ``best`` or ``final``.
        baseline: the condition the others are compared with.
        reps: bootstrap resamples.
        seed: the bootstrap's random state.

    Returns:
        {condition: {"iqm": x, "iqm_ci": [lo, hi], "mean": x, "mean_ci": [lo, hi], "runs": n, and for
        non-baseline conditions "p_improve": x, "p_improve_ci": [lo, hi]}}, values in the runs' units.
    """
    require("rliable", "stats")
    from rliable import library, metrics

    matrices = score_matrices(runs, stat)

    def aggregate(scores: np.ndarray) -> np.ndarray:
        return np.array([metrics.aggregate_iqm(scores), metrics.aggregate_mean(scores)])

    # rliable resamples with np.random's global state unless given one: a fixed RandomState keeps tables stable
    # (arch, underneath, warns that it prefers a Generator; rliable 1.2 passes a RandomState through).
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="random_state is deprecated", category=FutureWarning)
        point, interval = library.get_interval_estimates(
            matrices, aggregate, reps=reps, confidence_interval_size=CONFIDENCE,
            random_state=np.random.RandomState(seed),
        )  # fmt: skip
        # Each row against the baseline of its own feature kind (``spark (tokens:4x4)`` vs ``baseline (tokens:4x4)``).
        bases = {c: baseline if baseline_of(c) == BASELINE else baseline_of(c) for c in matrices}
        pairs = {c: (m, matrices[bases[c]]) for c, m in matrices.items() if c != bases[c] and bases[c] in matrices}
        improve, improve_ci = (
            library.get_interval_estimates(
                pairs, metrics.probability_of_improvement, reps=reps, confidence_interval_size=CONFIDENCE,
                random_state=np.random.RandomState(seed),
            )
            if pairs
            else ({}, {})
        )  # fmt: skip
    out: dict[str, dict[str, Any]] = {}
    for condition, values in point.items():
        ci = interval[condition]
        out[condition] = {
            "iqm": float(values[0]),
            "iqm_ci": [float(ci[0, 0]), float(ci[1, 0])],
            "mean": float(values[1]),
            "mean_ci": [float(ci[0, 1]), float(ci[1, 1])],
            "runs": int(matrices[condition].size),
        }
    for condition, value in improve.items():
        ci = np.asarray(improve_ci[condition]).reshape(-1)
        out[condition]["p_improve"] = float(value)
        out[condition]["p_improve_ci"] = [float(ci[0]), float(ci[1])]
    return out


def interval_table(intervals: dict[str, dict[str, Any]], suite: str, stat: str, scale: float) -> str:
    """A markdown table of :func:`suite_intervals` (values times ``scale``: 100 for success %)."""

    def span(value: float, ci: Sequence[float], digits: int) -> str:
        if math.isnan(value):
            return "–"
        return f"{value * scale:.{digits}f} [{ci[0] * scale:.{digits}f}, {ci[1] * scale:.{digits}f}]"

    digits = 3 if scale == 1.0 else 1
    runs = next(iter(intervals.values()))["runs"] if intervals else 0
    lines = [
        f"**{suite}**: {stat} over training, IQM and mean over all {runs} (task, seed) runs with 95% stratified "
        "bootstrap CIs; P(improve) = P(condition > baseline) on a random task (a feature kind's rows against that "
        "kind's baseline)",
        "",
        "| method | IQM | mean | P(improve over baseline) |",
        "|---|---|---|---|",
    ]
    for condition, row in intervals.items():
        improve = "–"
        if "p_improve" in row:
            lo, hi = row["p_improve_ci"]
            improve = f"{row['p_improve']:.2f} [{lo:.2f}, {hi:.2f}]"
        lines.append(
            f"| {condition} | {span(row['iqm'], row['iqm_ci'], digits)} | {span(row['mean'], row['mean_ci'], digits)} "
            f"| {improve} |"
        )
    return "\n".join(lines)


def record_intervals(record: dict[str, Any], stats: Sequence[str] = ("best", "final")) -> dict[str, Any]:
    """{suite: {stat: suite_intervals(...)}} for a study record's runs; ``{}`` without rliable installed."""
    try:
        require("rliable", "stats")
    except ImportError:
        return {}
    runs = record["runs"]
    out: dict[str, Any] = {}
    for suite in dict.fromkeys(r["suite"] for r in runs):
        rows = [r for r in runs if r["suite"] == suite]
        out[suite] = {stat: suite_intervals(rows, stat) for stat in stats}
    return out
