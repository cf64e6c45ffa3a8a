"""Install-level behaviour: a light `import spark_gym`, the wheel's layout, a clean-venv install, the CLI."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import venv
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
HEAVY = ("torch", "mujoco", "transformers")


def imported_modules(statement: str) -> set[str]:
    """Top-level modules that ``python -X importtime -c statement`` imports, in a fresh interpreter."""
    out = subprocess.run(
        [sys.executable, "-X", "importtime", "-c", statement], capture_output=True, text=True, check=True
    )
    names = set()
    for line in out.stderr.splitlines():
        if line.startswith("import time:") and "|" in line:
            names.add(line.rsplit("|", 1)[1].strip().split(".")[0])
    return names


def test_import_spark_gym_is_light():
    names = imported_modules("import spark_gym")
    assert "spark_gym" in names
    assert not names & set(HEAVY), names & set(HEAVY)


@pytest.mark.parametrize(
    "statement",
    [
        "import spark_gym.wrappers",
        "from spark_gym.encoders import list_encoders; list_encoders()",
    ],
)
def test_wrappers_and_registry_import_without_torch(statement):
    names = imported_modules(statement)
    assert not names & set(HEAVY), names & set(HEAVY)


def test_mujoco_gl_defaults_to_egl_but_respects_the_user():
    # The envs set the default (before any simulator loads); the package face alone leaves it alone.
    code = "import os, spark_gym.envs; print(os.environ['MUJOCO_GL'])"
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    assert subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True).stdout.strip() == "egl"
    face = "import os, spark_gym; print(os.environ.get('MUJOCO_GL'))"
    out = subprocess.run([sys.executable, "-c", face], env=env, capture_output=True, text=True).stdout.strip()
    assert out == "None"
    env["MUJOCO_GL"] = "osmesa"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True).stdout.strip()
    assert out == "osmesa"


def test_cli_lists_every_preset():
    from spark_gym.encoders import list_encoders

    out = subprocess.run(
        [sys.executable, "-m", "spark_gym.cli", "encoders"],
        capture_output=True,
        text=True,
        check=True,
        env={**os.environ, "COLUMNS": "220"},
    )
    for name in list_encoders():
        assert name in out.stdout


@pytest.mark.sim
def test_cli_features_writes_results(tmp_path):
    cmd = [
        sys.executable,
        "-m",
        "spark_gym.cli",
        "features",
        "--encoder",
        "vit-micro-random",
        "--image-size",
        "32",
        "--steps",
        "4",
        "--num-envs",
        "2",
        "--out-dir",
        str(tmp_path),
    ]
    subprocess.run(cmd, check=True, capture_output=True, text=True, timeout=300)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert [run["run"] for run in summary["runs"]] == ["single env", "vector x2"]
    assert summary["runs"][0]["obs_shape"] == [3 * 64 + 4]  # 3 fused frames, then 4-d proprio
    import numpy as np

    feats = np.load(tmp_path / "features.npz")
    assert feats["single"].shape == (5, 3 * 64 + 4) and feats["vector"].shape == (5, 2, 3 * 64 + 4)


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("dist")
    subprocess.run(
        [sys.executable, "-m", "build", "--wheel", "--outdir", str(out), str(ROOT)],
        check=True,
        capture_output=True,
        text=True,
        timeout=600,
    )
    (found,) = out.glob("spark_gym-*.whl")
    return found


@pytest.mark.slow
def test_wheel_installs_wrappers_as_a_subpackage(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    assert "spark_gym/wrappers/__init__.py" in names
    assert "spark_gym/wrappers/observation.py" in names
    assert "spark_gym/encoders/loading.py" in names
    assert "spark_gym/envs/metaworld.py" in names and "spark_gym/trainer/loop.py" in names
    assert "spark_gym/py.typed" in names
    for shipped in ("model.safetensors", "config.json", "spark_encoder.json", "card.json", "README.md"):
        assert f"spark_gym/encoders/weights/vit-mini-sim/{shipped}" in names, shipped
    # Every subpackage of the tree is in the wheel (pyproject lists them by hand).
    for init in sorted((ROOT / "spark_gym").rglob("__init__.py")):
        assert str(init.relative_to(ROOT)) in names, f"{init.parent.name} missing from pyproject's packages"
    assert not [n for n in names if n.startswith(("wrappers/", "tests/", "benchmarks/"))]
    entry_points = next(n for n in names if n.endswith("entry_points.txt"))
    assert "spark-gym = spark_gym.cli:main" in zipfile.ZipFile(wheel).read(entry_points).decode()


@pytest.mark.slow
def test_wheel_works_in_a_clean_venv(wheel, tmp_path):
    """The wheel alone, with its declared dependencies, in a venv that has nothing else."""
    env_dir = tmp_path / "venv"
    venv.create(env_dir, with_pip=True)
    python = env_dir / "bin" / "python"
    subprocess.run([str(python), "-m", "pip", "install", "--quiet", "torch==2.13.0"], check=True, timeout=900)
    subprocess.run([str(python), "-m", "pip", "install", "--quiet", str(wheel)], check=True, timeout=900)
    code = (
        "import numpy as np\n"
        "from spark_gym.wrappers import SparkObservationWrapper, SparkVectorObservationWrapper\n"
        "from spark_gym.encoders import load_encoder\n"
        "enc = load_encoder('vit-micro-random')\n"
        "print(tuple(enc(np.zeros((1, 32, 32, 3), np.uint8)).cls.shape))\n"
        "print(tuple(load_encoder('vit-mini-sim')(np.zeros((1, 64, 64, 3), np.uint8)).cls.shape))\n"
        "import importlib.util\n"
        "print(importlib.util.find_spec('wrappers'))\n"
    )
    out = subprocess.run([str(python), "-c", code], check=True, capture_output=True, text=True, cwd=tmp_path)
    assert out.stdout.split() == ["(1,", "64)", "(1,", "128)", "None"]
    cli = subprocess.run([str(env_dir / "bin" / "spark-gym"), "encoders"], check=True, capture_output=True, text=True)
    assert "vit-tiny-random" in cli.stdout
