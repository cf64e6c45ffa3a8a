"""Wrapper throughput with batched encoding on one GPU: N sub-envs step in worker processes, the main process runs
one batched encoder forward per step on the GPU (SparkVectorObservationWrapper).

Side by side in one run: the vector env alone (simulate + render), the encoder alone on a batch of N frames, and
the wrapped vector env; ratio = wrapped / (env + encoder) (1.0: no overhead beyond the two parts, < 1 when they
overlap). Random-weight ViT-B/16 (clip-b16-random): speed does not depend on the values.

Run: ``python benchmarks/gpu/wrapper_throughput.py --out $OUT/gpu_wrapper.json`` (about 1-2 minutes).
CPU smoke test: ``--device cpu --encoder vit-micro-random --num-envs 2 --image-size 32 --steps 2 --mode sync``.
"""

from __future__ import annotations

import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tyro

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from results_io import write_results


@dataclass
class Args:
    env_id: str = "SparkGym/Metaworld-assembly-v0"
    encoder: str = "clip-b16-random"
    num_envs: int = 32
    image_size: int = 224
    steps: int = 30
    """Timed steps per variant (after 3 warm-up steps)."""
    dtypes: tuple[str, ...] = ("bfloat16", "float32")
    mode: str = "async"
    """Vector env mode: async (one worker process per env, spawned) or sync."""
    device: str = "cuda"
    out: str = str(Path(__file__).resolve().parents[1] / "results" / "gpu_wrapper.json")


def _timed(step, steps: int) -> float:
    for _ in range(3):
        step()
    times = []
    for _ in range(steps):
        start = time.perf_counter()
        step()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main(args: Args) -> list[dict]:
    import gymnasium as gym
    import torch

    import spark_gym.envs  # noqa: F401  (registers the SparkGym/* ids; sets MUJOCO_GL before mujoco loads)
    from spark_gym.encoders import load_encoder
    from spark_gym.wrappers import FeaturePipeline, SparkVectorObservationWrapper

    kwargs = {"vector_kwargs": {"context": "spawn"}} if args.mode == "async" else {}
    envs = gym.make_vec(args.env_id, num_envs=args.num_envs, vectorization_mode=args.mode,
                        image_size=args.image_size, **kwargs)  # fmt: skip
    envs.reset(seed=0)
    actions = np.zeros((args.num_envs, *envs.single_action_space.shape), np.float32)
    env_s = _timed(lambda: envs.step(actions), args.steps)
    frames = envs.step(actions)[0]["pixels"]
    encoder = load_encoder(args.encoder, device=args.device)
    rows = []
    for dtype in args.dtypes:
        encode = FeaturePipeline(envs.single_observation_space, encoder, num_envs=args.num_envs, dtype=dtype).encode

        def forward(encode=encode):
            encode(frames)
            if args.device.startswith("cuda"):
                torch.cuda.synchronize()

        encoder_s = _timed(forward, args.steps)
        wrapped = SparkVectorObservationWrapper(envs, encoder=encoder, dtype=dtype)
        wrapped.reset(seed=0)
        wrapped_s = _timed(lambda wrapped=wrapped: wrapped.step(actions), args.steps)
        rows.append({
            "env_id": args.env_id, "num_envs": args.num_envs, "dtype": dtype, "env_step_ms": 1e3 * env_s,
            "encoder_ms": 1e3 * encoder_s, "wrapped_step_ms": 1e3 * wrapped_s,
            "ratio": wrapped_s / (env_s + encoder_s), "env_steps_per_s": args.num_envs / wrapped_s,
            "encoded_frames_per_s": args.num_envs / encoder_s,
        })  # fmt: skip
        print(rows[-1])
    envs.close()
    device_name = torch.cuda.get_device_name() if args.device.startswith("cuda") else "cpu"
    write_results("gpu_wrapper", args, rows, args.out, device=device_name, torch=torch.__version__)
    return rows


if __name__ == "__main__":
    main(tyro.cli(Args))
