"""benchmarks/gpu/run.sh cannot hang: a stage past its limit is killed with its process group and the others still
run; the wrapper stage falls back to fewer workers, then OSMesa, when its workers stop answering (on a CPU, with the
scripts' test hooks standing in for a hung stage and hung EGL workers)."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
RUN_SH = ROOT / "benchmarks" / "gpu" / "run.sh"


def marked(marker: str) -> list[int]:
    """Live processes (zombies excluded) whose environment holds ``SPARK_TEST_MARKER=marker``."""
    found = []
    for entry in Path("/proc").iterdir():
        try:
            state = (entry / "stat").read_text().rsplit(")", 1)[1].split()[0]
            environ = (entry / "environ").read_bytes()
        except (OSError, IndexError):
            continue
        if state != "Z" and f"SPARK_TEST_MARKER={marker}".encode() in environ.split(b"\0"):
            found.append(int(entry.name))
    return found


def run_gpu_script(out: Path, marker: str, **env: str) -> tuple[subprocess.CompletedProcess, dict]:
    environ = {**os.environ, "OUT": str(out), "PYTHON": sys.executable, "SPARK_TEST_MARKER": marker, **env}
    proc = subprocess.run(["bash", str(RUN_SH)], env=environ, capture_output=True, text=True, timeout=600)
    return proc, json.loads((out / "summary.json").read_text())


def test_a_stage_past_its_limit_is_killed_with_its_group_and_the_others_still_run(tmp_path):
    marker = uuid.uuid4().hex
    start = time.monotonic()
    proc, summary = run_gpu_script(
        tmp_path,
        marker,
        SPARK_GPU_KILL_AFTER="1",
        SPARK_GPU_STAGE_SETUP_CMD='echo "no GPU" > "$OUT/device.txt"',
        # Ignores SIGTERM, as does its child: only the SIGKILL that follows ends them. It leaves a partial JSON.
        SPARK_GPU_STAGE_TRAINER_TIMEOUT="2",
        SPARK_GPU_STAGE_TRAINER_CMD='trap "" TERM; (trap "" TERM; sleep 300) & '
        'echo \'{"complete": false}\' > "$OUT/gpu_trainer.json"; sleep 300',
        # Finishes, but leaves a process behind in its group: run.sh kills it.
        SPARK_GPU_STAGE_WRAPPER_CMD='(sleep 300 &); echo \'{"complete": true}\' > "$OUT/gpu_wrapper.json"',
        SPARK_GPU_STAGE_POST_TRAIN_CMD="echo broken; exit 3",
    )
    wall = time.monotonic() - start
    assert proc.returncode == 1, proc.stdout + proc.stderr
    stages = {s["stage"]: s for s in summary["stages"]}
    assert list(stages) == ["setup", "trainer", "wrapper", "post_train"] and summary["ok"] is False
    assert stages["setup"]["status"] == "ok" and stages["setup"]["files"] == ["setup.log", "device.txt"]
    trainer = stages["trainer"]
    assert trainer["status"] == "timed out after 2 s" and trainer["ok"] is False and trainer["limit_s"] == 2
    assert trainer["rc"] == 137 and 2 <= trainer["wall_s"] < 10  # SIGTERM ignored: SIGKILL 1 s later
    assert trainer["files"] == ["trainer.log", "gpu_trainer.json"] and trainer["missing"] == []
    assert json.loads((tmp_path / "gpu_trainer.json").read_text()) == {"complete": False}
    wrapper = stages["wrapper"]
    assert wrapper["status"] == "ok" and wrapper["ok"] is True and len(wrapper["leftovers_killed"]) == 1
    assert wrapper["files"] == ["wrapper.log", "gpu_wrapper.json"]
    post = stages["post_train"]
    assert post["status"] == "failed (rc 3)" and post["rc"] == 3 and post["missing"] == ["gpu_post_train.json"]
    assert (tmp_path / "post_train.log").read_text() == "broken\n"
    assert "== trainer: timed out after 2 s" in proc.stdout and wall < 30
    assert marked(marker) == []  # nothing a stage started outlived the script


def test_stage_selection_and_a_bad_limit(tmp_path):
    proc, summary = run_gpu_script(
        tmp_path,
        uuid.uuid4().hex,
        SPARK_GPU_STAGES="wrapper",
        SPARK_GPU_STAGE_SETUP_CMD="true",
        SPARK_GPU_STAGE_WRAPPER_TIMEOUT="1.5",
    )
    assert proc.returncode == 1
    stages = {s["stage"]: s["status"] for s in summary["stages"]}
    assert stages == {
        "setup": "ok",
        "trainer": "skipped (SPARK_GPU_STAGES)",
        "wrapper": "failed (bad SPARK_GPU_STAGE_WRAPPER_TIMEOUT=1.5)",
        "post_train": "skipped (SPARK_GPU_STAGES)",
    }
    assert "give whole seconds" in (tmp_path / "wrapper.log").read_text()
    typo = subprocess.run(["bash", str(RUN_SH)], env={**os.environ, "OUT": str(tmp_path), "SPARK_GPU_STAGES": "wraper"},
                          capture_output=True, text=True, timeout=60)  # fmt: skip
    assert typo.returncode == 1 and typo.stdout == "SPARK_GPU_STAGES: no stage wraper (trainer, wrapper, post_train)\n"


@pytest.mark.slow
@pytest.mark.sim
def test_smoke_run_goes_on_past_a_hung_stage(tmp_path):
    """SMOKE=1 on this CPU, the trainer stage replaced by one that hangs: the real wrapper and post-train stages
    still run and write their results, and the summary names the stage that timed out."""
    marker = uuid.uuid4().hex
    proc, summary = run_gpu_script(
        tmp_path, marker, SMOKE="1", SPARK_GPU_STAGE_TRAINER_CMD="sleep 600", SPARK_GPU_STAGE_TRAINER_TIMEOUT="3"
    )
    assert proc.returncode == 1, proc.stdout[-3000:] + proc.stderr[-3000:]
    statuses = {s["stage"]: s["status"] for s in summary["stages"]}
    assert statuses == {"setup": "ok", "trainer": "timed out after 3 s", "wrapper": "ok", "post_train": "ok"}
    assert summary["smoke"] is True and (tmp_path / "device.txt").read_text().startswith(("no nvidia-smi", "name"))
    wrapper = json.loads((tmp_path / "gpu_wrapper.json").read_text())
    assert wrapper["complete"] and wrapper["measured_by"] == "2"
    assert [a["status"] for a in wrapper["attempts"]] == ["ok"]
    (row,) = wrapper["results"]
    assert row["num_envs"] == 2 and row["mode"] == "async" and row["wrapped_step_ms"] > 0
    post = json.loads((tmp_path / "gpu_post_train.json").read_text())
    assert post["complete"] and post["phase"] == "done" and post["results"][0]["steps"] == 2
    assert marked(marker) == []


@pytest.mark.slow
@pytest.mark.sim
def test_wrapper_stage_falls_back_to_fewer_workers_then_osmesa(tmp_path):
    """Attempt 1 (2 EGL workers) hangs while its workers start: its own limit kills it and everything under it.
    Attempt 2 (1 EGL worker) hangs in its first step: step_wait's timeout abandons it. Attempt 3 (OSMesa) measures."""
    marker = uuid.uuid4().hex
    out = tmp_path / "w.json"
    env = {**os.environ, "MUJOCO_GL": "egl", "SPARK_TEST_MARKER": marker,
           "SPARK_GPU_WRAPPER_TEST_HANG": "egl:2:start,egl:1"}  # fmt: skip
    args = ["--device", "cpu", "--encoder", "vit-micro-random", "--env-id", "SparkGym/Metaworld-reach-v0",
            "--image-size", "32", "--steps", "2", "--dtypes", "float32", "--attempts", "2", "1", "osmesa:1",
            "--attempt-timeouts", "30", "120", "120", "--step-timeout", "3", "--out", str(out)]  # fmt: skip
    script = ROOT / "benchmarks" / "gpu" / "wrapper_throughput.py"
    proc = subprocess.run([sys.executable, str(script), *args], env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    record = json.loads(out.read_text())
    first, second, third = record["attempts"]
    assert (first["status"], first["mujoco_gl"], first["num_envs"]) == ("timed out", "egl", 2)
    killed = re.fullmatch(r"no result within its 30 s limit \(phase: [a-z ]+\); killed it and the (\d+) processes "
                          r"under it", first["reason"])  # fmt: skip
    assert killed and int(killed[1]) >= 2, first["reason"]  # its 2 workers at least
    assert 30 <= first["wall_s"] < 40
    assert (second["status"], second["mujoco_gl"], second["num_envs"]) == ("hung", "egl", 1)
    assert second["reason"] == (
        "step_wait timed out after 3 s: worker(s) [0] of 1 did not answer (phase: env alone); killed its workers"
    )
    assert third["status"] == "ok" and third["reason"] is None and third["mujoco_gl"] == "osmesa"
    assert record["complete"] and record["measured_by"] == "osmesa:1"
    (row,) = record["results"]
    assert (row["mujoco_gl"], row["num_envs"], row["dtype"]) == ("osmesa", 1, "float32") and row["ratio"] > 0
    assert marked(marker) == []  # no worker of the abandoned attempts is left


def test_attempt_plan_reads_the_fallback_chain(monkeypatch):
    sys.path.insert(0, str(ROOT / "benchmarks" / "gpu"))
    import wrapper_throughput as wt

    monkeypatch.setenv("MUJOCO_GL", "egl")
    plan = wt.attempt_plan(wt.Args())
    assert [(a["attempt"], a["mujoco_gl"], a["num_envs"], a["limit_s"]) for a in plan] == [
        ("32", "egl", 32, 60.0),
        ("8", "egl", 8, 40.0),
        ("2", "egl", 2, 30.0),
        ("osmesa:8", "osmesa", 8, 50.0),
    ]
    assert sum(a["limit_s"] for a in plan) <= 190 - 10  # run.sh's wrapper stage limit, with room to start
    one = wt.attempt_plan(wt.Args(attempts=("4", "osmesa:2"), attempt_timeouts=(25.0,)))
    assert [(a["mujoco_gl"], a["limit_s"]) for a in one] == [("egl", 25.0), ("osmesa", 25.0)]
    with pytest.raises(ValueError, match=r"--attempts: 'vulkan:2' is not N or GL:N"):
        wt.attempt_plan(wt.Args(attempts=("vulkan:2",), attempt_timeouts=(10.0,)))
    with pytest.raises(ValueError, match=r"--attempts: '0' is not N or GL:N \(N >= 1"):
        wt.parse_attempt("0")
    with pytest.raises(ValueError, match=r"--attempt-timeouts: \(10\.0, 20\.0\) are not one positive value or one"):
        wt.attempt_plan(wt.Args(attempts=("8", "4", "2"), attempt_timeouts=(10.0, 20.0)))
    with pytest.raises(ValueError, match="--mode: 'spawn' is neither async nor sync"):
        wt.attempt_plan(wt.Args(mode="spawn"))
    monkeypatch.setenv(wt.TEST_HANG, "egl:4:start,osmesa:1")
    assert (wt._test_hang_for("egl", 8), wt._test_hang_for("egl", 2), wt._test_hang_for("osmesa", 1)) == (
        "start",
        None,
        "step",
    )
    monkeypatch.setenv(wt.TEST_HANG, "egl:4:later")
    with pytest.raises(ValueError, match="'egl:4:later' is not GL:N, GL:N:start or GL:N:step"):
        wt._test_hang_for("egl", 8)
