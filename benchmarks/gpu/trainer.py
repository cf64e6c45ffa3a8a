"""Trainer MFU on one GPU: SPARK (or a Table 6 baseline) training steps of a ViT-B/16 in bf16, on in-memory frames.

Model FLOPs utilisation = (analytic training FLOPs per pair x pairs/s) / the card's dense bf16 peak. The FLOPs are
``model.train_flops_per_sample()`` (checked against torch's FLOP counter in the tests): frozen copy forward, adapted
encoder and decoder forward + backward; attention by its matmuls. Data loading is left out on purpose (frames are
random tensors already on the GPU): this measures the model step, which is what MFU is about. The encoder has random
weights (clip-b16-random is CLIP ViT-B/16's architecture at 224 px): speed does not depend on the values.

Run (one H100/H200; not yet timed on one, estimated well under a minute in eager mode: the model build and CUDA
start dominate, 25 steps of batch 128; ``--compile inductor`` adds the compile time):
    python benchmarks/gpu/trainer.py --out $OUT/gpu_trainer.json
The JSON is written three times (atomically, ``"complete": false`` until the last): before the model is built, after
the warm-up steps (their times), and with the result; a run cut short leaves how far it got.
Smoke test on a CPU: ``--device cpu --encoder vit-micro-random --batch 4 --steps 2 --warmup 1 --peak-tflops 1``.
"""

from __future__ import annotations

import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import torch
import tyro
from rich.console import Console
from rich.table import Table

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from results_io import write_results

from spark_gym.encoders import load_encoder
from spark_gym.trainer import SparkConfig, SparkLossConfig, build_model
from spark_gym.trainer.loop import build_optimizer, build_scheduler

# Dense (no sparsity) bf16 tensor-core peaks from NVIDIA's data sheets, TFLOP/s, matched against the device name.
PEAK_BF16_TFLOPS = {"H200": 989.4, "H100 SXM": 989.4, "H100 NVL": 835.0, "H100 PCIe": 756.0, "H100": 989.4,
                    "A100": 312.0, "L40S": 362.05, "A10G": 70.0, "L4": 121.0}  # fmt: skip


@dataclass
class Args:
    encoder: str = "clip-b16-random"
    """Encoder preset (ViT-B/16 at 224 px by default)."""
    objective: str = "spark"
    """spark, mae or siammae."""
    batch: int = 128
    """Pairs per step."""
    steps: int = 20
    """Timed steps."""
    warmup: int = 5
    """Untimed steps first (cuDNN/cuBLAS autotuning, compilation)."""
    precision: str = "bf16"
    """bf16 (autocast, frozen copy in bf16) or fp32."""
    activation_checkpointing: bool = False
    compile: str | None = None
    """torch.compile backend (e.g. inductor), or None for eager."""
    device: str = "cuda"
    peak_tflops: float | None = None
    """The card's dense peak for the precision, TFLOP/s; looked up from the device name when None."""
    out: str = str(Path(__file__).resolve().parents[1] / "results" / "gpu_trainer.json")


def peak_for(device: torch.device, precision: str, given: float | None) -> tuple[float, str]:
    if given is not None:
        return given, "given"
    if device.type != "cuda":
        raise SystemExit("--peak-tflops is needed off CUDA (no data-sheet peak for a CPU)")
    name = torch.cuda.get_device_name(device)
    for key, tflops in PEAK_BF16_TFLOPS.items():
        if key in name:
            # Without sparsity, the tensor-core tf32/fp32 path is half the bf16 rate on these cards.
            return (tflops if precision == "bf16" else tflops / 2), f"data sheet ({key})"
    raise SystemExit(f"unknown card {name!r}: pass --peak-tflops")


def main(args: Args) -> dict:
    device = torch.device(args.device)
    versions = {"torch": torch.__version__, "cuda": torch.version.cuda}
    write_results("gpu_trainer", args, [], args.out, complete=False, extra={"phase": "building the model"}, **versions)
    torch.backends.cuda.matmul.allow_tf32 = True
    cfg = SparkConfig(
        encoder=args.encoder,
        objective=args.objective,
        data=["in-memory"],
        batch_size=args.batch,
        steps=args.warmup + args.steps,
        warmup_steps=1,
        precision=args.precision,
        activation_checkpointing=args.activation_checkpointing,
        compile=args.compile,
        loss=SparkLossConfig(frozen_dtype="bfloat16" if args.precision == "bf16" else "float32"),
    )
    cfg.validate()
    torch.manual_seed(0)
    model = build_model(load_encoder(cfg.encoder, device=device), cfg.objective, cfg.loss).to(device)
    model.set_checkpointing(cfg.activation_checkpointing)
    optimizer = build_optimizer(model, cfg)
    scheduler = build_scheduler(optimizer, cfg)
    step_fn = model if cfg.compile is None else torch.compile(model, backend=cfg.compile)
    size = model.encoder.image_size
    x = torch.rand(2, args.batch, 3, size, size, device=device)
    masks = model.sample_masks(args.batch, torch.Generator(device=device).manual_seed(0))
    autocast = torch.autocast(device.type, dtype=torch.bfloat16, enabled=args.precision == "bf16")

    def step() -> float:
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        start = time.perf_counter()
        optimizer.zero_grad(set_to_none=True)
        with autocast:
            loss = step_fn(x[0], x[1], masks=masks).loss
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.trainable_parameters(), 1.0)
        optimizer.step()
        scheduler.step()
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        return time.perf_counter() - start

    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    first = [step() for _ in range(args.warmup)]
    write_results("gpu_trainer", args, [], args.out, complete=False,
                  extra={"phase": "timed steps", "warmup_step_s": first}, **versions)  # fmt: skip
    times = [step() for _ in range(args.steps)]
    seconds = statistics.median(times)
    flops = model.train_flops_per_sample()
    peak, peak_source = peak_for(device, args.precision, args.peak_tflops)
    achieved = flops * args.batch / seconds / 1e12
    row = {
        "device": torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu",
        "encoder": args.encoder,
        "objective": args.objective,
        "precision": args.precision,
        "batch": args.batch,
        "activation_checkpointing": args.activation_checkpointing,
        "compile": args.compile,
        "step_s_median": seconds,
        "step_s_min": min(times),
        "first_step_s": first[0] if first else None,
        "pairs_per_s": args.batch / seconds,
        "train_flops_per_pair": flops,
        "achieved_tflops": achieved,
        "peak_tflops": peak,
        "peak_source": peak_source,
        "mfu": achieved / peak,
        "peak_memory_gb": torch.cuda.max_memory_allocated(device) / 2**30 if device.type == "cuda" else None,
        "parameters": model.num_parameters(),
    }
    table = Table(title=f"{row['device']}: {args.objective} on {args.encoder}, {args.precision}, batch {args.batch}")
    for column in ("step s", "pairs/s", "TFLOP/s", "peak", "MFU", "GPU mem GB"):
        table.add_column(column, justify="right")
    memory = f"{row['peak_memory_gb']:.1f}" if row["peak_memory_gb"] is not None else "-"
    table.add_row(f"{seconds:.3f}", f"{row['pairs_per_s']:.0f}", f"{achieved:.1f}", f"{peak:.0f}",
                  f"{row['mfu']:.1%}", memory)  # fmt: skip
    Console(width=120).print(table)
    write_results("gpu_trainer", args, [row], args.out, extra={"phase": "done", "warmup_step_s": first}, **versions)
    return row


if __name__ == "__main__":
    main(tyro.cli(Args))
