"""Each benchmark script runs end to end with tiny settings and writes its JSON/PNG (subprocess smoke tests)."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.sim


def run(script: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / script), *args],
        check=True,
        capture_output=True,
        text=True,
        timeout=600,
    )


def test_wrapper_overhead(tmp_path):
    out = tmp_path / "w.json"
    run(
        "wrapper_overhead.py",
        "--encoder",
        "vit-micro-random",
        "--image-size",
        "32",
        "--num-envs",
        "2",
        "--rounds",
        "1",
        "--steps",
        "2",
        "--out",
        str(out),
    )
    record = json.loads(out.read_text())
    cases = {(r["case"], r["dtype"]) for r in record["results"]}
    assert cases == {
        ("single env", "float32"),
        ("single env", "bfloat16"),
        ("vector x2", "float32"),
        ("vector x2", "bfloat16"),
    }
    assert all(r["ratio"] > 0 and r["wrapped_ms"] > 0 for r in record["results"])


def test_envs_render(tmp_path):
    out = tmp_path / "r.json"
    run(
        "envs_render.py", "--env-ids", "SparkGym/Metaworld-reach-v0", "--sizes", "32", "--steps", "2", "--out", str(out)
    )
    (row,) = json.loads(out.read_text())["results"]
    assert row["env_id"] == "SparkGym/Metaworld-reach-v0" and row["size"] == 32 and row["speedup"] > 0


def test_montage(tmp_path):
    out = tmp_path / "m.png"
    run("montage.py", "--image-size", "32", "--out", str(out))
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_trainer_throughput(tmp_path):
    out = tmp_path / "t.json"
    run(
        "trainer_throughput.py",
        "--encoders",
        "vit-micro-random",
        "--batch",
        "2",
        "--repeats",
        "1",
        "--decoder-width",
        "64",
        "--decoder-depth",
        "2",
        "--out",
        str(out),
    )
    rows = json.loads(out.read_text())["results"]
    assert {(r["encoder"], r["precision"]) for r in rows} == {
        ("vit-micro-random", "fp32"),
        ("vit-micro-random", "bf16"),
    }
    assert all(r["pairs_per_s"] > 0 and r["step_s"] > 0 for r in rows)


def test_gpu_trainer_script_runs_on_a_cpu(tmp_path):
    out = tmp_path / "g.json"
    run(
        "gpu/trainer.py", "--device", "cpu", "--encoder", "vit-micro-random", "--precision", "fp32", "--batch", "4",
        "--steps", "1", "--warmup", "1", "--peak-tflops", "1", "--out", str(out),
    )  # fmt: skip
    (row,) = json.loads(out.read_text())["results"]
    assert row["encoder"] == "vit-micro-random" and row["pairs_per_s"] > 0
    assert row["mfu"] == pytest.approx(row["train_flops_per_pair"] * row["pairs_per_s"] / 1e12, rel=1e-6)


def test_experts(tmp_path):
    out = tmp_path / "e.json"
    common = ["--episodes", "1", "--dmc-episodes", "1", "--timing-demos", "1", "--render-size", "16"]
    common += ["--workers", "1", "--out", str(out)]
    run("experts.py", "--suites", "metaworld", "--metaworld-tasks", "reach", *common)
    # A second run of another suite keeps the first run's rows (--keep-others is the default).
    run("experts.py", "--suites", "dmc", "--dmc-tasks", "walker-stand", "humanoid-run", *common)
    record = json.loads(out.read_text())
    rows = {r["env_id"]: r for r in record["results"]}
    assert list(rows) == ["SparkGym/Metaworld-reach-v0", "SparkGym/DMC-walker-stand-v0"]
    assert rows["SparkGym/Metaworld-reach-v0"]["kept"] and "kept" not in rows["SparkGym/DMC-walker-stand-v0"]
    reach = rows["SparkGym/Metaworld-reach-v0"]
    assert reach["episodes"] == 1 and 0.0 <= reach["success_rate"] <= 1.0
    if reach["success_rate"]:
        assert reach["timed_demos"] == 1 and reach["target_demos"] == 25 and reach["extrapolated"]
        assert reach["collect_s_for_target"] > reach["timed_collect_s"] > 0
        assert reach["render_size"] == 16 and reach["render_ms_per_frame"] > 0
    # The committed walker-stand expert: its score, and its training cost from the weights' json.
    walker = rows["SparkGym/DMC-walker-stand-v0"]
    assert walker["target_demos"] == 100 and walker["steps_per_episode"] == 1000 and len(walker["scores"]) == 1
    assert walker["score_mean"] > 0.5
    training = walker["training"]
    assert training["task"] == "walker-stand" and training["aim"] == 0.9 and training["action_repeat"] == 1
    assert training["decisions"] == training["control_steps"] > 0 and training["wall_time_s"] > 0
    assert any(note.startswith("SparkGym/DMC-humanoid-run-v0: no expert") for note in record["machine"]["skipped"])
    md = out.with_suffix(".md").read_text()
    assert "| SparkGym/Metaworld-reach-v0 | 1 |" in md and "| walker-stand | >= 0.9 |" in md
    assert "| SparkGym/DMC-humanoid-run-v0 | " not in md and "were kept from an earlier run" in md


def test_bc_speed(tmp_path):
    out = tmp_path / "b.json"
    run(
        "bc_speed.py", "--episodes", "1", "--image-size", "32", "--encoder", "vit-micro-random",
        "--timed-steps-encoded", "2", "--timed-steps-cached", "4", "--out", str(out),
    )  # fmt: skip
    (row,) = json.loads(out.read_text())["results"]
    assert row["demo_frames"] == 500 and row["cached_step_ms"] > 0 and row["encoded_step_ms"] > 0
    assert row["protocol_ratio"] == pytest.approx(
        row["protocol_encoded_s"] / (row["caching_s"] + row["protocol_steps"] * row["cached_step_ms"] / 1e3), rel=1e-6
    )


def test_eval_speed(tmp_path):
    out = tmp_path / "e.json"
    run("eval_speed.py", "--env-ids", "SparkGym/Metaworld-reach-v0", "--encoder", "vit-micro-random", "--image-size",
        "32", "--num-envs", "2", "--steps", "3", "--rounds", "1", "--no-oracle", "--out", str(out))  # fmt: skip
    (row,) = json.loads(out.read_text())["results"]
    assert row["same_returns"] and row["forwards_per_step"] == {"sync": 1.0, "async": 1.0}
    assert row["sync_step_ms"] > 0 and row["async_build_s"] > 0 and out.with_suffix(".md").read_text().count("|") > 20


def test_camera_batching(tmp_path):
    out = tmp_path / "c.json"
    run("camera_batching.py", "--env-id", "SparkGym/Metaworld-reach-v0", "--cameras", "top_cap2", "corner3",
        "--encoder", "vit-micro-random", "--image-size", "32", "--num-envs", "2", "--rounds", "2", "--dtypes",
        "float32", "--out", str(out))  # fmt: skip
    rows = json.loads(out.read_text())["results"]
    assert [(r["features"], r["frames"]) for r in rows] == [("cls", 4), ("tokens:2x2", 4)]
    assert all(r["batched_ms"] > 0 and r["speedup_vs_per_frame"] > 0 for r in rows)
    assert out.with_suffix(".md").read_text().count("|") > 20


def test_gpu_wrapper_script_runs_on_a_cpu(tmp_path):
    out = tmp_path / "w.json"
    run(
        "gpu/wrapper_throughput.py", "--device", "cpu", "--encoder", "vit-micro-random", "--attempts", "2",
        "--attempt-timeouts", "300", "--image-size", "32", "--steps", "2", "--mode", "sync", "--dtypes", "float32",
        "--out", str(out),
    )  # fmt: skip
    record = json.loads(out.read_text())
    assert record["complete"] and record["measured_by"] == "2" and record["attempts"][0]["status"] == "ok"
    (row,) = record["results"]
    assert row["num_envs"] == 2 and row["encoder_ms"] > 0 and row["env_step_ms"] > 0
    assert row["ratio"] == pytest.approx(row["wrapped_step_ms"] / (row["env_step_ms"] + row["encoder_ms"]), rel=1e-6)


def test_gpu_post_train_script_runs_on_a_cpu(tmp_path):
    out = tmp_path / "p.json"
    run(
        "gpu/post_train.py", "--device", "cpu", "--encoder", "vit-micro-random", "--size", "32", "--batch", "8",
        "--steps", "2", "--workers", "0", "--precision", "fp32", "--clips", "2", "--out", str(out),
    )  # fmt: skip
    (row,) = json.loads(out.read_text())["results"]
    assert row["steps"] == 2 and row["pairs_per_s_overall"] > 0 and row["loss_first"] > 0


def test_run_all_summarises_the_committed_results(tmp_path):
    out = tmp_path / "summary.md"
    run("run_all.py", "--no-run", "--out", str(out))
    text = out.read_text()
    summary = json.loads(out.with_suffix(".json").read_text())
    names = {c["benchmark"] for c in summary["checks"]}
    assert names == {"wrapper_overhead", "envs_render", "bc_speed", "trainer_throughput"}
    targets = [c for c in summary["checks"] if c["ok"] is not None]
    assert f"{sum(c['ok'] for c in targets)} of {len(targets)} targets met" in text
    bc = json.loads((ROOT / "benchmarks" / "results" / "bc_speed.json").read_text())["results"][0]
    assert any(c["value"] == bc["step_ratio"] and c["target"] == ">= 20" for c in summary["checks"])


def test_paper_publish_writes_tables_json_and_plots(tmp_path, monkeypatch):
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import paper

    monkeypatch.setattr(paper, "RESULTS", tmp_path)
    runs = [{"suite": "Meta-World", "env_id": "SparkGym/Metaworld-hammer-v0", "condition": c, "seed": s,
             "metric": "success_last", "best": b, "final": b} for c, b in (("baseline", 0.2), ("spark", 0.4))
            for s in (1, 2)]  # fmt: skip
    config = {"encoder": "vit-mini-random", "seeds": [1, 2], "demos": 25, "post": {"steps": 3, "batch_size": 8}}
    meta = {"config": config, "machine": {"cpus": 2, "torch_threads": 1}, "seconds": 12.0}
    paper.publish("cpu-quick", [{"meta": meta, "runs": runs, "probe": []}])
    text = (tmp_path / "paper_cpu_quick.md").read_text()
    assert (
        "| gain (spark) | + 20.0 | + 20.0 |" in text
        and "![vit-mini-random](paper_cpu_quick_vit-mini-random.png)" in text
    )
    assert (tmp_path / "paper_cpu_quick_vit-mini-random.png").stat().st_size > 1000
    assert json.loads((tmp_path / "paper_cpu_quick.json").read_text())[0]["runs"] == runs
    # Table 4's layout: one row per (encoder, method), a saved encoder named by its run folder
    scratch = {"meta": {**meta, "config": {**config, "encoder": "runs/pretrain-sim/dino/encoder"}},
               "runs": [dict(r, condition="baseline") for r in runs[:2]], "probe": []}  # fmt: skip
    paper.publish("cpu-quick", [{"meta": meta, "runs": runs, "probe": []}, scratch])
    text = (tmp_path / "paper_cpu_quick.md").read_text()
    assert "| vit-mini-random | spark | 40.0 |" in text and "| dino | baseline | 20.0 |" in text
    assert paper.label("runs/pretrain-sim/dino/encoder") == "dino" and paper.label("vit-mini-sim") == "vit-mini-sim"


def test_pretrain_throughput(tmp_path):
    out = tmp_path / "p.json"
    run("pretrain_throughput.py", "--objectives", "dino", "mae", "--encoder", "vit-micro-random", "--batch-size", "4",
        "--steps", "1", "--out", str(out))  # fmt: skip
    rows = json.loads(out.read_text())["results"]
    assert {(r["objective"], r["precision"]) for r in rows} == {
        (o, p) for o in ("dino", "mae") for p in ("fp32", "bf16")
    }
    assert all(r["images_per_s"] > 0 for r in rows) and out.with_suffix(".png").stat().st_size > 1000


@pytest.mark.slow
def test_pretrain_sim_regenerates_a_shipped_encoder_with_its_card(tmp_path):
    import hashlib

    ship = tmp_path / "weights"
    run("pretrain_sim.py", "--objective", "simclr", "--base", "vit-micro-random", "--out-dir", str(tmp_path / "run"),
        "--corpus-dir", str(tmp_path / "corpus"), "--corpus-tasks", "SparkGym/Metaworld-reach-v0",
        "SparkGym/DMC-cartpole-swingup-v0", "--episodes-per-task", "4", "--clip-steps", "20", "--steps", "3",
        "--batch-size", "8", "--warmup-steps", "1", "--ssl.hidden-dim", "32", "--ssl.proj-dim", "16",
        "--probe-tasks", "SparkGym/Metaworld-drawer-open-v0", "--probe-episodes", "3", "--ship", "micro-sim",
        "--ship-dir", str(ship))  # fmt: skip
    folder = ship / "micro-sim"
    card = json.loads((folder / "card.json").read_text())
    assert card["objective"] == "simclr" and card["train"]["steps"] == 3 and card["data"]["frames"] == 8 * 21
    assert not set(card["data"]["tasks"]) & set(card["data"]["held_out"])
    for name, digest in card["sha256"].items():
        assert hashlib.sha256((folder / name).read_bytes()).hexdigest() == digest
    assert {"random", "pretrained"} == set(card["probe"]["mean_r2"]) and card["probe"]["state_dims"] == 7
    assert "from scratch" in (folder / "README.md").read_text()
    from spark_gym.encoders import load_encoder

    assert load_encoder(folder).provenance["trainer"] == "simclr"


@pytest.mark.slow
def test_sweep_spark_runs_settings_against_one_baseline(tmp_path, monkeypatch):
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import sweep_spark

    monkeypatch.setattr(sweep_spark, "RESULTS", tmp_path / "results")
    args = sweep_spark.Args(tasks=("SparkGym/Metaworld-reach-v0",), encoder="vit-micro-random", seeds=(1,),
                            alpha=(1.0, 0.5), lr=(1e-3,), trainable=("all",), steps=(2,), visible_ratio=(0.25,),
                            demos=2, corpus_tasks=2, epochs=1, eval_episodes=2, horizon=8,
                            out_dir=str(tmp_path / "runs"))  # fmt: skip
    assert [s["alpha"] for s in sweep_spark.settings(args)] == [1.0, 0.5]
    summary = sweep_spark.main(args)
    assert [r["setting"]["alpha"] for r in summary["settings"]] == [1.0, 0.5]
    assert (tmp_path / "runs" / "alpha=0.5_lr=0.001_trainable=all_steps=2_visible_ratio=0.25" / "demos").is_symlink()
    text = (tmp_path / "results" / "sweep_spark.md").read_text()
    assert (
        "| frozen baseline |" in text and "| alpha 0.5, lr 0.001, trainable all, steps 2, visible_ratio 0.25 |" in text
    )
    # A later session (its run folders gone) measures only what the published file lacks.
    published = json.loads((tmp_path / "results" / "sweep_spark.json").read_text())
    published["settings"] = published["settings"][:1]
    (tmp_path / "results" / "sweep_spark.json").write_text(json.dumps(published))
    again = sweep_spark.main(replace(args, out_dir=str(tmp_path / "later"), threads=1))
    assert again["settings"][0] == summary["settings"][0]
    assert not (tmp_path / "later" / "alpha=1.0_lr=0.001_trainable=all_steps=2_visible_ratio=0.25").exists()
    assert (tmp_path / "later" / "alpha=0.5_lr=0.001_trainable=all_steps=2_visible_ratio=0.25").is_dir()


def test_paper_profiles():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import paper

    from spark_gym.study.run import protocol_for

    out = Path("unused")
    for encoder in paper.PROFILE_ENCODERS["paper"]:
        cfg = paper.profile_config("paper", encoder, out)
        expected = paper.KITCHEN if encoder == "theia-b16" else paper.METAWORLD + paper.KITCHEN + paper.DMC
        assert cfg.tasks == expected, encoder  # Theia: Table 1 (Kitchen) only
        protocol = protocol_for(cfg, cfg.tasks[0], 224)
        assert (protocol.render_size, protocol.centre_crop) == (256, 224 / 256)  # render 256, keep the central 224
        # Every task has its suite's paper protocol (DMC's suite is "DMC" in the env table).
        criteria = {task: protocol_for(cfg, task, 224).criterion for task in cfg.tasks}
        assert {criteria[t] for t in paper.DMC if t in criteria} <= {"score"}, encoder
        assert cfg.post.epochs == 50 and cfg.post.batch_size == 1536
    quick = paper.profile_config("cpu-quick", "vit-mini-sim", out)
    assert protocol_for(quick, quick.tasks[0], 64).render_size == 64  # whole 64 px frames, as the corpus was


def test_render_quality(tmp_path):
    out = tmp_path / "q.json"
    env = "SparkGym/Metaworld-reach-v0"
    run("render_quality.py", "--env-ids", env, "--encoder", "vit-micro-random", "--steps", "6", "--lag", "2",
        "--out", str(out))  # fmt: skip
    (row,) = json.loads(out.read_text())["results"]
    assert row["env_id"] == "SparkGym/Metaworld-reach-v0" and row["pixel_mean_abs_diff"] > 0  # shadows on vs off
    assert row["ratio"] == pytest.approx(row["feature_distance_fast_full"] / row["feature_distance_lag"])
    assert "| SparkGym/Metaworld-reach-v0 |" in out.with_suffix(".md").read_text()


@pytest.mark.slow
def test_launcher_overhead(tmp_path):
    out = tmp_path / "l.json"
    run("launcher_overhead.py", "--tasks", "SparkGym/Metaworld-reach-v0", "--encoder", "vit-micro-random", "--seeds",
        "1", "--demos", "2", "--epochs", "1", "--eval-episodes", "1", "--horizon", "10", "--post-steps", "1",
        "--corpus-tasks", "2", "--launchers", "local", "ray-1cpu", "--out-dir", str(tmp_path / "runs"), "--out",
        str(out))  # fmt: skip
    local, ray = json.loads(out.read_text())["results"]
    assert (local["launcher"], ray["launcher"]) == ("local", "ray-1cpu") and local["tasks"] == ray["tasks"] == 7
    assert ray["rows_equal_local"] and ray["wall_s"] > 0 and "| ray-1cpu |" in out.with_suffix(".md").read_text()


def test_bc_features_compares_each_kind_with_cls():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import bc_features

    def runs(label: str, scores: list[float]) -> list[dict]:
        return [{"suite": "metaworld", "env_id": f"task-{t}", "condition": label, "seed": s, "best": scores[t],
                 "final": scores[t]} for t in range(len(scores)) for s in (1, 2)]  # fmt: skip

    cls, tokens = runs("baseline", [0.2, 0.5, 0.9]), runs("baseline (tokens:4x4)", [0.8, 0.9, 0.9])
    compared = bc_features.kind_against_cls({"runs": cls + tokens}, ("cls", "tokens:4x4"))
    # Better on 2 tasks, tied on the third (a tie counts half): (1 + 1 + 0.5) / 3.
    assert set(compared) == {"tokens:4x4"} and compared["tokens:4x4"]["p"] == pytest.approx(2.5 / 3)
    assert compared["tokens:4x4"]["runs"] == 6 and compared["tokens:4x4"]["ci"][0] <= 2.5 / 3
    assert "P(tokens:4x4 > cls) on a random task, best over training: 0.83" in bc_features.against_cls(compared)


def test_kitchen_reach_finds_the_moved_microwave_handle_out_of_reach(tmp_path):
    # Reset 0 of the registered micro-open moves the kitchen (-9.3, +4.6, -6.5) cm: the expert's grasp point on the
    # handle is ~1.8 cm past the site's reach (inside the fingertips'); unmoved it is reachable (the search must find
    # the point, 0 cm).
    out = tmp_path / "r.json"
    run("kitchen_reach.py", "--tasks", "micro-open", "--resets", "1", "--starts", "4", "--out", str(out))
    unmoved, moved = json.loads(out.read_text())["results"]
    assert (unmoved["desk_noise"], moved["desk_noise"]) == (0.0, 0.1)
    assert unmoved["out_of_reach"] == 0 and unmoved["worst_m"] < 1e-3
    assert moved["seeds_out_of_reach"] == [0] and 0.015 < moved["worst_m"] < 0.025
    assert "| micro-open | 0.1 | handle grasp | 1 | 1 | 0 |" in out.with_suffix(".md").read_text()
