"""benchmarks/sb3_agents.py runs end to end with tiny settings and writes its JSON (a subprocess smoke test)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from .conftest import DIM, DMC, ENCODER, SIZE

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.sim
@pytest.mark.slow
def test_sb3_agents_script(tmp_path):
    out = tmp_path / "sb3.json"
    args = ["--env-ids", DMC, "--algos", "ppo", "sac", "--encoder", ENCODER, "--image-size", str(SIZE)]
    args += ["--timesteps", "64", "--ppo-n-steps", "32", "--batch-size", "16", "--max-episode-steps", "20"]
    args += ["--eval-episodes", "1", "--frame-stack", "2", "--fusion", "flare", "--out", str(out)]
    done = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "sb3_agents.py"), *args],
        check=True,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert "show that the pipeline runs, not how well an agent learns" in done.stdout
    record = json.loads(out.read_text())
    assert record["benchmark"] == "sb3_agents"
    rows = {r["algo"]: r for r in record["results"]}
    assert set(rows) == {"ppo", "sac"}
    for row in rows.values():
        assert row["timesteps"] == 64 and row["obs_dim"] == 2 * DIM and row["eval_episodes"] == 1
        assert row["train_episodes"] == 3  # 64 steps of 20-step episodes
        assert row["eval_success"] is None  # DMC scores returns only
        assert row["note"]
