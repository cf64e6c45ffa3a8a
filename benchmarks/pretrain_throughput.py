"""Pretraining speed of every objective on the shipped config (vit-mini, 64 px, batch 128) on this machine.

Each objective's full optimizer step (views or masks drawn, forward, backward, AdamW, the momentum update) is timed
on one fixed random batch, side by side in one run, in fp32 and under bf16 autocast, with ``--threads`` torch threads.
Data loading is left out (the trainer decodes frames in the same process; ``pairs_per_s`` in a run's history
includes it). Results: ``benchmarks/results/pretrain_throughput.json`` and ``.png`` (images/s per objective).

Run: ``python benchmarks/pretrain_throughput.py`` (``--help`` for options).
"""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass, field
from pathlib import Path

import torch
import tyro
from results_io import write_results
from rich.console import Console
from rich.table import Table

from spark_gym.encoders import load_encoder
from spark_gym.trainer import SparkLossConfig, build_model
from spark_gym.trainer.ssl import SSLConfig

RESULTS = Path(__file__).parent / "results"


@dataclass
class Args:
    objectives: list[str] = field(default_factory=lambda: ["mae", "siammae", "dino", "mocov3", "simclr", "spark"])
    """Objectives to time."""
    encoder: str = "vit-mini-random"
    """The architecture (speed does not depend on the weights' values)."""
    batch_size: int = 128
    """Images (pairs) per step."""
    precisions: list[str] = field(default_factory=lambda: ["fp32", "bf16"])
    """fp32, and bf16 autocast."""
    steps: int = 8
    """Timed steps per case (after 2 warm-up steps); the median is reported."""
    threads: int = 1
    """torch threads (the background runs use 1)."""
    out: str = str(RESULTS / "pretrain_throughput.json")
    """Where the JSON goes (the figure goes beside it)."""


def measure(objective: str, precision: str, args: Args) -> dict:
    torch.manual_seed(0)
    encoder = load_encoder(args.encoder)
    loss = SparkLossConfig(decoder_width=128, decoder_depth=2, decoder_heads=4)
    model = build_model(encoder, objective, loss, SSLConfig(hidden_dim=1024, dino_out_dim=4096))
    optimizer = torch.optim.AdamW(model.trainable_parameters(), lr=1e-4)
    size = encoder.image_size
    x_t, x_tk = torch.rand(args.batch_size, 3, size, size), torch.rand(args.batch_size, 3, size, size)
    dtype = torch.bfloat16 if precision == "bf16" else None
    times = []
    for i in range(args.steps + 2):
        start = time.perf_counter()
        masks = model.sample_masks(args.batch_size, torch.Generator().manual_seed(i))
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=dtype is not None):
            out = model(x_t, x_tk, masks=masks)
        optimizer.zero_grad(set_to_none=True)
        out.loss.backward()
        optimizer.step()
        model.after_step(i + 1, 1000)
        times.append(time.perf_counter() - start)
    step = statistics.median(times[2:])
    return {
        "objective": objective,
        "precision": precision,
        "step_s": step,
        "images_per_s": args.batch_size / step,
        "train_gflops_per_image": model.train_flops_per_sample() / 1e9,
    }


def figure(rows: list[dict], path: Path) -> Path | None:
    from spark_gym.plotting import subplots

    made = subplots(1, figsize=(7.0, 3.2))
    if made is None:
        return None
    fig, axes = made
    ax = axes[0][0]
    objectives = list(dict.fromkeys(r["objective"] for r in rows))
    precisions = list(dict.fromkeys(r["precision"] for r in rows))
    width = 0.8 / len(precisions)
    for j, precision in enumerate(precisions):
        values = [next(r["images_per_s"] for r in rows if r["objective"] == o and r["precision"] == precision)
                  for o in objectives]  # fmt: skip
        ax.bar([i + (j - (len(precisions) - 1) / 2) * width for i in range(len(objectives))], values, width,
               label=precision)  # fmt: skip
    ax.set_xticks(range(len(objectives)), objectives)
    ax.set_ylabel("images / s (one optimizer step)")
    ax.set_title("pretraining speed, vit-mini 64 px, batch 128, 1 CPU thread", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def main(args: Args) -> list[dict]:
    torch.set_num_threads(args.threads)
    rows = [measure(o, p, args) for o in args.objectives for p in args.precisions]
    table = Table(title=f"pretraining step, {args.encoder}, batch {args.batch_size}, {args.threads} thread(s)")
    for column in ("objective", "precision", "step (s)", "images/s", "GFLOP/image (train)", "bf16 / fp32"):
        table.add_column(column, justify="right")
    for row in rows:
        fp32 = next(r for r in rows if r["objective"] == row["objective"] and r["precision"] == "fp32")
        ratio = row["images_per_s"] / fp32["images_per_s"]
        table.add_row(row["objective"], row["precision"], f"{row['step_s']:.3f}", f"{row['images_per_s']:.0f}",
                      f"{row['train_gflops_per_image']:.2f}", f"{ratio:.2f}")  # fmt: skip
    Console().print(table)
    path = write_results("pretrain_throughput", args, rows, args.out, torch=torch.__version__, threads=args.threads)
    plot = figure(rows, path.with_suffix(".png"))
    if plot is not None:
        print(f"wrote {plot}")
    return rows


if __name__ == "__main__":
    main(tyro.cli(Args))
