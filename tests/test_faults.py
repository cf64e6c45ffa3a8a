"""Fault injection on the writers: two writers racing for one demo file, a dead writer's leftovers, kill -9 of a
parallel collection (its workers die with it) and of a process replacing an encoder directory (the name always
holds a whole encoder); kill -9 of a process caching BC features and of a trainer writing a checkpoint (nothing
damaged is ever read, the rerun equals an uninterrupted run, the dead writer's leftovers are removed); two processes
writing one feature-cache entry, one encoder directory, one checkpoint name at once.

Where a kill must land at an exact point of a write, the child process stops itself there with a profiler hook
(``PAUSE``: it prints "paused" and waits on stdin) and the test kills it while it waits: the write itself is the
library's own code, unchanged. Other kills land at random moments of a free-running process.
"""

from __future__ import annotations

import json
import logging
import os
import queue
import signal
import subprocess
import sys
import threading
import time
import zipfile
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


# -- processes stopped at an exact point of a write ---------------------------------------------------------------
PAUSE = r"""
import sys


def pause_at(match, nth=1):
    # At the nth profiler event (call, return, c_call) that match(frame, event, arg) accepts, print "paused" and
    # wait for a line on stdin: the test kills the process there, or lets it go on.
    seen = [0]

    def hook(frame, event, arg):
        if match(frame, event, arg):
            seen[0] += 1
            if seen[0] == nth:
                sys.setprofile(None)
                print("paused", flush=True)
                sys.stdin.readline()

    sys.setprofile(hook)


def called(name, event="call"):
    return lambda frame, ev, arg: ev == event and frame.f_code.co_name == name
"""


def one_thread_env() -> dict[str, str]:
    # One thread in every process: CPU kernels may sum in another order with more threads.
    return {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


class Child:
    """A subprocess whose stdout lines ("ready", "paused", "done ...") the test waits for; stderr goes to ``log``."""

    def __init__(self, args: list[str], log: Path) -> None:
        self.log = log
        with open(log, "wb") as err:
            self.proc = subprocess.Popen(args, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=err, text=True,
                                         env=one_thread_env())  # fmt: skip
        self.lines: queue.Queue[str | None] = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.put(line.strip())
        self.lines.put(None)

    def expect(self, word: str, timeout: float = 120) -> str:
        """The next stdout line that starts with ``word`` (fails if the process ends or ``timeout`` passes first)."""
        deadline = time.monotonic() + timeout
        while True:
            try:
                line = self.lines.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                pytest.fail(f"no {word!r} line within {timeout} s; stderr: {self.stderr()}")
            if line is None:
                pytest.fail(f"exited ({self.proc.wait()}) before {word!r}; stderr: {self.stderr()}")
            if line.split()[:1] == [word]:
                return line

    def go(self) -> None:
        self.proc.stdin.write("\n")
        self.proc.stdin.flush()

    def kill(self) -> None:
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait()

    def stderr(self) -> str:
        return self.log.read_text(errors="replace")[-3000:]


@pytest.fixture
def spawn(tmp_path):
    """``spawn(*args)``: a :class:`Child`; every child still running at the end is killed."""
    started: list[Child] = []

    def start(*args: str) -> Child:
        started.append(Child([sys.executable, *args], tmp_path / f"child{len(started)}.log"))
        return started[-1]

    yield start
    for child in started:
        if child.proc.poll() is None:
            child.kill()


@pytest.fixture
def one_torch_thread():
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as the children compute (OMP_NUM_THREADS=1)
    yield
    torch.set_num_threads(threads)


# -- the BC feature cache -----------------------------------------------------------------------------------------
ENV = "SparkGym/Metaworld-reach-v0"
ENCODER = "vit-micro-random"

CACHER = (
    PAUSE
    + r"""
from spark_gym.bc.dataset import cached_features
from spark_gym.demos.storage import load_demos, read_meta
from spark_gym.encoders import load_encoder

demos, cache, point = sys.argv[1:4]
meta = read_meta(demos)
camera = meta.env_kwargs["camera"]
episodes = load_demos(demos, pixels=[(camera, 32)])
encoder = load_encoder("vit-micro-random")
points = {
    "mid-write": (called("write_array"), 2),  # episode_0 is in the staging file, episode_1 not yet
    "before-publish": (called("publish_file"), 1),  # the staging file is whole, the entry not there yet
    "after-publish": (called("publish_file", "return"), 1),  # the entry is in place
}
if point in points:
    pause_at(*points[point])
print("ready", flush=True)
got = cached_features(demos, episodes, encoder, env_id=meta.env_id, env_kwargs=meta.env_kwargs, camera=camera,
                      image_size=32, cache_dir=cache)
print("done", got.from_cache, flush=True)
"""
)


@pytest.fixture(scope="module")
def demo_file(tmp_path_factory) -> Path:
    from spark_gym.demos.collect import collect_demos

    return collect_demos(ENV, episodes=2, out=tmp_path_factory.mktemp("demos"), noise=0.1, image_size=32, workers=1,
                         pixels=True)  # fmt: skip


def features_of(demo_file: Path, cache: Path):
    """``cached_features`` of the demo file's two episodes with vit-micro-random, cached in ``cache``."""
    from spark_gym.bc.dataset import cached_features
    from spark_gym.demos.storage import load_demos, read_meta
    from spark_gym.encoders import load_encoder

    meta = read_meta(demo_file)
    camera = meta.env_kwargs["camera"]
    episodes = load_demos(demo_file, pixels=[(camera, 32)])
    return cached_features(demo_file, episodes, load_encoder(ENCODER), env_id=meta.env_id, env_kwargs=meta.env_kwargs,
                           camera=camera, image_size=32, cache_dir=cache)  # fmt: skip


@pytest.fixture(scope="module")
def reference_features(demo_file, tmp_path_factory) -> list[np.ndarray]:
    """An uninterrupted computation in a fresh cache, on one thread."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        computed = features_of(demo_file, tmp_path_factory.mktemp("reference-cache"))
    finally:
        torch.set_num_threads(threads)
    assert not computed.from_cache and [f.shape for f in computed.features] == [(501, 64), (501, 64)]
    return computed.features


def entry_name(demo_file: Path, tmp_path: Path) -> str:
    """The cache entry's file name (the key does not depend on the cache folder)."""
    return features_of(demo_file, tmp_path / "name-cache").path.name


def stored_arrays(path: Path) -> list[np.ndarray]:
    """Every array of an npz file, read in full (zip checks each member's CRC-32 as it is read)."""
    with np.load(path) as stored:
        return [stored[f"episode_{i}"] for i in range(len(stored.files))]


def assert_equal_features(got: list[np.ndarray], expected: list[np.ndarray]) -> None:
    assert len(got) == len(expected)
    assert all(np.array_equal(a, b) for a, b in zip(got, expected, strict=True))


@pytest.mark.sim
@pytest.mark.slow
@pytest.mark.parametrize("point", ["mid-write", "before-publish", "after-publish", "on-staging-seen", "random-delay"])
def test_kill_9_while_caching_features_never_leaves_a_damaged_entry(point, demo_file, reference_features, spawn,
                                                                    tmp_path, caplog, one_torch_thread):  # fmt: skip
    """A feature-caching process killed at an exact point of its write (``mid-write``: half the zip written;
    ``before-publish``: the staging file whole, not yet renamed; ``after-publish``), as soon as its staging file is
    seen, or at a random moment: the entry's name holds a whole entry or nothing, the rerun's features equal an
    uninterrupted computation's, and the dead writer's staging file is removed."""
    cache = tmp_path / "cache"
    child = spawn("-c", CACHER, str(demo_file), str(cache), point)
    child.expect("ready")
    if point in ("mid-write", "before-publish", "after-publish"):
        child.expect("paused")
    elif point == "on-staging-seen":
        deadline = time.monotonic() + 60
        while child.proc.poll() is None and time.monotonic() < deadline:
            if cache.is_dir() and any(name.endswith(".tmp.npz") for name in os.listdir(cache)):
                break
    else:
        time.sleep(float(np.random.default_rng().uniform(0.0, 0.6)))
    child.kill()
    entry = cache / entry_name(demo_file, tmp_path)
    staging = sorted(cache.glob(f".{entry.name}.*.tmp.npz"))
    if point == "mid-write":
        assert len(staging) == 1 and not zipfile.is_zipfile(staging[0]) and not entry.exists()  # truly half-written
    elif point == "before-publish":
        assert len(staging) == 1 and not entry.exists()
        assert_equal_features(stored_arrays(staging[0]), reference_features)
    elif point == "after-publish":
        assert entry.exists() and not staging
    existed = entry.exists()
    if existed:  # a reader can only ever find a whole entry under the real name
        assert_equal_features(stored_arrays(entry), reference_features)

    with caplog.at_level(logging.WARNING, logger="spark_gym.bc.dataset"):
        again = features_of(demo_file, cache)
    assert "damaged" not in caplog.text  # nothing damaged was found under the entry's name
    assert again.from_cache == existed and again.path == entry
    assert_equal_features(again.features, reference_features)
    assert not list(cache.glob(".*")), "the dead writer's staging file was left behind"
    reread = features_of(demo_file, cache)
    assert reread.from_cache
    assert_equal_features(reread.features, reference_features)


@pytest.mark.sim
@pytest.mark.slow
def test_two_processes_caching_one_entry_at_once_both_succeed(demo_file, reference_features, spawn, tmp_path,
                                                              one_torch_thread):  # fmt: skip
    """Two processes compute the same entry, both stopped with their staging files whole and the entry absent, then
    both let go at once: both succeed, and the entry verifies and equals a single writer's."""
    cache = tmp_path / "cache"
    writers = [spawn("-c", CACHER, str(demo_file), str(cache), "before-publish") for _ in range(2)]
    for writer in writers:
        writer.expect("paused")
    entry = cache / entry_name(demo_file, tmp_path)
    assert len(list(cache.glob(f".{entry.name}.*.tmp.npz"))) == 2 and not entry.exists()  # both mid-write at once
    for writer in writers:
        writer.go()
    for writer in writers:
        assert writer.expect("done") == "done False"  # each computed and published its own copy
        assert writer.proc.wait(timeout=60) == 0, writer.stderr()
    assert_equal_features(stored_arrays(entry), reference_features)
    assert not list(cache.glob(".*"))
    again = features_of(demo_file, cache)
    assert again.from_cache
    assert_equal_features(again.features, reference_features)


# -- encoder directories: two savers at once ----------------------------------------------------------------------
TWO_SAVERS = (
    PAUSE
    + r"""
import os, torch
from spark_gym.encoders import load_encoder

target, shift, point = sys.argv[1], float(sys.argv[2]), sys.argv[3]
encoder = load_encoder("vit-micro-random")
with torch.no_grad():
    next(encoder.parameters()).add_(shift)
points = {
    "before-replace": (called("replace_directory"), 1),  # the staging directory is whole
    # the target was checked and found missing, the rename not yet done
    "at-rename": (lambda f, e, a: e == "c_call" and a is os.replace and f.f_code.co_name == "replace_directory", 1),
}
pause_at(*points[point])
encoder.save_pretrained(target)
print("done", flush=True)
"""
)


def encoder_shift(directory: Path) -> float:
    """Which saver's encoder ``directory`` holds (0.0 or 1.0 added to vit-micro-random's first parameter); loading
    it checks its files' digests."""
    import torch

    from spark_gym.encoders import load_encoder

    saved, base = load_encoder(directory), load_encoder(ENCODER)
    pairs = list(zip(saved.parameters(), base.parameters(), strict=True))
    assert all(torch.equal(a, b) for a, b in pairs[1:])
    for shift in (0.0, 1.0):
        if torch.equal(pairs[0][0], pairs[0][1] + shift):
            return shift
    pytest.fail("the saved encoder is neither saver's")


@pytest.mark.slow
@pytest.mark.parametrize(
    ("existing", "point", "together"),
    [(False, "at-rename", False), (False, "before-replace", True), (True, "before-replace", True)],
    ids=["new-both-found-it-missing", "new-released-together", "existing-released-together"],
)
def test_two_encoder_saves_to_one_directory_leave_one_whole_encoder(existing, point, together, spawn, tmp_path):
    """Two processes ``save_pretrained`` different encoders to one directory, stopped just before the swap (or, for a
    new directory, after both found it missing and before the rename), then let go together or one after the other:
    both succeed, the directory loads (its digests verify) and holds one saver's encoder whole, the last one's when
    they went one after the other, and no staging directory is left."""
    from spark_gym.encoders import load_encoder

    target = tmp_path / "out" / "encoder"
    if existing:
        load_encoder(ENCODER).save_pretrained(target)
    savers = [spawn("-c", TWO_SAVERS, str(target), str(shift), point) for shift in (0.0, 1.0)]
    for saver in savers:
        saver.expect("paused")
    for saver in savers:
        saver.go()
        if not together:
            assert saver.proc.wait(timeout=60) == 0, saver.stderr()
    for saver in savers:
        assert saver.proc.wait(timeout=60) == 0, saver.stderr()
        saver.expect("done")
    shift = encoder_shift(target)
    if not together:
        assert shift == 1.0
    assert [p.name for p in target.parent.iterdir()] == ["encoder"]


# -- trainer checkpoints ------------------------------------------------------------------------------------------
TRAINER = (
    PAUSE
    + r"""
import runpy

point, step = sys.argv[1], int(sys.argv[2])
name = f"step-{step:08d}.pt"
armed = [False]


def saving(frame, event):  # inside save_atomic of the checkpoint of `step`, or after it
    if event == "call" and frame.f_code.co_name == "save_atomic" and frame.f_locals["path"].name == name:
        armed[0] = True
    return armed[0]


points = {
    "mid-torch-save": (lambda f, e, a: saving(f, e) and e == "c_call" and getattr(a, "__name__", "") == "write_record",
                       8),
    "before-digest": (lambda f, e, a: saving(f, e) and e == "call" and f.f_code.co_name == "file_digest", 1),
    "digest-published": (lambda f, e, a: saving(f, e) and e == "return" and f.f_code.co_name == "_write_atomic", 1),
    "before-rotate": (lambda f, e, a: saving(f, e) and e == "call" and f.f_code.co_name == "rotate", 1),
}
pause_at(*points[point])
sys.argv = ["spark_gym.trainer", *sys.argv[3:]]
runpy.run_module("spark_gym.trainer", run_name="__main__", alter_sys=True)
"""
)

STEPS, KILLED_STEP = 4, 3


def trainer_args(clips: Path, out: Path) -> list[str]:
    """A tiny run: vit-micro-random on 32 px clips, a checkpoint every step, the newest two kept."""
    return ["--encoder", ENCODER, "--data", str(clips), "--out-dir", str(out), "--batch-size", "8",
            "--steps", str(STEPS), "--warmup-steps", "2", "--lr", "1e-3", "--log-every", "1", "--save-every", "1",
            "--keep-last", "2", "--no-progress", "--no-tensorboard", "--image-size", "32", "--repeats", "4",
            "--decoder-width", "64", "--decoder-depth", "2", "--decoder-heads", "4"]  # fmt: skip


def train_to_completion(clips: Path, out: Path) -> None:
    done = subprocess.run([sys.executable, "-m", "spark_gym.trainer", *trainer_args(clips, out)], env=one_thread_env(),
                          capture_output=True, text=True, timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]


@pytest.fixture(scope="module")
def clips(tmp_path_factory) -> Path:
    """Four 120-frame clips of a square moving across a dark background."""
    folder = tmp_path_factory.mktemp("clips")
    rng = np.random.default_rng(0)
    for c in range(4):
        clip = np.full((120, 32, 32, 3), 20, np.uint8)
        x0, y0 = rng.integers(0, 24, 2)
        vx, vy = rng.choice([-1, 1], 2) * rng.uniform(0.1, 0.3, 2)
        for t in range(120):
            x, y = int(x0 + vx * t) % 24, int(y0 + vy * t) % 24
            clip[t, y : y + 8, x : x + 8] = (230, 200, 40)
        np.savez(folder / f"clip{c}.npz", frames=clip)
    return folder


@pytest.fixture(scope="module")
def reference_run(clips, tmp_path_factory) -> Path:
    """An uninterrupted run's folder."""
    out = tmp_path_factory.mktemp("reference") / "run"
    train_to_completion(clips, out)
    return out


def history_without_timing(out: Path) -> list[dict[str, float]]:
    return [
        {k: v for k, v in entry.items() if k != "pairs_per_s"}
        for entry in json.loads((out / "history.json").read_text())
    ]


@pytest.mark.slow
@pytest.mark.parametrize("point", ["mid-torch-save", "before-digest", "digest-published", "before-rotate", "random"])
def test_kill_9_while_writing_a_checkpoint_then_rerun_matches_an_uninterrupted_run(point, clips, reference_run, spawn,
                                                                                   tmp_path):  # fmt: skip
    """A trainer killed while it writes the checkpoint of step 3 (mid ``torch.save``; the temporary file whole, no
    digest yet; the digest in place, the checkpoint not yet renamed; renamed, not yet rotated) or at a random moment
    after its first checkpoint: every checkpoint under a real name verifies, the same command rerun to completion
    logs the same history and ends with the same weights as an uninterrupted run, nothing is judged damaged, and the
    dead writer's temporary files are removed."""
    from spark_gym.trainer import checkpoint as ckpt

    out = tmp_path / "run"
    folder = out / "checkpoints"
    if point == "random":
        child = spawn("-m", "spark_gym.trainer", *trainer_args(clips, out))
        deadline = time.monotonic() + 120
        while not ckpt.list_checkpoints(folder) and child.proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        time.sleep(float(np.random.default_rng().uniform(0.0, 1.5)))
    else:
        child = spawn("-c", TRAINER, point, str(KILLED_STEP), *trainer_args(clips, out))
        child.expect("paused")
    child.kill()
    saved = ckpt.list_checkpoints(folder)
    assert all(ckpt.damage(path) is None for path in saved), [ckpt.damage(p) for p in saved]
    temporary = [p for p in folder.iterdir() if p.name.startswith(".")]
    if point != "random":
        published = point == "before-rotate"
        assert [p.name for p in saved][-1] == f"step-{KILLED_STEP if published else KILLED_STEP - 1:08d}.pt"
        digest_written = point in ("digest-published", "before-rotate")
        assert ckpt.digest_path(ckpt.checkpoint_path(folder, KILLED_STEP)).exists() == digest_written
        if point == "mid-torch-save":
            assert len(temporary) == 1 and "torch cannot read it" in ckpt.damage(temporary[0])  # truly partial
        elif not published:
            assert len(temporary) == 1 and ckpt.damage(temporary[0]) is None  # whole, never renamed

    train_to_completion(clips, out)
    assert history_without_timing(out) == history_without_timing(reference_run)
    final = ckpt.list_checkpoints(folder)
    assert [p.name for p in final] == [f"step-{s:08d}.pt" for s in (STEPS - 1, STEPS)]
    for mine, theirs in zip(final, ckpt.list_checkpoints(reference_run / "checkpoints"), strict=True):
        a, b = ckpt.read_verified(mine)[0], ckpt.read_verified(theirs)[0]
        assert a["step"] == b["step"] and a["model"].keys() == b["model"].keys()
        assert all(a["model"][k].equal(b["model"][k]) for k in a["model"])
    assert encoder_weights_equal(out / "encoder", reference_run / "encoder")
    assert not list(folder.glob("*.damaged"))
    left = [p.name for p in folder.iterdir() if p.name.startswith(".")]
    assert not left, f"the dead writer's temporary files were left behind: {left} (at the kill: {temporary})"


def encoder_weights_equal(first: Path, second: Path) -> bool:
    from spark_gym.encoders import load_encoder

    a, b = load_encoder(first).state_dict(), load_encoder(second).state_dict()
    return a.keys() == b.keys() and all(a[k].equal(b[k]) for k in a)


CHECKPOINT_WRITER = (
    PAUSE
    + r"""
from pathlib import Path

import torch

from spark_gym.trainer import checkpoint as ckpt

path, value, point = Path(sys.argv[1]), float(sys.argv[2]), sys.argv[3]
if point == "digest-published":
    pause_at(called("_write_atomic", "return"))  # its digest in place, its checkpoint not yet renamed
print("ready", flush=True)
ckpt.save_atomic({"model": {"w": torch.full((1 << 16,), value)}, "step": 2, "fingerprint": {"encoder": "x"}}, path)
print("done", flush=True)
"""
)


@pytest.mark.slow
def test_two_writers_of_one_checkpoint_never_get_the_other_ones_state_loaded(spawn, tmp_path, caplog):
    """Checkpoints are written by one trainer per run folder and nothing refuses a second trainer on the same
    ``out_dir``. Two writers of one checkpoint name, interleaved so that the first renames its checkpoint after the
    second wrote both its digest and its checkpoint, leave a whole checkpoint with the other writer's digest: resume
    judges it damaged and falls back to the checkpoint before it. Never loaded is a state that does not verify."""
    import torch

    from spark_gym.trainer import checkpoint as ckpt

    first = ckpt.save_atomic({"model": {"w": torch.zeros(4)}, "step": 1, "fingerprint": {"encoder": "x"}},
                             ckpt.checkpoint_path(tmp_path, 1))  # fmt: skip
    path = ckpt.checkpoint_path(tmp_path, 2)
    slow = spawn("-c", CHECKPOINT_WRITER, str(path), "1.0", "digest-published")
    slow.expect("paused")
    fast = spawn("-c", CHECKPOINT_WRITER, str(path), "2.0", "none")
    fast.expect("done")
    assert fast.proc.wait(timeout=60) == 0, fast.stderr()
    slow.go()
    slow.expect("done")
    assert slow.proc.wait(timeout=60) == 0, slow.stderr()
    whole = torch.load(path, weights_only=False)
    assert float(whole["model"]["w"][0]) == 1.0  # the last renamed: the slow writer's, whole
    problem = ckpt.damage(path)
    assert problem is None or "differs from the one written with it" in problem
    with caplog.at_level(logging.WARNING, logger="spark_gym.trainer.checkpoint"):
        state, used = ckpt.load_latest(tmp_path, {"encoder": "x"})
    if problem is None:
        assert used == path and float(state["model"]["w"][0]) == 1.0
    else:  # today: the digest is the fast writer's, so the slow writer's whole checkpoint is set aside
        assert used == first and state["step"] == 1 and "step-00000002.pt is damaged" in caplog.text
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]
