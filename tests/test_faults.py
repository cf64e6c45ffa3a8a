"""Fault injection on the writers: two writers racing for one demo file, a dead writer's leftovers, kill -9 of a
parallel collection (its workers die with it) and of a process replacing an encoder directory (the name always
holds a whole encoder)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from spark_gym.files import host_token, publish_file, remove_stale_staging, replace_directory, staging_path

REPO = Path(__file__).resolve().parents[1]


def dead(pid: int) -> bool:
    """Gone, or a zombie (exited, waiting to be reaped by whoever adopted it)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return True
    return state in ("Z", "X")


def children(pid: int) -> list[int]:
    out = subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True).stdout
    return [int(p) for p in out.split()]


def test_publish_without_replace_never_replaces_a_file_that_appeared(tmp_path):
    target = tmp_path / "result.bin"
    first, second = staging_path(target), staging_path(target)
    first.write_bytes(b"first")
    second.write_bytes(b"second")
    publish_file(first, target, replace=False)
    with pytest.raises(FileExistsError):
        publish_file(second, target, replace=False)
    assert target.read_bytes() == b"first" and second.read_bytes() == b"second" and not first.exists()
    publish_file(second, target, replace=True)
    assert target.read_bytes() == b"second"


def test_stale_staging_of_dead_writers_is_removed_and_live_ones_kept(tmp_path):
    target = tmp_path / "x.hdf5"
    host = host_token()
    done = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    dead_pid = int(done.stdout)  # a process that has exited
    stale = tmp_path / f".x.hdf5.{host}.{dead_pid}.ab12cd34.tmp"
    live = tmp_path / f".x.hdf5.{host}.{os.getppid()}.ab12cd34.tmp"
    other_host = tmp_path / f".x.hdf5.elsewhere.{dead_pid}.ab12cd34.tmp"
    stale_dir = tmp_path / f".x.hdf5.{host}.{dead_pid}.ffff0000.tmp"
    for path in (stale, live, other_host):
        path.write_bytes(b"half")
    stale_dir.mkdir()
    assert sorted(remove_stale_staging(target)) == sorted([stale, stale_dir])
    assert live.exists() and other_host.exists() and not stale.exists() and not stale_dir.exists()


@pytest.mark.sim
def test_two_demo_writers_for_one_path_keep_both_results(tmp_path):
    from spark_gym.demos.collect import collect_demos
    from spark_gym.demos.storage import DemoFile, read_meta
    from spark_gym.demos.writer import DemoWriter

    source = collect_demos("SparkGym/Metaworld-reach-v0", episodes=2, out=tmp_path / "src", noise=0.1,
                           image_size=32, workers=1)  # fmt: skip
    meta = read_meta(source)
    with DemoFile(source) as demos:
        episodes = [demos.episode(i) for i in range(2)]
    target = tmp_path / "race.hdf5"
    first, second = DemoWriter(target), DemoWriter(target)  # both checked before either finished
    first.add(episodes[0])
    second.add(episodes[0])
    second.add(episodes[1])
    first.close(meta)
    with pytest.raises(FileExistsError, match=r"was created by another writer.*2 episodes were kept as"):
        second.close(meta)
    with DemoFile(target) as kept_first:
        assert len(kept_first) == 1  # the first writer's file, not replaced
    (kept,) = [p for p in tmp_path.glob("race.*.hdf5")]
    with DemoFile(kept) as kept_second:
        assert len(kept_second) == 2
        np.testing.assert_array_equal(kept_second.episode(1).actions, episodes[1].actions)
    assert not list(tmp_path.glob(".race.hdf5.*"))  # no staging file left


@pytest.mark.sim
@pytest.mark.slow
def test_kill_9_of_a_parallel_collection_takes_its_workers_with_it(tmp_path):
    cli = [sys.executable, "-m", "spark_gym.cli", "demos", "collect", "--env", "SparkGym/Metaworld-reach-v0",
           "--episodes", "40", "--workers", "2", "--image-size", "32", "--out", str(tmp_path)]  # fmt: skip
    parent = subprocess.Popen(cli, cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        workers: list[int] = []
        while time.monotonic() < deadline and len(workers) < 3:  # two workers and the resource tracker
            time.sleep(0.5)
            workers = children(parent.pid)
        assert len(workers) >= 2, "the collection never started its workers"
        time.sleep(2.0)  # mid-collection
        parent.send_signal(signal.SIGKILL)
        parent.wait()
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not all(dead(p) for p in workers):
            time.sleep(0.5)
        assert all(dead(p) for p in workers), [p for p in workers if not dead(p)]
    finally:
        for pid in [parent.pid, *children(parent.pid)]:
            with __import__("contextlib").suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
    assert not list(tmp_path.glob("*.hdf5"))  # nothing half-written under the real name


SAVER = """
import sys, torch
from spark_gym.encoders import load_encoder
a = load_encoder("vit-micro-random")
b = load_encoder("vit-micro-random")
with torch.no_grad():
    next(b.parameters()).add_(1.0)
a.save_pretrained(sys.argv[1])
print("ready", flush=True)
while True:
    b.save_pretrained(sys.argv[1])
    a.save_pretrained(sys.argv[1])
"""


@pytest.mark.slow
def test_kill_9_while_replacing_an_encoder_directory_leaves_a_whole_encoder(tmp_path):
    from spark_gym.encoders import load_encoder

    target = tmp_path / "encoder"
    rng = np.random.default_rng(0)
    for _ in range(4):
        saver = subprocess.Popen([sys.executable, "-c", SAVER, str(target)], stdout=subprocess.PIPE, text=True)
        assert saver.stdout.readline().strip() == "ready"
        time.sleep(float(rng.uniform(0.2, 1.5)))
        saver.send_signal(signal.SIGKILL)
        saver.wait()
        encoder = load_encoder(target)  # a whole encoder, old or new, never a missing or mixed directory
        assert encoder.embed_dim == 64
    leftovers = [p for p in tmp_path.iterdir() if p.name != "encoder"]
    load_encoder("vit-micro-random").save_pretrained(target)  # the next save clears a dead saver's staging
    assert not [p for p in tmp_path.iterdir() if p.name != "encoder"], leftovers


def test_replace_directory_swaps_whole_directories(tmp_path):
    old, new = tmp_path / "target", staging_path(tmp_path / "target")
    old.mkdir()
    (old / "a").write_text("old")
    new.mkdir()
    (new / "a").write_text("new")
    replace_directory(new, old)
    assert (old / "a").read_text() == "new" and sorted(p.name for p in tmp_path.iterdir()) == ["target"]
