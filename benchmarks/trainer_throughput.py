"""SPARK training step on this machine: pairs/s, peak memory, and the time of each part.

For each encoder and precision the script times, on the same random pair batch:
- frozen: f_theta0 on x_t and x_{t+k} (no grad),
- adapted: f_theta on x_t plus the hint patches of x_{t+k}, forward and backward,
- decoder: the decoder's forward and backward on fixed inputs,
- step: one full optimizer step (forward, backward, AdamW),
and prints step / (frozen + adapted + decoder): what gluing the parts together and the AdamW update cost. Encoders have
random weights: speed does not depend on the weights' values. Results: benchmarks/results/trainer_throughput.json.

Run: ``python benchmarks/trainer_throughput.py`` (``--help`` for options).
"""

from __future__ import annotations

import contextlib
import os
import resource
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
from spark_gym.trainer.model import SparkLossConfig, SparkModel

RESULTS = Path(__file__).parent / "results"


@dataclass
class Args:
    encoders: list[str] = field(default_factory=lambda: ["vit-tiny-random", "vit-small-random"])
    """Encoders to time (ViT-Ti/16 and ViT-S/16 at 224 px)."""
    precisions: list[str] = field(default_factory=lambda: ["fp32", "bf16"])
    """fp32, or bf16 autocast for the whole step (frozen copy included)."""
    batch: int = 8
    """Pairs per step."""
    repeats: int = 3
    """Timed repetitions per part (after one warm-up); the median counts."""
    decoder_width: int = 512
    decoder_depth: int = 8
    out: str = str(RESULTS / "trainer_throughput.json")


def _timed(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def measure(name: str, precision: str, args: Args) -> dict:
    cfg = SparkLossConfig(
        decoder_width=args.decoder_width,
        decoder_depth=args.decoder_depth,
        frozen_dtype="bfloat16" if precision == "bf16" else "float32",
    )
    model = SparkModel(load_encoder(name), cfg)
    optimizer = torch.optim.AdamW(model.trainable_parameters(), lr=1e-4)
    size = model.encoder.image_size
    generator = torch.Generator().manual_seed(0)
    x_t = torch.rand(args.batch, 3, size, size, generator=generator)
    x_tk = torch.rand(args.batch, 3, size, size, generator=generator)
    visible, masked = model.sample_masks(args.batch, generator)

    def autocast():
        return torch.autocast("cpu", dtype=torch.bfloat16) if precision == "bf16" else contextlib.nullcontext()

    def frozen() -> None:
        with torch.no_grad(), autocast():
            model.frozen(x_t)
            model.frozen(x_tk)

    def adapted() -> None:
        with autocast():
            out = model.encoder(x_t)
            hints = model.encoder.forward_tokens(model.encoder.embed(x_tk), keep=visible)
            (out.patches.float().mean() + out.cls.float().mean() + hints.patches.float().mean()).backward()
        model.zero_grad(set_to_none=True)

    with torch.no_grad():
        cls = model.encoder(x_t).cls.detach()
        hints = model.encoder.forward_tokens(model.encoder.embed(x_tk), keep=visible).patches.detach()

    def decoder() -> None:
        with autocast():
            model.decoder(cls, hints, visible, masked).float().mean().backward()
        model.zero_grad(set_to_none=True)

    def step() -> None:
        optimizer.zero_grad(set_to_none=True)
        with autocast():
            loss = model(x_t, x_tk, masks=(visible, masked)).loss
        loss.backward()
        optimizer.step()

    parts = {part.__name__: _timed(part, args.repeats) for part in (frozen, adapted, decoder, step)}
    summed = parts["frozen"] + parts["adapted"] + parts["decoder"]
    return {
        "encoder": name,
        "precision": precision,
        "batch": args.batch,
        **{f"{k}_s": v for k, v in parts.items()},
        "pairs_per_s": args.batch / parts["step"],
        "step_over_parts": parts["step"] / summed,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "parameters": model.num_parameters(),
        "flops_per_pair_forward": model.flops_per_sample(),
    }


def main(args: Args) -> list[dict]:
    rows = [measure(name, precision, args) for name in args.encoders for precision in args.precisions]
    table = Table(
        title=f"SPARK step on {os.cpu_count()} CPUs, {torch.get_num_threads()} threads, batch {args.batch} "
        f"pairs, decoder {args.decoder_depth}x{args.decoder_width} (random-weight encoders)"
    )
    for column in (
        "encoder",
        "precision",
        "frozen s",
        "adapted f+b s",
        "decoder f+b s",
        "step s",
        "step / parts",
        "pairs/s",
        "peak RSS MB",
    ):
        table.add_column(column, justify="right")
    for r in rows:
        table.add_row(
            r["encoder"],
            r["precision"],
            f"{r['frozen_s']:.2f}",
            f"{r['adapted_s']:.2f}",
            f"{r['decoder_s']:.2f}",
            f"{r['step_s']:.2f}",
            f"{r['step_over_parts']:.2f}",
            f"{r['pairs_per_s']:.2f}",
            f"{r['peak_rss_mb']:.0f}",
        )
    Console(width=150).print(table)
    write_results("trainer_throughput", args, rows, args.out, torch=torch.__version__)
    return rows


if __name__ == "__main__":
    main(tyro.cli(Args))
