"""Study tables and plots on a small synthetic results file: the numbers in the markdown against hand computations,
gain rows, DMC scores, the probe table, a bar plot that opens, and a results file that is not one."""

from __future__ import annotations

import json

import numpy as np
import pytest

from spark_gym.study.tables import aggregate, bar_plot, load_results, results_markdown, suite_table

MW = "SparkGym/Metaworld-{}-v0"


def row(task: str, condition: str, seed: int, best: float, final: float, suite="Meta-World", metric="success_last"):
    return {"suite": suite, "env_id": task, "condition": condition, "seed": seed, "metric": metric,
            "best": best, "final": final}  # fmt: skip


@pytest.fixture
def record() -> dict:
    runs = []
    values = {  # (condition, task): best per seed
        ("baseline", "drawer-open"): [0.2, 0.4],
        ("baseline", "hammer"): [0.0, 0.1],
        ("spark", "drawer-open"): [0.6, 0.8],
        ("spark", "hammer"): [0.3, 0.1],
    }
    for (condition, task), bests in values.items():
        for seed, best in zip((100, 200), bests, strict=True):
            runs.append(row(MW.format(task), condition, seed, best, best / 2))
    runs += [row("SparkGym/DMC-walker-stand-v0", c, 0, s, s, "DeepMind Control", "score")
             for c, s in (("baseline", 0.5), ("spark", 0.625))]  # fmt: skip
    probe = [
        {"condition": "baseline", "env_id": MW.format("drawer-open"), "r2": 0.25},
        {"condition": "spark", "env_id": MW.format("drawer-open"), "r2": 0.5},
    ]
    return {"meta": {}, "runs": runs, "probe": probe}


def test_aggregate_is_mean_and_population_std(record):
    stats = aggregate(record["runs"], "best")
    mean, std, seeds = stats[("baseline", MW.format("drawer-open"))]
    assert (mean, std, seeds) == (pytest.approx(0.3), pytest.approx(0.1), 2)
    assert aggregate(record["runs"], "final")[("spark", MW.format("drawer-open"))][0] == pytest.approx(0.35)
    with pytest.raises(ValueError, match="stat"):
        aggregate(record["runs"], "median")


def test_suite_table_in_the_papers_format(record):
    lines = suite_table(record["runs"], "Meta-World").splitlines()
    assert lines[2] == "| method | drawer-open | hammer | average |"
    assert lines[4] == "| baseline | 30.0 ± 10.0 | 5.0 ± 5.0 | 17.5 |"
    assert lines[5] == "| spark | 70.0 ± 10.0 | 20.0 ± 10.0 | 45.0 |"
    assert lines[6] == "| gain (spark) | + 40.0 | + 15.0 | + 27.5 |"
    dmc = suite_table(record["runs"], "DeepMind Control").splitlines()
    assert dmc[4] == "| baseline | 0.500 ± 0.000 | 0.500 |" and dmc[6] == "| gain (spark) | + 0.125 | + 0.125 |"
    with pytest.raises(ValueError, match="no runs"):
        suite_table(record["runs"], "Kitchen")


def test_markdown_holds_both_statistics_and_the_probe(record):
    text = results_markdown(record)
    assert text.count("**Meta-World**") == 2 and "best over training" in text and "final over training" in text
    assert "| spark | 35.0 ± 5.0 | 10.0 ± 5.0 | 22.5 |" in text  # finals are half the bests
    assert "| baseline | 0.250 | 0.250 |" in text and "| spark | 0.500 | 0.500 |" in text


def test_negative_gains_and_missing_cells(record):
    runs = record["runs"] + [row(MW.format("hammer"), "mae", 1, 0.0, 0.0)]
    lines = suite_table(runs, "Meta-World").splitlines()
    assert "| mae | – | 0.0 ± 0.0 | 0.0 |" in lines
    assert "| gain (mae) | – | − 5.0 | − 17.5 |" in lines


def test_bar_plot_writes_an_image_that_opens(record, tmp_path):
    import matplotlib
    import matplotlib.image

    backend = matplotlib.get_backend()
    matplotlib.use("svg")  # a notebook's or a GUI user's backend: plotting a result must not switch it
    try:
        path = bar_plot(record, tmp_path / "plots" / "bars.png")
        assert matplotlib.get_backend() == "svg"
    finally:
        matplotlib.use(backend)
    image = matplotlib.image.imread(path)
    assert image.ndim == 3 and image.shape[0] > 100 and image.shape[1] > 300
    assert np.std(image[..., :3]) > 0.01  # something is drawn


def test_load_results_rejects_other_files(record, tmp_path):
    good = tmp_path / "results.json"
    good.write_text(json.dumps(record))
    assert load_results(good)["runs"] == record["runs"]
    bad = tmp_path / "other.json"
    bad.write_text(json.dumps({"benchmark": "bc_speed"}))
    with pytest.raises(ValueError, match="not a study results file"):
        load_results(bad)


def test_a_single_evaluation_gives_one_table(record):
    for run in record["runs"]:
        run["curve"] = [{"epoch": 30, "success_last": run["best"]}]
    text = results_markdown(record)
    assert "best = final" in text and "final over training" not in text and text.count("**Meta-World**") == 1


def test_terminal_tables_are_rendered_for_command_lines_to_print(record, capsys):
    import io

    from rich.console import Console

    from spark_gym.study.tables import format_tables, tables_title

    record["meta"] = {"config": {"encoder": "vit-mini-sim"}}
    assert tables_title(record) == "vit-mini-sim: baseline vs post-trained (best over training)"
    screen = Console(file=io.StringIO(), width=160)
    screen.print(format_tables(record, title=tables_title(record)))
    text = screen.file.getvalue()
    assert "vit-mini-sim: baseline vs post-trained" in text and "gain (spark)" in text and "Representation" in text
    assert capsys.readouterr().out == ""  # formatting prints nothing itself


def test_a_feature_kind_is_compared_with_its_own_baseline():
    # baseline 50 / 80 (tokens), spark (tokens) 90: its gain is +10 over the token baseline, not +40 over CLS.
    runs = [row(MW.format("hammer"), c, 1, b, b) for c, b in
            (("baseline", 0.5), ("baseline (tokens:4x4)", 0.8), ("spark (tokens:4x4)", 0.9))]  # fmt: skip
    lines = suite_table(runs, "Meta-World").splitlines()
    assert "| gain (spark (tokens:4x4)) | + 10.0 | + 10.0 |" in lines
    assert not any(line.startswith("| gain (baseline (tokens:4x4))") for line in lines)
