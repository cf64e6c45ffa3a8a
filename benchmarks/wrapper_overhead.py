"""What the wrapper adds on top of the work it must do: wrapped step / (bare env step + bare encoder forward).

For each case (single env, an N-env vector env; float32 and bfloat16) the three timings run side by
side, interleaved round by round, on the same frames:

- bare env: ``env.step`` of an env that renders ``rgb_array`` frames (pixels included),
- bare encoder: ``encoder(frames)`` under ``torch.inference_mode`` on the frames that env produced,
- wrapped: the same env behind ``SparkObservationWrapper`` / ``SparkVectorObservationWrapper``,
- inline: a hand-written loop doing env step then encoder forward, what a user would write without
  us. ``wrapped / inline`` isolates the wrapper's own cost from the cost of interleaving rendering
  and inference on the same cores (caches, thread wake-ups), which ``wrapped / (env + encoder)`` includes.

Target: ratio <= 1.03. Results go to ``benchmarks/results/wrapper_overhead.json``. The encoder has
random weights: speed does not depend on the weights' values.

Run: ``python benchmarks/wrapper_overhead.py`` (``--help`` for options).
"""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass, field
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
import tyro
from results_io import write_results
from rich.console import Console
from rich.table import Table

from spark_gym.encoders import load_encoder
from spark_gym.wrappers import SparkObservationWrapper, SparkVectorObservationWrapper

RESULTS = Path(__file__).parent / "results"


@dataclass
class Args:
    env_id: str = "InvertedPendulum-v5"
    """A MuJoCo env that renders rgb_array frames."""
    encoder: str = "vit-tiny-random"
    """Encoder spec (ViT-Ti/16 at 224 px by default)."""
    image_size: int = 224
    """Rendered frame side, pixels."""
    num_envs: int = 8
    """Sub-envs of the vector case."""
    dtypes: list[str] = field(default_factory=lambda: ["float32", "bfloat16"])
    """Compute dtypes to measure."""
    rounds: int = 8
    """Rounds per case (times ``steps`` calls of each variant, interleaved call by call)."""
    steps: int = 20
    """Calls per variant per round."""
    threads: int = 0
    """torch threads (0: torch's default)."""
    out: str = str(RESULTS / "wrapper_overhead.json")
    """JSON output path."""


def _camera() -> dict:
    # A fixed look-at point: frames do not depend on when the renderer was created.
    return {"distance": 2.04, "lookat": [0.0, 0.0, 0.3]}


def _single(args: Args) -> gym.Env:
    return gym.make(
        args.env_id,
        render_mode="rgb_array",
        width=args.image_size,
        height=args.image_size,
        default_camera_config=_camera(),
    )


def _vector(args: Args) -> gym.vector.VectorEnv:
    return gym.make_vec(
        args.env_id,
        num_envs=args.num_envs,
        vectorization_mode="sync",
        render_mode="rgb_array",
        width=args.image_size,
        height=args.image_size,
        default_camera_config=_camera(),
        wrappers=[gym.wrappers.AddRenderObservation],
    )


class _Stepper:
    """Steps an env with a fixed action sequence, resetting on episode end (resets are not timed)."""

    def __init__(self, env, seed: int) -> None:
        self.env = env
        self.vector = isinstance(env, gym.vector.VectorEnv)
        env.reset(seed=seed)
        env.action_space.seed(seed)
        self.actions = [env.action_space.sample() * 0.1 for _ in range(64)]
        self.i = 0

    def step(self):
        obs, _, term, trunc, _ = self.env.step(self.actions[self.i % len(self.actions)])
        self.i += 1
        if not self.vector and (term or trunc):
            self.env.reset()
        return obs


def _frames_of(env, obs) -> np.ndarray:
    return obs if isinstance(env, gym.vector.VectorEnv) else env.render()[None]


def measure_case(args: Args, encoder, dtype: str, vector: bool) -> dict:
    make = _vector if vector else _single
    bare_env = make(args)
    wrapper = SparkVectorObservationWrapper if vector else SparkObservationWrapper
    wrapped_env = wrapper(make(args), encoder=encoder, dtype=dtype)
    inline_env = make(args)
    bare, wrapped, inline = _Stepper(bare_env, 0), _Stepper(wrapped_env, 0), _Stepper(inline_env, 0)
    frames = _frames_of(bare_env, bare.step())

    def env_step() -> None:
        nonlocal frames
        frames = _frames_of(bare_env, bare.step())  # a pixel env's step includes its pixels

    def encoder_forward() -> None:
        batch = torch.from_numpy(np.ascontiguousarray(frames))
        with torch.inference_mode():
            encoder(batch, dtype=dtype).cls.float().cpu().numpy()

    def inline_step() -> None:
        batch = torch.from_numpy(np.ascontiguousarray(_frames_of(inline_env, inline.step())))
        with torch.inference_mode():
            encoder(batch, dtype=dtype).cls.float().cpu().numpy()

    calls = (env_step, encoder_forward, wrapped.step, inline_step)
    for _ in range(3):  # warm-up: renderer contexts, allocator, kernels
        for fn in calls:
            fn()
    # Interleave call by call, rotating the order, so drift in clock speed or a noisy neighbour hits
    # every variant alike; the median per variant counts.
    times: list[list[float]] = [[] for _ in calls]
    for i in range(args.rounds * args.steps):
        order = [(i + j) % len(calls) for j in range(len(calls))]
        for k in order:
            start = time.perf_counter()
            calls[k]()
            times[k].append(time.perf_counter() - start)
    for env in (bare_env, wrapped_env, inline_env):
        env.close()
    env_ms, enc_ms, wrap_ms, inline_ms = (1000 * statistics.median(t) for t in times)
    return {
        "case": f"vector x{args.num_envs}" if vector else "single env",
        "dtype": dtype,
        "batch": args.num_envs if vector else 1,
        "env_ms": env_ms,
        "encoder_ms": enc_ms,
        "wrapped_ms": wrap_ms,
        "inline_ms": inline_ms,
        "ratio": wrap_ms / (env_ms + enc_ms),
        "ratio_vs_inline": wrap_ms / inline_ms,
        "calls_per_variant": len(times[0]),
        "p90_ms": {
            name: 1000 * statistics.quantiles(t, n=10)[-1]
            for name, t in zip(("env", "encoder", "wrapped", "inline"), times, strict=True)
        },
    }


def main(args: Args) -> list[dict]:
    if args.threads:
        torch.set_num_threads(args.threads)
    encoder = load_encoder(args.encoder)
    rows = [measure_case(args, encoder, dtype, vector) for vector in (False, True) for dtype in args.dtypes]
    table = Table(
        title=f"wrapper overhead: {args.env_id} at {args.image_size} px, {args.encoder} "
        f"(random weights), {torch.get_num_threads()} torch threads"
    )
    columns = (
        "case",
        "dtype",
        "env step ms",
        "encoder ms",
        "sum ms",
        "inline ms",
        "wrapped ms",
        "wrapped/sum (target <= 1.03)",
        "wrapped/inline",
    )
    for column in columns:
        table.add_column(column, justify="right")
    for r in rows:
        table.add_row(
            r["case"],
            r["dtype"],
            f"{r['env_ms']:.2f}",
            f"{r['encoder_ms']:.2f}",
            f"{r['env_ms'] + r['encoder_ms']:.2f}",
            f"{r['inline_ms']:.2f}",
            f"{r['wrapped_ms']:.2f}",
            f"{r['ratio']:.3f}",
            f"{r['ratio_vs_inline']:.3f}",
        )
    Console(width=140).print(table)
    write_results(
        "wrapper_overhead", args, rows, args.out, torch=torch.__version__, torch_threads=torch.get_num_threads()
    )
    return rows


if __name__ == "__main__":
    main(tyro.cli(Args))
