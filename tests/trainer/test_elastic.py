"""Elastic torchrun: a worker killed with SIGKILL mid-run, the group restarted by torchrun, the run resumed from its
last checkpoint to the weights and losses of an uninterrupted run; the run folder's lock and the shared checkpoints
folder that restarts rely on."""

from __future__ import annotations

import glob
import json
import os
import re
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import torch

from spark_gym.encoders import load_encoder
from spark_gym.files import exclusive_folder
from spark_gym.trainer import checkpoint as ckpt

from .test_train import ENCODER, cli_args, config, moving_square_clips, one_thread_env

STEPS, SAVE_EVERY = 60, 20  # the kill lands right after step 20's checkpoint: about 40 steps are left to redo
# A fresh store for each attempt: in torchrun's shared one (its default) a restarted group may read the killed
# group's addresses and fail to connect (spark_gym.trainer.distributed.init_distributed says more).
SEPARATE_STORES = {"TORCH_DISABLE_SHARE_RDZV_TCP_STORE": "1"}


@pytest.fixture(scope="module")
def clips(tmp_path_factory) -> Path:
    return moving_square_clips(tmp_path_factory.mktemp("clips"))


def elastic_torchrun(args: list[str], *, restarts: int = 1) -> list[str]:
    return [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2",
            "--max-restarts", str(restarts), *args]  # fmt: skip


def workers(agent: int) -> dict[int, dict[str, str]]:
    """The live child processes of ``agent`` (torchrun's worker processes), pid -> their environment."""
    found = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            parent = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            if parent == agent:
                found[int(entry.name)] = dict(
                    item.split("=", 1) for item in (entry / "environ").read_bytes().decode().split("\0") if "=" in item
                )
        except (OSError, ValueError):  # exited while we looked
            continue
    return found


def trained(out_dir: str) -> tuple[list[dict[str, float]], dict[str, torch.Tensor]]:
    """A finished run's history (without the timing) and its encoder's weights."""
    history = json.loads((Path(out_dir) / "history.json").read_text())
    for entry in history:
        del entry["pairs_per_s"]
    return history, load_encoder(Path(out_dir) / "encoder").state_dict()


@pytest.mark.slow
def test_torchrun_restarts_a_killed_worker_and_the_run_resumes_exactly(tmp_path, clips):
    # The reference is never restarted, so torchrun's shared store cannot hurt it: the trainer only warns.
    reference = config(tmp_path / "reference", clips, steps=STEPS, save_every=SAVE_EVERY)
    done = subprocess.run(elastic_torchrun(["-m", "spark_gym.trainer", *cli_args(reference)]), env=one_thread_env(),
                          capture_output=True, text=True, timeout=600)  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    assert "launch torchrun with TORCH_DISABLE_SHARE_RDZV_TCP_STORE=1" in done.stderr

    killed = config(tmp_path / "killed", clips, steps=STEPS, save_every=SAVE_EVERY)
    agent = subprocess.Popen(elastic_torchrun(["-m", "spark_gym.trainer", *cli_args(killed)]),
                             env={**one_thread_env(), **SEPARATE_STORES}, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)  # fmt: skip
    try:
        folder = Path(killed.out_dir) / "checkpoints"
        deadline = time.time() + 300
        while not ckpt.list_checkpoints(folder) and agent.poll() is None and time.time() < deadline:
            time.sleep(0.02)
        rank1 = [pid for pid, env in workers(agent.pid).items() if env.get("LOCAL_RANK") == "1"]
        assert len(rank1) == 1, f"torchrun's workers: {workers(agent.pid)}"
        os.kill(rank1[0], signal.SIGKILL)
        saved = ckpt.list_checkpoints(folder)
        assert saved and int(saved[-1].stem.split("-")[1]) < STEPS, "the run finished before it could be killed"
        _, err = agent.communicate(timeout=600)
    finally:
        agent.kill()
        agent.wait()
    assert agent.returncode == 0, err[-3000:]
    assert "TORCH_DISABLE_SHARE_RDZV_TCP_STORE" not in err
    assert re.search(r"exitcode: -9\) local_rank: 1 \(pid: " + str(rank1[0]), err), err[-3000:]  # torchrun saw it
    resumed = [int(step) for step in re.findall(r"resuming from \S+step-\d{8}\.pt at step (\d+)", err)]
    assert len(resumed) == 1 and 0 < resumed[0] < STEPS and resumed[0] % SAVE_EVERY == 0, err[-3000:]

    history, weights = trained(killed.out_dir)
    expected_history, expected_weights = trained(reference.out_dir)
    assert [h["step"] for h in history] == list(range(1, STEPS + 1))
    assert history == expected_history  # bit-exact: every loss term, lr and gradient norm
    for name, value in expected_weights.items():
        assert torch.equal(weights[name], value), name


def test_a_dead_trainers_forked_workers_do_not_hold_its_run_folder(tmp_path):
    # A DataLoader worker outlives a trainer killed with kill -9 by seconds; torchrun restarts the trainer sooner.
    hold = textwrap.dedent(f"""
        import os, time
        from spark_gym.files import exclusive_folder
        with exclusive_folder({str(tmp_path)!r}, "a training run"):
            child = os.fork()
            if child == 0:
                time.sleep(600)
                os._exit(0)
            print(child, flush=True)
            time.sleep(600)
        """)
    holder = subprocess.Popen([sys.executable, "-c", hold], stdout=subprocess.PIPE, text=True)
    child = int(holder.stdout.readline())
    # Killing the holder before its child has run the at-fork handlers (possible on a loaded machine) would leave
    # the child's copy of the lock open, which is not the case under test: wait until the child has closed it.
    deadline = time.monotonic() + 30
    while any(str(tmp_path / ".lock") == os.path.realpath(fd) for fd in glob.glob(f"/proc/{child}/fd/*")):
        assert time.monotonic() < deadline, "the forked child still holds the lock file 30 s after the fork"
        time.sleep(0.01)
    try:
        busy = rf"is in use by pid {holder.pid} on .* \(a test\)"
        with pytest.raises(FileExistsError, match=busy), exclusive_folder(tmp_path, "a test"):
            pass
        holder.kill()
        holder.wait()
        assert Path(f"/proc/{child}").exists()  # the forked worker lives on
        with exclusive_folder(tmp_path, "the restarted run"):
            assert (tmp_path / ".lock").read_text().startswith(f"pid {os.getpid()} ")
    finally:
        holder.kill()
        os.kill(child, signal.SIGKILL)


@pytest.mark.slow
def test_processes_that_see_different_checkpoints_refuse_to_resume(tmp_path, clips):
    # Each process gets its own folder, as nodes do when out_dir is a local disk: only rank 0's holds a checkpoint.
    script = tmp_path / "resume.py"
    script.write_text(
        textwrap.dedent(f"""
        from pathlib import Path
        from spark_gym.trainer import SparkConfig, SparkLossConfig
        from spark_gym.trainer.checkpointer import Checkpointer
        from spark_gym.trainer.loop import build_objective, build_optimizer, build_scheduler, init_distributed

        cfg = SparkConfig(encoder={ENCODER!r}, data=[{str(clips)!r}], out_dir="unused", steps=6,
                          loss=SparkLossConfig(decoder_width=64, decoder_depth=2, decoder_heads=4))
        dist = init_distributed("cpu")
        model = build_objective(cfg, "cpu")
        optimizer = build_optimizer(model, cfg)
        folder = Path({str(tmp_path)!r}) / f"node{{dist.rank}}" / "checkpoints"
        checkpointer = Checkpointer(folder, cfg, dist, model=model, optimizer=optimizer,
                                    scheduler=build_scheduler(optimizer, cfg))
        if dist.main:
            checkpointer.save(3, [])
        try:
            checkpointer.resume()
        except ValueError as error:
            print(f"rank {{dist.rank}}: {{error}}", flush=True)
        """)
    )
    done = subprocess.run(elastic_torchrun([str(script)], restarts=0), env=one_thread_env(), capture_output=True,
                          text=True, timeout=600)  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    for rank in (0, 1):
        assert re.search(
            rf"rank {rank}: the processes found different checkpoints in .* \(the step each resumes from, by rank: "
            r"\[3, 0\]\); out_dir must be one folder that every node sees at the same path",
            done.stdout,
        ), done.stdout + done.stderr[-3000:]
