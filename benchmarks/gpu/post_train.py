"""A short SPARK post-training run on one GPU through the real trainer (data loading, bf16 autocast, checkpoints).

Writes ``--clips`` synthetic 30 fps clips (a textured square moving over noise, uint8 .npz, ``--size`` px) and runs
``spark_gym.trainer.train`` on them with a ViT-B/16-sized random encoder (``clip-b16-random``) and the paper's
decoder (8 x 512). Reports end-to-end pairs/s (DataLoader workers included) and the loss at the first and last
logged step. Random weights: speed and plumbing, not representation quality.

Run: ``python benchmarks/gpu/post_train.py --out $OUT/gpu_post_train.json`` (not yet timed on a GPU; estimated 1-2
minutes on an H100: writing 32 clips of 120 frames, about 0.6 GB, then 60 steps of batch 256). The JSON is written
before the clips, before training (``"complete": false``, with how long the clips took) and with the result.
CPU smoke test: ``--device cpu --encoder vit-micro-random --size 32 --batch 8 --steps 2 --workers 0 --precision fp32``.
"""

from __future__ import annotations

import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tyro

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from results_io import write_results

from spark_gym.trainer import SparkConfig, SparkLossConfig, train
from spark_gym.trainer.data import PairSampling


@dataclass
class Args:
    encoder: str = "clip-b16-random"
    batch: int = 256
    """Pairs per step."""
    steps: int = 60
    workers: int = 8
    """DataLoader workers."""
    precision: str = "bf16"
    device: str = "cuda"
    clips: int = 32
    frames: int = 120
    size: int = 224
    out: str = str(Path(__file__).resolve().parents[1] / "results" / "gpu_post_train.json")


def synthetic_clips(folder: Path, count: int, frames: int, size: int, seed: int = 0) -> Path:
    """``count`` clips: a textured square moving on a random path over a static noise background."""
    rng = np.random.default_rng(seed)
    side = size // 4
    for i in range(count):
        background = rng.integers(0, 80, size=(size, size, 3), dtype=np.uint8)
        patch = rng.integers(120, 256, size=(side, side, 3), dtype=np.uint8)
        start, velocity = rng.uniform(0, size - side, 2), rng.uniform(-2, 2, 2)
        clip = np.repeat(background[None], frames, axis=0)
        for t in range(frames):
            y, x = (np.abs((start + velocity * t) % (2 * (size - side)) - (size - side))).astype(int)
            clip[t, y : y + side, x : x + side] = patch
        np.savez(folder / f"clip-{i:03d}.npz", frames=clip, fps=np.float64(30.0))
    return folder


def main(args: Args) -> dict:
    import torch

    device_name = torch.cuda.get_device_name() if args.device.startswith("cuda") else "cpu"
    machine = {"device": device_name, "torch": torch.__version__}
    write_results("gpu_post_train", args, [], args.out, complete=False, extra={"phase": "writing clips"}, **machine)
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "clips").mkdir()
        start = time.perf_counter()
        clips = synthetic_clips(Path(tmp) / "clips", args.clips, args.frames, args.size)
        progress = {"phase": "training", "clips_s": time.perf_counter() - start}
        write_results("gpu_post_train", args, [], args.out, complete=False, extra=progress, **machine)
        cfg = SparkConfig(
            encoder=args.encoder,
            data=[str(clips)],
            out_dir=str(Path(tmp) / "run"),
            sampling=PairSampling(image_size=args.size),
            loss=SparkLossConfig(frozen_dtype="bfloat16" if args.precision == "bf16" else "float32"),
            batch_size=args.batch,
            steps=args.steps,
            warmup_steps=min(10, args.steps - 1),
            precision=args.precision,
            device=args.device,
            num_workers=args.workers,
            log_every=max(1, args.steps // 10),
            save_every=args.steps,
            progress=False,
            tensorboard=False,
        )
        start = time.perf_counter()
        result = train(cfg)
        wall = time.perf_counter() - start
    history = result.history
    steady = [h["pairs_per_s"] for h in history[1:]] or [history[-1]["pairs_per_s"]]
    row = {
        "encoder": args.encoder,
        "batch": args.batch,
        "steps": args.steps,
        "precision": args.precision,
        "wall_s": wall,
        "pairs_per_s_steady": float(np.median(steady)),
        "pairs_per_s_overall": args.batch * args.steps / wall,
        "loss_first": history[0]["loss"],
        "loss_last": history[-1]["loss"],
        "note": "random-weight encoder on synthetic clips: throughput and plumbing, not quality",
    }
    print(row)
    write_results("gpu_post_train", args, [row], args.out, extra={**progress, "phase": "done"}, **machine)
    return row


if __name__ == "__main__":
    main(tyro.cli(Args))
