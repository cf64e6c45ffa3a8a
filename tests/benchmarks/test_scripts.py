"""Each benchmark script runs end to end with tiny settings and writes its JSON/PNG (subprocess smoke tests)."""

from __future__ import annotations

import json
import subprocess
import sys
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
    run(
        "experts.py", "--suites", "metaworld", "dmc", "--metaworld-tasks", "reach", "--dmc-tasks", "humanoid-run",
        "--episodes", "1", "--dmc-episodes", "1", "--timing-demos", "1", "--render-size", "16", "--workers", "1",
        "--out", str(out),
    )  # fmt: skip
    record = json.loads(out.read_text())
    rows = {r["env_id"]: r for r in record["results"]}
    reach = rows["SparkGym/Metaworld-reach-v0"]
    assert reach["episodes"] == 1 and 0.0 <= reach["success_rate"] <= 1.0
    if reach["success_rate"]:
        assert reach["timed_demos"] == 1 and reach["target_demos"] == 25 and reach["extrapolated"]
        assert reach["collect_s_for_target"] > reach["timed_collect_s"] > 0
        assert reach["render_size"] == 16 and reach["render_ms_per_frame"] > 0
    # A DMC task is measured if its expert's weights exist, else skipped with a note.
    humanoid = "SparkGym/DMC-humanoid-run-v0"
    assert humanoid in rows or any(note.startswith(humanoid) for note in record["machine"]["skipped"])
    assert "| SparkGym/Metaworld-reach-v0 | 1 |" in out.with_suffix(".md").read_text()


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
