"""The SPARK training loop, as a few plain functions: ``build_optimizer``, ``build_scheduler``,
``build_data``, ``train``. One process or many (``torchrun``: DDP, gloo on CPU, nccl on CUDA).

Determinism: the clips of every step, their pairs, crops and flips, and the visible-patch masks are
pure functions of (seed, step), drawn for the global batch and then split between processes; so a
resumed run continues the loss sequence of an uninterrupted one exactly, and N processes compute
the same update as one process with the same global batch.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import random
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from spark_gym.errors import require

from . import checkpoint as ckpt
from .config import SSL_OBJECTIVES, SparkConfig
from .data import PairDataset
from .factory import build_model
from .objective import PostTrainingObjective
from .sources import build_source


@dataclass
class TrainResult:
    """What ``train`` returns.

    Attributes:
        encoder_dir: the adapted encoder, saved with ``save_pretrained`` (load it with ``load_encoder``).
        history: one dict per logged step: step, loss, loss_da, loss_r, lr, grad_norm, pairs_per_s.
        checkpoint: the last checkpoint written.
    """

    encoder_dir: Path
    history: list[dict[str, float]] = field(default_factory=list)
    checkpoint: Path | None = None


# -- distributed ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class Dist:
    rank: int = 0
    world: int = 1
    local_rank: int = 0

    @property
    def main(self) -> bool:
        return self.rank == 0


def init_distributed(device: str) -> Dist:
    """Join the process group torchrun set up (env:// rendezvous), or run alone."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world == 1:
        return Dist()
    import torch.distributed as tdist

    if not tdist.is_initialized():
        tdist.init_process_group(backend="nccl" if device.startswith("cuda") else "gloo")
    return Dist(tdist.get_rank(), tdist.get_world_size(), int(os.environ.get("LOCAL_RANK", "0")))


# -- data --------------------------------------------------------------------------------------
class _EpochIndexed(torch.utils.data.Dataset):
    """Index ``epoch * n + i`` -> item ``i`` of epoch ``epoch``; works inside DataLoader workers."""

    def __init__(self, dataset: PairDataset) -> None:
        self.dataset = dataset

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, virtual: int) -> dict[str, Any]:
        epoch, index = divmod(int(virtual), len(self.dataset))
        return self.dataset.sample(index, epoch)


class StepPlan:
    """Which clips each process reads at each step: a pure function of (seed, step)."""

    def __init__(self, num_clips: int, clips_per_step: int, seed: int, dist: Dist, accum_steps: int) -> None:
        if num_clips < clips_per_step:
            raise ValueError(
                f"the data holds {num_clips} usable clips but one step needs {clips_per_step} "
                "(batch_size / sampling.repeats); lower batch_size or add data"
            )
        self.num_clips, self.clips_per_step, self.seed = num_clips, clips_per_step, seed
        self.dist, self.accum_steps = dist, accum_steps
        self.steps_per_epoch = num_clips // clips_per_step

    def global_clips(self, step: int) -> np.ndarray:
        epoch, j = divmod(step, self.steps_per_epoch)
        order = np.random.default_rng([self.seed, epoch]).permutation(self.num_clips)
        return epoch * self.num_clips + order[j * self.clips_per_step : (j + 1) * self.clips_per_step]

    def micro_batches(self, step: int) -> list[np.ndarray]:
        """This process's virtual indices for ``step``, split into ``accum_steps`` micro-batches."""
        mine = np.array_split(self.global_clips(step), self.dist.world)[self.dist.rank]
        return np.array_split(mine, self.accum_steps)


def build_data(cfg: SparkConfig, dist: Dist) -> tuple[PairDataset, StepPlan]:
    dataset = PairDataset(build_source(cfg.data, cfg.data_fps), cfg.sampling, seed=cfg.seed)
    dataset.check(limit=cfg.check_clips or None)
    plan = StepPlan(len(dataset), cfg.batch_size // cfg.sampling.repeats, cfg.seed, dist, cfg.accum_steps)
    return dataset, plan


def steps_for_epochs(epochs: float, plan: StepPlan) -> int:
    """Optimizer steps of ``epochs`` passes over the clips: ``round(epochs * clips / clips per step)``, at least 1."""
    return max(1, round(epochs * plan.num_clips / plan.clips_per_step))


def _batches(dataset: PairDataset, plan: StepPlan, start: int, stop: int, cfg: SparkConfig) -> Iterator[Any]:
    sampler = [mb.tolist() for step in range(start, stop) for mb in plan.micro_batches(step)]
    loader = torch.utils.data.DataLoader(
        _EpochIndexed(dataset),
        batch_sampler=sampler,
        num_workers=cfg.num_workers,
        pin_memory=cfg.device.startswith("cuda"),
        persistent_workers=cfg.num_workers > 0,
    )
    return iter(loader)


# -- optimisation -------------------------------------------------------------------------------
def build_optimizer(model: PostTrainingObjective, cfg: SparkConfig) -> torch.optim.Optimizer:
    """AdamW over the trainable parameters; no weight decay on biases, norms, tokens, position embeddings."""
    decay, no_decay = [], []
    for param in model.trainable_parameters():
        (no_decay if param.ndim < 2 else decay).append(param)
    lr = cfg.lr * cfg.batch_size / 256
    groups = [{"params": decay, "weight_decay": cfg.weight_decay}, {"params": no_decay, "weight_decay": 0.0}]
    return torch.optim.AdamW(groups, lr=lr, betas=cfg.betas)


def build_scheduler(optimizer: torch.optim.Optimizer, cfg: SparkConfig) -> torch.optim.lr_scheduler.LambdaLR:
    """Linear warm-up, then cosine decay to ``min_lr_ratio`` at ``cfg.steps``."""

    def factor(step: int) -> float:
        if step < cfg.warmup_steps:
            return (step + 1) / cfg.warmup_steps
        progress = (step - cfg.warmup_steps) / max(1, cfg.steps - cfg.warmup_steps)
        return cfg.min_lr_ratio + (1 - cfg.min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * min(1.0, progress)))

    return torch.optim.lr_scheduler.LambdaLR(optimizer, factor)


def _global_masks(
    model: PostTrainingObjective, cfg: SparkConfig, step: int, rows: np.ndarray
) -> tuple[torch.Tensor, ...]:
    """This process's rows of the per-sample random draws (visible/masked patch indices; the self-supervised
    objectives' augmentation uniforms), drawn for the whole global batch."""
    generator = torch.Generator().manual_seed(cfg.seed * 1_000_003 + step)
    index = torch.as_tensor(rows, dtype=torch.long)
    return tuple(draw[index] for draw in model.sample_masks(cfg.batch_size, generator))


def _rng_state() -> dict[str, Any]:
    return {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate()}


def _set_rng_state(state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])
    random.setstate(state["python"])


# -- the loop -----------------------------------------------------------------------------------
def train(cfg: SparkConfig) -> TrainResult:
    """Post-train ``cfg.encoder`` with ``cfg.objective`` (SPARK by default); return where the adapted encoder was saved.

    Resumes from the newest checkpoint in ``cfg.out_dir`` when ``cfg.resume`` is set. Stops with
    ``FloatingPointError`` if the loss becomes NaN or infinite, keeping the last good checkpoint.
    """
    from spark_gym.encoders import load_encoder

    dist = init_distributed(cfg.device)
    cfg.validate(dist.world)
    device = f"cuda:{dist.local_rank}" if cfg.device.startswith("cuda") and dist.world > 1 else cfg.device
    out = Path(cfg.out_dir)
    folder = out / "checkpoints"
    torch.manual_seed(cfg.seed)
    model = build_model(load_encoder(cfg.encoder, device=device), cfg.objective, cfg.loss, cfg.ssl).to(device)
    model.set_checkpointing(cfg.activation_checkpointing)
    optimizer = build_optimizer(model, cfg)
    dataset, plan = build_data(cfg, dist)
    if cfg.epochs is not None:
        cfg = dataclasses.replace(cfg, steps=steps_for_epochs(cfg.epochs, plan))
    scheduler = build_scheduler(optimizer, cfg)
    start, history = 0, []
    latest = ckpt.load_latest(folder, cfg.fingerprint(), main=dist.main) if cfg.resume else None
    if latest is not None:
        state, resumed_from = latest
        missing, unexpected = model.load_state_dict(state["model"], strict=False)
        # The frozen copy is not saved (it is rebuilt from cfg.encoder); anything else missing is damage.
        if unexpected or any(not key.startswith("frozen.") for key in missing):
            raise ValueError(
                f"checkpoint {str(resumed_from)!r} does not match the model: missing "
                f"{[k for k in missing if not k.startswith('frozen.')][:3]}, unexpected {unexpected[:3]}"
            )
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        _set_rng_state(state["rng"])
        start, history = int(state["step"]), list(state["history"])
    if dist.main:
        cfg.write(out / "config.json")
    wrapped: nn.Module = model
    if dist.world > 1:
        wrapped = nn.parallel.DistributedDataParallel(model, device_ids=[dist.local_rank] if "cuda" in device else None)
    if cfg.compile is not None:
        wrapped = torch.compile(wrapped, backend=cfg.compile)
    writer = _tensorboard(out, cfg, dist)
    run = _wandb(out, cfg, dist)
    bar = _progress(cfg, dist, start)
    pairs_per_micro = cfg.batch_size // (dist.world * cfg.accum_steps)
    last_checkpoint: Path | None = latest[1] if latest is not None else None
    batches = _batches(dataset, plan, start, cfg.steps, cfg) if start < cfg.steps else iter(())
    model.train()
    tick = time.perf_counter()
    for step in range(start, cfg.steps):
        optimizer.zero_grad(set_to_none=True)
        totals: dict[str, float] = {}
        for micro in range(cfg.accum_steps):
            batch = next(batches)
            frames = batch["frames"].to(device, non_blocking=True).flatten(0, 1)  # (pairs, 2, 3, S, S)
            first = (dist.rank * cfg.accum_steps + micro) * pairs_per_micro
            draws = _global_masks(model, cfg, step, np.arange(first, first + frames.shape[0]))
            with _autocast(cfg, device):
                output = wrapped(frames[:, 0], frames[:, 1], masks=tuple(d.to(device) for d in draws))
            (output.loss / cfg.accum_steps).backward()
            for key, value in {"loss": output.loss, **output.terms}.items():
                totals[key] = totals.get(key, 0.0) + float(value.detach()) / cfg.accum_steps
        totals = _all_reduce_mean(totals, dist)
        if not all(math.isfinite(v) for v in totals.values()):
            raise FloatingPointError(
                f"the loss became {totals['loss']} at step {step}; the last good checkpoint is {last_checkpoint}. "
                "Lower lr, keep grad_clip on, or train in fp32"
            )
        params = model.trainable_parameters()
        grad_norm = float(torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip if cfg.grad_clip > 0 else math.inf))
        optimizer.step()
        scheduler.step()
        done = step + 1
        model.after_step(done, cfg.steps)
        if done % cfg.log_every == 0 or done == cfg.steps:
            now = time.perf_counter()
            entry = {
                "step": done,
                **totals,
                "lr": optimizer.param_groups[0]["lr"],
                "grad_norm": grad_norm,
                "pairs_per_s": cfg.batch_size * (done - max(start, done - cfg.log_every)) / (now - tick),
            }
            tick = now
            history.append(entry)
            if writer is not None:
                for key, value in entry.items():
                    if key != "step":
                        writer.add_scalar(f"train/{key}", value, done)
            if run is not None:
                run.log({f"train/{key}": value for key, value in entry.items() if key != "step"}, step=done)
        if bar is not None:
            bar.update(1)
            bar.set_postfix(loss=f"{totals['loss']:.4f}", lr=f"{optimizer.param_groups[0]['lr']:.2e}")
        if dist.main and (done % cfg.save_every == 0 or done == cfg.steps):
            last_checkpoint = _save(model, optimizer, scheduler, cfg, done, history, folder)
    if bar is not None:
        bar.close()
    if writer is not None:
        writer.close()
    if run is not None:
        run.finish()
    encoder_dir = out / "encoder"
    if dist.main:
        (out / "history.json").write_text(json.dumps(history, indent=1))
        model.result_encoder().save_pretrained(
            encoder_dir,
            provenance={
                "trainer": cfg.objective,
                "steps": cfg.steps,
                "batch_size": cfg.batch_size,
                "data": list(cfg.data),
                "base": cfg.encoder,
                "loss": {k: v for k, v in vars(cfg.loss).items()},
                **({"ssl": dataclasses.asdict(cfg.ssl)} if cfg.objective in SSL_OBJECTIVES else {}),
            },
        )
    if dist.world > 1:
        import torch.distributed as tdist

        tdist.barrier()
    return TrainResult(encoder_dir=encoder_dir, history=history, checkpoint=last_checkpoint)


def _save(
    model: PostTrainingObjective,
    optimizer: Any,
    scheduler: Any,
    cfg: SparkConfig,
    step: int,
    history: list,
    folder: Path,
) -> Path:
    trainable = {k: v for k, v in model.state_dict().items() if not k.startswith("frozen.")}
    bad = [k for k, v in trainable.items() if v.is_floating_point() and not torch.isfinite(v).all()]
    if bad:
        previous = ckpt.list_checkpoints(folder)
        raise FloatingPointError(
            f"parameters became nan/inf at step {step} ({bad[0]} and {len(bad) - 1} more); not saved. The last good "
            f"checkpoint is {previous[-1] if previous else None}. Lower lr, keep grad_clip on, or train in fp32"
        )
    state = {
        "model": trainable,
        "optimizer": optimizer.state_dict(),
        "scheduler": scheduler.state_dict(),
        "step": step,
        "history": history,
        "rng": _rng_state(),
        "fingerprint": cfg.fingerprint(),
    }
    path = ckpt.save_atomic(state, ckpt.checkpoint_path(folder, step))
    ckpt.rotate(folder, cfg.keep_last)
    return path


def _autocast(cfg: SparkConfig, device: str):
    if cfg.precision == "bf16":
        return torch.autocast(device_type=torch.device(device).type, dtype=torch.bfloat16)
    import contextlib

    return contextlib.nullcontext()


def _all_reduce_mean(values: dict[str, float], dist: Dist) -> dict[str, float]:
    if dist.world == 1:
        return values
    import torch.distributed as tdist

    tensor = torch.tensor(list(values.values()), dtype=torch.float64)
    tdist.all_reduce(tensor)
    return dict(zip(values, (tensor / dist.world).tolist(), strict=True))


def _tensorboard(out: Path, cfg: SparkConfig, dist: Dist) -> Any:
    if not (cfg.tensorboard and dist.main):
        return None
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # tensorboard is in the train extra
        return None
    return SummaryWriter(str(out / "tensorboard"))


def _wandb(out: Path, cfg: SparkConfig, dist: Dist) -> Any:
    if cfg.wandb_project is None or not dist.main:
        return None
    wandb: Any = require("wandb", "wandb")  # TensorBoard logging needs neither this nor an account
    return wandb.init(project=cfg.wandb_project, dir=str(out), config=cfg.to_dict(), name=out.name, resume="allow")


def _progress(cfg: SparkConfig, dist: Dist, start: int) -> Any:
    if not (cfg.progress and dist.main):
        return None
    try:
        from tqdm import tqdm
    except ImportError:
        return None
    return tqdm(total=cfg.steps, initial=start, desc="spark", unit="step", dynamic_ncols=True)
