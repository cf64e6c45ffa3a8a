"""IQM, stratified-bootstrap intervals and the probability of improvement (rliable) against independent
computations: scipy's trimmed mean, a hand count of P(X > Y), and the collapse of a seed-stratified bootstrap when
seeds do not vary within a task."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats as scipy_stats

from spark_gym.study.stats import interval_table, record_intervals, score_matrices, suite_intervals
from spark_gym.study.tables import results_markdown


def runs_from(matrices: dict[str, np.ndarray], seeds=(100, 200, 300, 400)) -> list[dict]:
    rows = []
    for condition, matrix in matrices.items():
        for i, seed in enumerate(seeds[: matrix.shape[0]]):
            for j in range(matrix.shape[1]):
                rows.append({"suite": "Meta-World", "env_id": f"SparkGym/Metaworld-t{j}-v0", "condition": condition,
                             "seed": seed, "metric": "success_final", "best": float(matrix[i, j]),
                             "final": float(matrix[i, j])})  # fmt: skip
    return rows


def test_iqm_and_mean_match_independent_computations_and_intervals_hold_them():
    rng = np.random.default_rng(0)
    base = rng.uniform(0, 1, (4, 5))
    runs = runs_from({"baseline": base, "spark": np.clip(base + 0.1, 0, 1)})
    out = suite_intervals(runs, reps=500)
    for condition, matrix in score_matrices(runs).items():
        row = out[condition]
        assert row["iqm"] == pytest.approx(scipy_stats.trim_mean(matrix.reshape(-1), 0.25))
        assert row["mean"] == pytest.approx(matrix.mean())
        assert row["iqm_ci"][0] <= row["iqm"] <= row["iqm_ci"][1]
        assert matrix.min() <= row["mean_ci"][0] < row["mean_ci"][1] <= matrix.max()
        assert row["runs"] == 20
    assert "p_improve" not in out["baseline"] and 0 <= out["spark"]["p_improve_ci"][0] <= out["spark"]["p_improve"]


def test_probability_of_improvement_by_hand():
    # task 0: spark seeds {0.6, 0.2} vs baseline {0.4, 0.4}: P(X > Y) = 2/4 wins; task 1: ties everywhere -> 0.5
    spark = np.array([[0.6, 0.5], [0.2, 0.5]])
    baseline = np.array([[0.4, 0.5], [0.4, 0.5]])
    out = suite_intervals(runs_from({"baseline": baseline, "spark": spark}), reps=200)
    assert out["spark"]["p_improve"] == pytest.approx((0.5 + 0.5) / 2)
    dominant = suite_intervals(runs_from({"baseline": baseline, "spark": baseline + 0.3}), reps=200)
    assert dominant["spark"]["p_improve"] == 1.0 and dominant["spark"]["p_improve_ci"] == [1.0, 1.0]


def test_the_bootstrap_resamples_seeds_within_tasks():
    # Every seed equal within a task: a seed-stratified bootstrap has nothing to resample (a task bootstrap would).
    flat = np.tile(np.array([[0.1, 0.5, 0.9]]), (3, 1))
    out = suite_intervals(runs_from({"baseline": flat}), reps=300)
    assert out["baseline"]["mean_ci"] == pytest.approx([flat.mean(), flat.mean()])


def test_missing_runs_are_named():
    runs = runs_from({"baseline": np.zeros((2, 2)), "spark": np.ones((2, 2))})
    runs = [r for r in runs if not (r["condition"] == "spark" and r["seed"] == 200)]
    with pytest.raises(ValueError, match=r"condition 'spark' has no run for \(task, seed\)"):
        score_matrices(runs)


def test_markdown_carries_the_interval_table():
    record = {"runs": runs_from({"baseline": np.full((2, 2), 0.5), "spark": np.full((2, 2), 0.75)})}
    record["intervals"] = record_intervals(record)
    text = results_markdown(record, stats=("best",))
    assert "| spark | 75.0 [75.0, 75.0] | 75.0 [75.0, 75.0] | 1.00 [1.00, 1.00] |" in text
    assert "95% stratified bootstrap CIs" in text
    table = interval_table(record["intervals"]["Meta-World"]["best"], "Meta-World", "best", 100.0)
    assert table.splitlines()[-2].startswith("| baseline | 50.0 [50.0, 50.0]")


def test_p_improve_of_a_feature_kind_is_against_its_own_baseline():
    low, high = np.full((2, 2), 0.2), np.full((2, 2), 0.8)
    runs = runs_from({"baseline": low, "baseline (mean)": high, "spark (mean)": high - 0.1, "spark": low + 0.1})
    out = suite_intervals(runs, reps=200)
    assert out["spark"]["p_improve"] == 1.0  # 0.3 over the CLS baseline's 0.2
    assert out["spark (mean)"]["p_improve"] == 0.0  # 0.7 under its own kind's 0.8 (over CLS it would be 1.0)
    assert "p_improve" not in out["baseline (mean)"] and "p_improve" not in out["baseline"]
