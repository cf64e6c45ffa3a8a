"""Wrapper throughput with batched encoding on one GPU: N sub-envs step in worker processes, the main process runs
one batched encoder forward per step on the GPU (SparkVectorObservationWrapper).

Side by side in one run: the vector env alone (simulate + render), the encoder alone on a batch of N frames, and
the wrapped vector env; ratio = wrapped / (env + encoder) (1.0: no overhead beyond the two parts, < 1 when they
overlap). Random-weight ViT-B/16 (clip-b16-random): speed does not depend on the values.

A worker can stop answering: EGL renderers in several spawned processes on one card can all block in their first
``mjr_readPixels`` (reported with 8 processes on H200s, mujoco issue 3444). So the measurement runs in attempts, each
in a child process, in order until one finishes: the default ``--attempts 32 8 2 osmesa:8`` is 32 sub-envs under the
inherited MUJOCO_GL (EGL), then 8, then 2, then 8 under OSMesa (software GL: slower frames, no GPU context). Three
guards, innermost first: every reset and step of the async vector env waits at most ``--reset-timeout`` /
``--step-timeout`` s for its workers (gymnasium's ``reset_wait``/``step_wait(timeout=...)``), and a silent worker
abandons the attempt, its workers killed; each attempt has its own limit (``--attempt-timeouts``), after which this
process kills the child and every process under it (a hang while the workers start or close); run.sh's stage timeout
kills the whole process group last. The JSON is rewritten atomically after every measured setting and every attempt:
``attempts`` (each one's sub-envs, MUJOCO_GL, status, wall time and why it was abandoned), ``measured_by`` (the
attempt whose rows are ``results``) and ``complete``.

Run: ``python benchmarks/gpu/wrapper_throughput.py --out $OUT/gpu_wrapper.json`` (under a minute when the first
attempt answers; at most the sum of ``--attempt-timeouts``, 180 s, when every attempt hangs).
CPU smoke test: ``--device cpu --encoder vit-micro-random --attempts 2 --attempt-timeouts 150 --image-size 32
--steps 2 --dtypes float32``.
Test hook (how the tests reproduce hung workers on a CPU): ``SPARK_GPU_WRAPPER_TEST_HANG=GL:N`` makes the sub-envs of
every attempt under MUJOCO_GL=GL with at least N sub-envs sleep in their first step; ``GL:N:start`` makes them sleep
while their workers make them (a hang only the attempt's own limit catches); several rules, comma-separated, the
first that matches applies.
"""

from __future__ import annotations

import contextlib
import functools
import json
import multiprocessing
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import tyro

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from results_io import write_json_atomic, write_results

GL_BACKENDS = ("egl", "osmesa", "glfw")
HUNG = 3  # the child's exit status when a worker stopped answering
TEST_HANG = "SPARK_GPU_WRAPPER_TEST_HANG"


@dataclass
class Args:
    env_id: str = "SparkGym/Metaworld-assembly-v0"
    encoder: str = "clip-b16-random"
    attempts: tuple[str, ...] = ("32", "8", "2", "osmesa:8")
    """Sub-env counts to try in order until one finishes: N (under the inherited MUJOCO_GL) or GL:N (MUJOCO_GL=GL)."""
    attempt_timeouts: tuple[float, ...] = (60.0, 40.0, 30.0, 50.0)
    """Seconds each attempt may take from start to close: one per attempt, or one value for all."""
    reset_timeout: float = 20.0
    """Seconds a reset of the async vector env waits for every worker (the first reset renders: GL contexts)."""
    step_timeout: float = 10.0
    """Seconds a step waits for every worker (a 224 px step takes milliseconds)."""
    image_size: int = 224
    steps: int = 30
    """Timed steps per variant (after 3 warm-up steps)."""
    dtypes: tuple[str, ...] = ("bfloat16", "float32")
    mode: str = "async"
    """Vector env mode: async (one worker process per env, spawned) or sync (no worker, no step timeout)."""
    device: str = "cuda"
    out: str = str(Path(__file__).resolve().parents[1] / "results" / "gpu_wrapper.json")


class WorkerHang(RuntimeError):
    """A worker of the async vector env did not answer in time."""


class Cut(Exception):
    """This process got SIGTERM (run.sh's stage timeout)."""


def parse_attempt(text: str) -> tuple[str | None, int]:
    """``"8"`` -> ``(None, 8)`` (the inherited MUJOCO_GL), ``"osmesa:8"`` -> ``("osmesa", 8)``."""
    gl, _, count = text.rpartition(":")
    if not count.isdigit() or int(count) < 1 or (gl and gl not in GL_BACKENDS):
        raise ValueError(f"--attempts: {text!r} is not N or GL:N (N >= 1 sub-envs, GL one of {', '.join(GL_BACKENDS)})")
    return gl or None, int(count)


def attempt_plan(args: Args) -> list[dict[str, Any]]:
    """One dict per attempt (label, mujoco_gl, num_envs, limit_s), in order; bad arguments raise ValueError."""
    if args.mode not in ("async", "sync"):
        raise ValueError(f"--mode: {args.mode!r} is neither async nor sync")
    if not args.attempts:
        raise ValueError("--attempts: give at least one, e.g. --attempts 32 8")
    limits = args.attempt_timeouts * len(args.attempts) if len(args.attempt_timeouts) == 1 else args.attempt_timeouts
    if len(limits) != len(args.attempts) or min(limits) <= 0:
        raise ValueError(
            f"--attempt-timeouts: {args.attempt_timeouts} are not one positive value or one per attempt "
            f"({len(args.attempts)}: {' '.join(args.attempts)})"
        )
    inherited = os.environ.get("MUJOCO_GL", "egl")
    plan = []
    for text, limit in zip(args.attempts, limits, strict=True):
        gl, count = parse_attempt(text)
        plan.append({"attempt": text, "mujoco_gl": gl or inherited, "num_envs": count, "limit_s": float(limit)})
    return plan


# The child: one attempt, in its own process.


class AnswerWithin(gym.vector.VectorWrapper):
    """An async vector env whose reset and step wait at most ``reset_timeout`` / ``step_timeout`` s for every worker,
    else raise :class:`WorkerHang` naming the workers that did not answer."""

    def __init__(self, env: gym.vector.AsyncVectorEnv, reset_timeout: float, step_timeout: float) -> None:
        super().__init__(env)
        self.reset_timeout, self.step_timeout = reset_timeout, step_timeout

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> Any:
        self.env.reset_async(seed=seed, options=options)
        return self._wait(self.env.reset_wait, self.reset_timeout, "reset")

    def step(self, actions: Any) -> Any:
        self.env.step_async(actions)
        return self._wait(self.env.step_wait, self.step_timeout, "step")

    def _wait(self, wait: Any, timeout: float, call: str) -> Any:
        try:
            return wait(timeout=timeout)
        except multiprocessing.TimeoutError:
            silent = [i for i, pipe in enumerate(self.env.unwrapped.parent_pipes) if not pipe.poll(0)]
            raise WorkerHang(
                f"{call}_wait timed out after {timeout:g} s: worker(s) {silent} of {self.num_envs} did not answer"
            ) from None


def _test_hang(where: str, env: gym.Env) -> gym.Env:
    """The test hook's sub-env: in a worker, ``"start"`` sleeps for an hour while the env is made; ``"step"`` returns
    an env whose first step does, like a worker stuck in a GL call."""

    class HangInStep(gym.Wrapper):
        def step(self, action: Any) -> Any:
            time.sleep(3600)
            return super().step(action)

    if where == "start":
        if multiprocessing.parent_process() is not None:  # a worker, not the vector env's own probe of the spaces
            time.sleep(3600)
        return env
    return HangInStep(env)


def _test_hang_for(gl: str, num_envs: int) -> str | None:
    """Where the first rule of ``SPARK_GPU_WRAPPER_TEST_HANG`` (``GL:N[:start|:step]``, comma-separated) that matches
    this attempt makes its sub-envs hang; None when none does."""
    for rule in filter(None, os.environ.get(TEST_HANG, "").split(",")):
        rule_gl, _, rest = rule.partition(":")
        count, _, where = rest.partition(":")
        rule_gl, rule_from = parse_attempt(f"{rule_gl}:{count}")
        if not rule_gl or where not in ("", "start", "step"):
            raise ValueError(f"{TEST_HANG}: {rule!r} is not GL:N, GL:N:start or GL:N:step")
        if rule_gl == gl and num_envs >= rule_from:
            return where or "step"
    return None


def _kill_workers(envs: gym.vector.VectorEnv, wait: float = 5.0) -> None:
    """SIGKILL the vector env's worker processes and reap them, waiting at most ``wait`` s in all."""
    processes = getattr(envs.unwrapped, "processes", [])
    for process in processes:
        if process.is_alive():
            process.kill()
    deadline = time.monotonic() + wait
    for process in processes:
        process.join(max(0.0, deadline - time.monotonic()))


def _close_within(envs: gym.vector.VectorEnv, timeout: float) -> None:
    """``envs.close()``, with the workers killed if they have not closed after ``timeout`` s (a GL teardown that
    never returns): ``close`` then sees their pipes break."""
    timer = threading.Timer(timeout, _kill_workers, args=(envs,))
    timer.daemon = True
    timer.start()
    try:
        envs.close()
    except (EOFError, OSError):
        print(f"workers did not close within {timeout:g} s: killed", flush=True)
    finally:
        timer.cancel()


def _timed(step, steps: int) -> float:
    for _ in range(3):
        step()
    times = []
    for _ in range(steps):
        start = time.perf_counter()
        step()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def measure(args: Args, num_envs: int, save: Any) -> list[dict]:
    """The benchmark with ``num_envs`` sub-envs; ``save(**record_changes)`` after every phase and measured setting."""
    import torch

    import spark_gym.envs  # noqa: F401  (registers the SparkGym/* ids)
    from spark_gym.encoders import load_encoder
    from spark_gym.wrappers import FeaturePipeline, SparkVectorObservationWrapper

    gl = os.environ.get("MUJOCO_GL", "egl")
    kwargs: dict[str, Any] = {"vector_kwargs": {"context": "spawn"}} if args.mode == "async" else {}
    if (where := _test_hang_for(gl, num_envs)) is not None:
        kwargs["wrappers"] = [functools.partial(_test_hang, where)]
    save(phase="starting workers")
    envs = gym.make_vec(args.env_id, num_envs=num_envs, vectorization_mode=args.mode,
                        image_size=args.image_size, **kwargs)  # fmt: skip
    save(phase="first reset", worker_pids=[p.pid for p in getattr(envs.unwrapped, "processes", [])])
    if args.mode == "async":
        envs = AnswerWithin(envs, args.reset_timeout, args.step_timeout)
    try:
        envs.reset(seed=0)
        actions = np.zeros((num_envs, *envs.single_action_space.shape), np.float32)
        save(phase="env alone")
        env_s = _timed(lambda: envs.step(actions), args.steps)
        frames = envs.step(actions)[0]["pixels"]
        save(phase="loading the encoder", env_step_ms=1e3 * env_s)
        encoder = load_encoder(args.encoder, device=args.device)
        device_name = torch.cuda.get_device_name() if args.device.startswith("cuda") else "cpu"
        save(machine={"device": device_name, "torch": torch.__version__})
        rows = []
        for dtype in args.dtypes:
            save(phase=f"encoder alone, {dtype}")
            encode = FeaturePipeline(envs.single_observation_space, encoder, num_envs=num_envs, dtype=dtype).encode

            def forward(encode=encode):
                encode(frames)
                if args.device.startswith("cuda"):
                    torch.cuda.synchronize()

            encoder_s = _timed(forward, args.steps)
            save(phase=f"wrapped, {dtype}")
            wrapped = SparkVectorObservationWrapper(envs, encoder=encoder, dtype=dtype)
            wrapped.reset(seed=0)
            wrapped_s = _timed(lambda wrapped=wrapped: wrapped.step(actions), args.steps)
            rows.append({
                "env_id": args.env_id, "num_envs": num_envs, "mujoco_gl": gl, "mode": args.mode, "dtype": dtype,
                "env_step_ms": 1e3 * env_s, "encoder_ms": 1e3 * encoder_s, "wrapped_step_ms": 1e3 * wrapped_s,
                "ratio": wrapped_s / (env_s + encoder_s), "env_steps_per_s": num_envs / wrapped_s,
                "encoded_frames_per_s": num_envs / encoder_s,
            })  # fmt: skip
            print(rows[-1], flush=True)
            save(rows=rows)
    except WorkerHang:
        _kill_workers(envs)
        raise
    except BaseException:
        _close_within(envs, args.reset_timeout)
        raise
    save(phase="closing")
    _close_within(envs, args.reset_timeout)
    return rows


def run_attempt(spec_path: Path) -> int:
    """The child's entry point: the attempt described in ``spec_path``; its record goes to ``spec["record"]``."""
    spec = json.loads(spec_path.read_text())
    args = Args(**{key: tuple(v) if isinstance(v, list) else v for key, v in spec["args"].items()})
    record: dict[str, Any] = {"status": "running", "phase": "starting", "rows": [], "worker_pids": [], "reason": None}

    def save(**changes: Any) -> None:
        record.update(changes)
        write_json_atomic(spec["record"], record)

    save()
    try:
        measure(args, spec["num_envs"], save)
    except WorkerHang as exc:
        save(status="hung", reason=f"{exc} (phase: {record['phase']}); killed its workers")
        print(f"attempt abandoned: {record['reason']}", flush=True)
        sys.stdout.flush()
        sys.stderr.flush()
        # Not a normal exit: interpreter teardown closes the vector env again and terminates EGL, either of which
        # can wait on a process stuck in the driver. The record is written; leave at once.
        os._exit(HUNG)
    except Exception as exc:
        save(status="failed", reason=f"{type(exc).__name__}: {exc} (phase: {record['phase']})")
        raise
    save(status="ok", phase="done")
    return 0


# The parent: the attempts in order, each in a child under its own limit.


def _process_tree(pid: int) -> list[int]:
    """``pid`` and every process below it (Linux /proc), parents first."""
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = Path(f"/proc/{entry}/stat").read_text()
            except OSError:
                continue
            parent = int(stat.rsplit(")", 1)[1].split()[1])
            children.setdefault(parent, []).append(int(entry))
    tree, index = [pid], 0
    while index < len(tree):
        tree.extend(children.get(tree[index], []))
        index += 1
    return tree


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"  # a zombie has exited; whoever adopted it reaps it


def _kill_tree(proc: subprocess.Popen) -> tuple[int, list[int]]:
    """SIGKILL the child and every process below it; how many were killed, and any still alive a second later."""
    tree = _process_tree(proc.pid)
    for pid in tree:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
    proc.wait()
    deadline = time.monotonic() + 2.0  # SIGKILL lands when a process next leaves the kernel: give it a moment
    while (alive := [pid for pid in tree if _alive(pid)]) and time.monotonic() < deadline:
        time.sleep(0.05)
    return len(tree), alive


def _on_sigterm(signum: int, frame: Any) -> None:
    raise Cut


def run_attempts(args: Args, plan: list[dict[str, Any]], folder: Path) -> list[dict[str, Any]]:
    """Run ``plan`` in order until an attempt finishes; each entry gains status, reason, wall_s, rows; the JSON is
    rewritten whenever a child reports progress."""
    done: list[dict[str, Any]] = []
    for index, entry in enumerate(plan):
        entry.update(status="running", reason=None, wall_s=None, rows=[])
        done.append(entry)
        print(f"attempt {index + 1}/{len(plan)}: {entry['num_envs']} sub-envs, MUJOCO_GL={entry['mujoco_gl']}, "
              f"limit {entry['limit_s']:g} s", flush=True)  # fmt: skip
        publish(args, done)
        _run_child(args, entry, folder / f"attempt-{index}", done)
        publish(args, done)
        print(f"attempt {index + 1}: {entry['status']} after {entry['wall_s']:.1f} s"
              + (f": {entry['reason']}" if entry["reason"] else ""), flush=True)  # fmt: skip
        if entry["status"] == "ok":
            break
    return done


def _run_child(args: Args, entry: dict[str, Any], stem: Path, done: list[dict[str, Any]]) -> None:
    """One attempt in a child process under ``entry["limit_s"]``; sets the entry's status, reason and wall_s."""
    spec, record_path = stem.with_suffix(".json"), stem.with_suffix(".record.json")
    spec.write_text(json.dumps({"args": asdict(args), "num_envs": entry["num_envs"], "record": str(record_path)}))
    env = {**os.environ, "MUJOCO_GL": entry["mujoco_gl"], "PYTHONUNBUFFERED": "1"}
    env.pop("PYOPENGL_PLATFORM", None)  # mujoco's OSMesa module refuses a PyOpenGL platform other than its own
    if entry["mujoco_gl"] in ("egl", "osmesa"):
        env["PYOPENGL_PLATFORM"] = entry["mujoco_gl"]
    start = time.monotonic()
    proc = subprocess.Popen([sys.executable, __file__, "--one-attempt", str(spec)], env=env)
    child: dict[str, Any] = {}
    rc: int | None = None
    try:
        while rc is None and time.monotonic() - start < entry["limit_s"]:
            try:
                rc = proc.wait(timeout=0.5)
            except subprocess.TimeoutExpired:
                child = _merge(entry, record_path, child, args, done)
    except Cut:
        _kill_tree(proc)
        _merge(entry, record_path, child, args, done)
        entry.update(status="cut", wall_s=time.monotonic() - start,
                     reason=f"SIGTERM (run.sh's stage timeout) in phase {entry.get('phase')!r}")  # fmt: skip
        publish(args, done)
        raise
    killed, alive = _kill_tree(proc) if rc is None else (0, [])
    child = _merge(entry, record_path, child, args, done)
    entry["wall_s"] = time.monotonic() - start
    if rc is None:
        still = f"; still alive: {alive}" if alive else ""
        phase = entry.get("phase", "starting")
        entry.update(status="timed out", reason=f"no result within its {entry['limit_s']:g} s limit (phase: {phase}); "
                     f"killed it and the {killed - 1} processes under it{still}")  # fmt: skip
    elif rc == 0 and child.get("status") == "ok":
        entry["status"] = "ok"
    elif rc == HUNG:
        entry.update(status="hung", reason=child.get("reason"))
    else:
        entry.update(status="failed", reason=child.get("reason") or f"exited with rc {rc} (see the log)")


def _merge(entry: dict, record_path: Path, seen: dict, args: Args, done: list[dict]) -> dict:
    """Fold the child's record into its attempt entry (and rewrite the JSON) when it changed since ``seen``."""
    try:
        child = json.loads(record_path.read_text())
    except (OSError, ValueError):
        return seen
    if child != seen:
        entry.update(phase=child["phase"], rows=child["rows"], worker_pids=child["worker_pids"])
        for key in ("env_step_ms", "machine"):
            if key in child:
                entry[key] = child[key]
        publish(args, done)
    return child


def publish(args: Args, attempts: list[dict[str, Any]]) -> None:
    """The JSON: the rows of the last attempt that has any (the finished one when there is one), and every attempt."""
    source = next((a for a in reversed(attempts) if a["rows"]), None)
    complete = bool(attempts) and attempts[-1]["status"] == "ok"
    extra = {"measured_by": source["attempt"] if source else None, "attempts": attempts}
    machine = (source or {}).get("machine", {})
    write_results("gpu_wrapper", args, source["rows"] if source else [], args.out, complete=complete, extra=extra,
                  **machine)  # fmt: skip


def main(args: Args) -> int:
    plan = attempt_plan(args)
    signal.signal(signal.SIGTERM, _on_sigterm)
    with tempfile.TemporaryDirectory(prefix="gpu-wrapper-") as folder:
        try:
            attempts = run_attempts(args, plan, Path(folder))
        except Cut:
            return 128 + signal.SIGTERM
    return 0 if attempts[-1]["status"] == "ok" else 1


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--one-attempt":  # a child that run_attempts started
        sys.exit(run_attempt(Path(sys.argv[2])))
    sys.exit(main(tyro.cli(Args)))
