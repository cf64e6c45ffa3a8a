"""benchmarks/scaling.py's pure parts: the sweep's counts against a hand count, the estimate's basic properties, and
the tables rebuilt from a results file (``--no-measure``). Nothing is timed."""

from __future__ import annotations

import json
import math
import sys
from dataclasses import replace
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))

import scaling  # noqa: E402
import scaling_model as model  # noqa: E402

from spark_gym.study import StudyConfig  # noqa: E402
from spark_gym.study.steps import PostTraining  # noqa: E402

MW, KITCHEN, DMC = "SparkGym/Metaworld-hammer-v0", "SparkGym/Kitchen-light-on-v0", "SparkGym/DMC-walker-walk-v0"
SUITES = {"Meta-World": MW, "Kitchen": KITCHEN, "DMC": DMC}


def small_profile() -> list[StudyConfig]:
    """Encoder a: all three suites, baseline + spark, 2 seeds, 3 episodes per evaluation, 7 post-training steps.
    Encoder b: Kitchen only, three conditions, the preset's 4 seeds and 50 episodes, evaluations every 5000 steps,
    10-step episodes, 2 post-training epochs."""
    a = StudyConfig(tasks=(MW, KITCHEN, DMC), encoder="enc-a", conditions=("baseline", "spark"), preset="paper",
                    seeds=(1, 2), eval_episodes=3, post=PostTraining(steps=7, batch_size=8))  # fmt: skip
    b = StudyConfig(tasks=(KITCHEN,), encoder="enc-b", conditions=("baseline", "spark", "mae"), preset="paper",
                    eval_every=5000, horizon=10, post=PostTraining(epochs=2, batch_size=8))  # fmt: skip
    return [a, b]


def test_sweep_counts_equal_a_hand_count():
    counts = model.sweep_counts(model.plan_sweep(small_profile(), kinetics_clips=100))
    mw, kitchen, dmc = (counts["suites"][s] for s in ("Meta-World", "Kitchen", "DMC"))
    # Meta-World (a only): 2 conditions x 2 seeds, 1 camera; 100 epochs, an evaluation every 5; 500-step episodes.
    assert mw == {"bc_tasks": 4, "bc_runs": 4, "bc_epochs": 400, "bc_optimizer_steps": 4 * 100 * 49,
                  "evaluations": 4 * 20, "eval_rollouts": 4 * 20 * 3, "eval_env_steps": 4 * 20 * 3 * 500,
                  "demo_tasks": 1, "demo_frames": 25 * 501}  # fmt: skip
    # Kitchen: a's 2 x 2 and b's 3 conditions x 4 seeds, 2 cameras each; 20k steps; a: 20 evaluations x 3 episodes
    # x 100 steps (light-on's horizon), b: 4 x 50 x 10. Demos once for both encoders, both cameras.
    assert kitchen == {"bc_tasks": 4 + 12, "bc_runs": 8 + 24, "bc_epochs": 0, "bc_optimizer_steps": 32 * 20_000,
                       "evaluations": 8 * 20 + 24 * 4, "eval_rollouts": 8 * 20 * 3 + 24 * 4 * 50,
                       "eval_env_steps": 8 * 20 * 3 * 100 + 24 * 4 * 50 * 10, "demo_tasks": 1,
                       "demo_frames": 25 * 101 * 2}  # fmt: skip
    # DMC (a only): 100 demos of 1000 steps, batch 256: 391 steps per epoch.
    assert dmc == {"bc_tasks": 4, "bc_runs": 4, "bc_epochs": 400, "bc_optimizer_steps": 4 * 100 * 391,
                   "evaluations": 4 * 20, "eval_rollouts": 4 * 20 * 3, "eval_env_steps": 4 * 20 * 3 * 1000,
                   "demo_tasks": 1, "demo_frames": 100 * 1001}  # fmt: skip
    total = counts["total"]
    assert total["bc_tasks"] == 24 and total["bc_runs"] == 40 and total["demo_tasks"] == 3
    # a: 7 steps; b: spark and mae, each round(2 epochs x 100 clips / (8 pairs / 4 repeats)) = 100 steps.
    assert (total["encoders"], total["post_runs"], total["post_steps"], total["post_pairs"]) == (2, 3, 207, 207 * 8)


def test_the_paper_profile_counts():
    total = model.sweep_counts(scaling.paper_sweep(240_000))["total"]
    # clip, dinov2, siglip: 4 conditions x (5 Meta-World x 5 seeds + 5 Kitchen x 4 + 5 DMC x 5); theia: Kitchen.
    assert total["bc_tasks"] == 3 * 4 * (25 + 20 + 25) + 4 * 20
    assert total["bc_runs"] == 3 * 4 * (25 + 40 + 25) + 4 * 40  # Kitchen: 2 cameras per seed
    assert (total["post_runs"], total["post_steps"]) == (12, 12 * 31_250)  # 50 x 240k / (1536 / 4)


def costs() -> model.Costs:
    return model.Costs(env_step_s={"Meta-World": 0.1, "Kitchen": 0.5, "DMC": 0.05},
                       bc_step_s={"Meta-World": 0.01, "Kitchen": 0.002, "DMC": 0.01},
                       encoder_flops={"enc-a": 1e10, "enc-b": 2e10},
                       post_flops={"enc-a": {"spark": 1e11}, "enc-b": {"spark": 1e11, "mae": 5e10}})  # fmt: skip


def test_estimate_shrinks_with_gpus_and_meets_the_critical_path_when_unbounded():
    sweep = model.plan_sweep(small_profile(), kinetics_clips=100_000)
    # A slow GPU, so that post-training is a real part of the wall time.
    assume = model.Assumptions(ray_task_overhead_s=0.0, peak_tflops=1e-3, cores_per_gpu=4, post_cores=4, demo_cores=4)
    tasks = model.build_tasks(sweep, costs(), assume)
    result = model.estimate(tasks, [1, 8, 64, math.inf], assume.cores_per_gpu)
    walls = [row["wall_s"] for row in result["rows"]]
    assert walls[0] >= walls[1] >= walls[2] >= walls[3] > 0
    assert all(row["wall_s"] >= row["lower_bound_s"] * (1 - 1e-12) for row in result["rows"])
    assert walls[3] == pytest.approx(result["critical_path_s"], rel=1e-12)
    # The critical path: a post-training run, then one of its BC tasks.
    first, last = result["critical_path"]
    assert first.startswith("post ") and last.startswith("bc ") and last.split()[1:3] == first.split()[1:3]
    # The overhead lengthens every task by itself.
    slower = model.build_tasks(sweep, costs(), replace(assume, ray_task_overhead_s=2.0))
    assert [s.seconds - t.seconds for s, t in zip(slower, tasks, strict=True)] == pytest.approx([2.0] * len(tasks))


def test_list_schedule_on_a_tiny_graph():
    post = model.Task("post", "post", 10.0, gpus=1, cores=2)
    demos = model.Task("demos", "demos", 1.0, cores=2)
    bc = [model.Task(f"bc {i}", "bc", 5.0, cores=1, deps=("post", "demos") if i else ("demos",)) for i in range(3)]
    tasks = [post, demos, *bc]
    assert model.critical_path(tasks) == (15.0, ["post", "bc 1"])
    # 1 GPU, 2 cores: post-training holds both cores (first), then demos, then the BC tasks two at a time.
    times = model.list_schedule(tasks, 1, 2)
    assert times["post"] == (0.0, 10.0) and times["demos"] == (10.0, 11.0)
    assert sorted(end for _, end in (times[f"bc {i}"] for i in range(3))) == [16.0, 16.0, 21.0]
    # Unbounded: every task starts when what it waits for ends.
    unbounded = model.list_schedule(tasks, math.inf, math.inf)
    assert unbounded["bc 0"] == (1.0, 6.0) and unbounded["bc 2"] == (10.0, 15.0)
    with pytest.raises(ValueError, match="needs 1 GPUs and 2 cores"):
        model.list_schedule(tasks, 1, 1)
    with pytest.raises(ValueError, match="never became ready"):
        model.list_schedule([model.Task("bc", "bc", 1.0, deps=("missing",))], 1, 1)


def test_no_measure_rebuilds_the_tables_from_a_results_file(tmp_path):
    rows = [
        {
            "key": f"env_step/{s}",
            "cost": "evaluation env step",
            "case": e,
            "unit": "s / step",
            "suite": s,
            "value": 0.1,
            "full_ms": 100.0,
            "fast_ms": 10.0,
            "load": [1.0, 1.0],
        }
        for s, e in SUITES.items()
    ]
    rows += [{"key": f"bc/{s}", "cost": "BC training", "case": e, "unit": "s / epoch", "suite": s, "value": 0.5,
              "step_s": 0.01, "load": [1.0, 1.0]} for s, e in SUITES.items()]  # fmt: skip
    rows += [{"key": "encoder_forward", "cost": "encoder forward", "case": "x", "unit": "s / frame",
              "encoder": "clip-b16-random", "value": 0.5, "load": [1.0, 2.0]}]  # fmt: skip
    per_encoder = {"stand_in": "clip-b16-random", "forward_per_frame": 3.5e10,
                   "train_per_pair": {"spark": 2e11, "mae": 5e10, "siammae": 1e11}}  # fmt: skip
    flops = {name: per_encoder for name in scaling.PROFILE_ENCODERS["paper"]}
    out = tmp_path / "scaling.json"
    out.write_text(
        json.dumps(
            {
                "results": rows,
                "flops": flops,
                "machine": {"platform": "p", "processor": "q", "cpus": 2},
                "measured_args": {},
            }
        )
    )
    record = scaling.main(scaling.Args(measure=False, gpus=(1, 8), out=str(out)))
    assert [row["gpus"] for row in record["estimate"]["rows"]] == [1, 8, "unbounded"]
    assert (
        record["machine"] == {"platform": "p", "processor": "q", "cpus": 2} and record["results"] == rows
    )  # the measurement's, kept
    assert record["sweep"]["total"]["bc_runs"] == 1240 and "sensitivity" in record
    text = out.with_suffix(".md").read_text()
    assert "ESTIMATE" in text and "| evaluation env steps |" in text
    assert "Ray per-task overhead: 0.21 s (benchmarks/launcher_overhead.py measured" in text
    assert "| 1 | 16 |" in text and "| unbounded | unbounded |" in text
