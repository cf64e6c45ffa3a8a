"""The README's code blocks run as written. Each block is either run here, in order, in one folder (so the demos ->
post-training -> BC -> probe blocks share one task and their files), with the offline substitutions that the
README's own comment on those lines announces ("offline test: ..."), or it names the test or CI step that runs
it. A block that is neither fails the fast test below, so a new README example cannot go unchecked."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import textwrap
from dataclasses import dataclass, field
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FENCE = re.compile(r"^( *)```(\w+)\n(.*?)^\1```", re.M | re.S)
# Train and BC settings small enough for a CPU test (the protocol fields the README leaves at their defaults).
BC_FLAGS = (
    "--protocol.seeds 100 --protocol.epochs 1 --protocol.eval-every 1 --protocol.eval-episodes 1 "
    "--protocol.demos 2 --protocol.image-size 32 --protocol.centre-crop None --protocol.horizon 10"
)


@dataclass
class Run:
    """Run the block here after replacing each ``old`` with ``new`` (each ``old`` must occur in the block)."""

    subs: list[tuple[str, str]] = field(default_factory=list)
    timeout: int = 600


@dataclass
class Elsewhere:
    """Checked by another test or by CI, named here."""

    where: str


# (a text that marks exactly one block, how it is checked), in README order.
CHECKS: list[tuple[str, Run | Elsewhere]] = [
    ("make quickstart   #", Elsewhere(".ci/run: make test, then make quickstart")),
    ("sudo apt-get install", Elsewhere("the Makefile's system-deps and setup targets, which make test runs in CI")),
    ("run_study(StudyConfig(", Elsewhere("tests/study/test_study.py (a tiny study) and make quickstart (at size)")),
    ("SparkVectorObservationWrapper(envs", Run()),
    ("FeaturePipeline(env.observation_space", Run()),
    ('features="tokens:4x4", frame_stack=3)', Run()),
    ("# R3M's views", Run()),
    (
        "build_corpus(CorpusConfig(",
        Run(
            [
                (
                    "episodes_per_task=8)",
                    "episodes_per_task=4, steps=20, "
                    'tasks=("SparkGym/Metaworld-reach-wall-v0", "SparkGym/Metaworld-push-wall-v0"))',
                )
            ]
        ),
    ),
    (
        "result = train(SparkConfig(",
        Run(
            [
                ('encoder="dinov2-s14"', 'encoder="vit-micro-random"'),
                ("steps=20000", "steps=2"),
                ("batch_size=256", "batch_size=4"),
                ('precision="bf16"', 'precision="fp32"'),
                ('device="cuda"', 'device="cpu"'),
            ]
        ),
    ),
    (
        "--dry-run",
        Run(
            [
                ("--nproc-per-node 8", "--nproc-per-node 2"),
                ("--encoder clip-b16", "--encoder vit-micro-random"),
                ("--steps 20000", "--steps 2"),
                ("--batch-size 1536", "--batch-size 8"),
                ("--device cuda", "--device cpu"),
            ]
        ),
    ),
    ("--rdzv-backend c10d", Elsewhere("tests/trainer/test_elastic.py (one machine: 2 gloo processes, one SIGKILLed)")),
    ("--local-crops 2", Run([("--steps 2000 --batch-size 128", "--steps 2 --batch-size 8")])),
    (
        "benchmarks/pretrain_sim.py",
        Elsewhere("tests/benchmarks/test_scripts.py::test_pretrain_sim_regenerates_a_shipped_encoder_with_its_card"),
    ),
    (
        "register_source(",
        Run([('encoder="vit-mini-sim"', 'encoder="vit-micro-random"'), ("steps=300,", "steps=2, batch_size=4,")]),
    ),
    ("spark-gym demos collect", Run([("--episodes 25", "--episodes 2"), ("--size 128", "--size 32")])),
    ("spark-gym demos import-lerobot", Elsewhere("tests/demos/test_lerobot_io.py (builds local LeRobot datasets)")),
    ("for ep in load_demos(", Run()),
    (
        "run_bc(",
        Run(
            [
                (
                    "epochs=20, eval_every=10, eval_episodes=25)",
                    "epochs=1, eval_every=1, eval_episodes=1, demos=2, image_size=32, centre_crop=None, horizon=10)",
                )
            ]
        ),
    ),
    (
        "spark-gym bc --demos",
        Run(
            [
                ("--encoder dinov2-s14", "--encoder vit-micro-random"),
                ("--protocol.seeds 100 200 300", f"{BC_FLAGS} --out-dir runs/bc-cli"),
                ("--oracle ", f"--oracle {BC_FLAGS} --out-dir runs/bc-oracle "),
            ]
        ),
    ),
    ("BCAgent.load(", Run([("num_envs=5", "num_envs=2"), ("episodes=25", "episodes=1")])),
    ("spark-gym probe", Run([("--out probe.json", "--size 32 --holdout 0.5 --out probe.json")])),
    (
        "make_sb3_env(",
        Run(
            [
                ('encoder="dinov2-s14", device="cuda"', 'encoder="vit-micro-random", device="cpu"'),
                (".learn(1_000_000)", ".learn(64)"),
                ('PPO("MlpPolicy", env)', 'PPO("MlpPolicy", env, n_steps=16, batch_size=32)'),
                ("image_size=224", "image_size=32"),
                ('encoder="dinov2-s14", trainable', 'encoder="vit-micro-random", trainable'),
                ("buffer_size=10_000).learn(100_000)", "buffer_size=100, learning_starts=20).learn(40)"),
            ]
        ),
    ),
    ("env_wrapper:", Elsewhere("tests/sb3/test_rl_zoo3.py (the same hyperparameter file, train and enjoy)")),
    ("python -m rl_zoo3.train", Elsewhere("tests/sb3/test_rl_zoo3.py (the same commands, 32 px, 128 steps)")),
    (
        'load_encoder("dinov2-s14"',
        Run(
            [
                (
                    'load_encoder("dinov2-s14", device="cuda", dtype="bfloat16")',
                    'load_encoder("vit-mini-sim", device="cpu", dtype="float32")',
                )
            ]
        ),
    ),
    (
        'launch=LaunchConfig(launcher="ray"',
        Elsewhere("tests/study/test_launch.py (a tiny study on a local 2-CPU Ray cluster and on submitit, = local)"),
    ),
    ("--launch.launcher", Elsewhere("tests/study/test_launch.py (the launchers; paper.py passes launch through)")),
]


@dataclass
class Block:
    line: int
    lang: str
    code: str


def readme_blocks() -> list[Block]:
    text = (ROOT / "README.md").read_text()
    return [
        Block(text[: m.start()].count("\n") + 1, m.group(2), textwrap.dedent(m.group(3))) for m in FENCE.finditer(text)
    ]


def checked_blocks() -> list[tuple[Block, Run | Elsewhere]]:
    """Every README block with its check, in README order; fails on a block without one or with two."""
    blocks = readme_blocks()
    out = []
    for block in blocks:
        matches = [check for marker, check in CHECKS if marker in block.code]
        assert len(matches) == 1, f"README block at line {block.line} matches {len(matches)} checks: add one to CHECKS"
        out.append((block, matches[0]))
    for marker, _ in CHECKS:
        assert sum(marker in b.code for b in blocks) == 1, f"{marker!r} marks no block or several"
    return out


def substituted(block: Block, run: Run) -> str:
    code = block.code
    for old, new in run.subs:
        assert old in code, f"README block at line {block.line} no longer holds {old!r}: update tests/test_readme.py"
        code = code.replace(old, new)
    return code


def test_every_block_is_checked_and_its_substitutions_apply():
    checks = checked_blocks()
    assert len(checks) == len(CHECKS) and len(checks) >= 20
    for block, check in checks:
        if isinstance(check, Run):
            substituted(block, check)
            if check.subs:  # the README says on the block that the test runs it otherwise
                assert "offline test" in block.code, f"README block at line {block.line}: say so in a comment"


@pytest.mark.slow
@pytest.mark.sim
def test_the_readme_blocks_run_in_order(tmp_path):
    path = f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"  # spark-gym and torchrun of this venv
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "PATH": path,
           "MINARI_DATASETS_PATH": str(tmp_path / "minari")}  # fmt: skip
    for block, check in checked_blocks():
        if not isinstance(check, Run):
            continue
        code = substituted(block, check)
        script = tmp_path / f"readme_{block.line}.{'py' if block.lang == 'python' else 'sh'}"
        script.write_text(code)
        cmd = [sys.executable, script.name] if block.lang == "python" else ["bash", "-euo", "pipefail", script.name]
        proc = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=check.timeout)
        assert proc.returncode == 0, f"README block at line {block.line}:\n{code}\n{proc.stderr[-3000:]}"
    assert (tmp_path / "runs" / "spark" / "encoder").is_dir() and (tmp_path / "probe.json").is_file()
