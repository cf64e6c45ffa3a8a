"""Pretrain a small sim-foundation ViT from scratch, probe it on the held-out paper tasks, and ship it as a preset.

Stages (each resumes what an earlier, interrupted run left):

1. ``corpus``: rollout video of every registered non-paper task (``spark_gym.demos.corpus``); the 15 paper tasks are
   held out entirely.
2. ``train``: self-supervised pretraining of the random-weight base (``vit-mini-random``) on that corpus with
   one objective (``mae``, ``siammae``, ``dino``, ``mocov3``, ``simclr``), through the SPARK trainer: exact resume,
   NaN guard, atomic checkpoints.
3. ``probe``: the ridge probe (CLS features -> true state) on expert demos of the paper tasks, for the pretrained
   encoder and its random-weight twin, written to ``<out>/probe.json``.
4. ``ship`` (``--ship vit-mini-sim``): the encoder directory copied into ``spark_gym/encoders/weights/<name>/`` with a
   model card (``card.json`` and ``README.md``: data, objective, steps, wall time, seed, commit, SHA-256, probe).
5. ``report``: every objective probed in ``out_dir`` side by side (probe R^2, steps, wall time, images/s, final loss)
   in ``benchmarks/results/pretrain_sim.{md,json}`` and their loss curves in ``pretrain_sim.png``.

Example:
    python benchmarks/pretrain_sim.py --objective mae --steps 20000              # corpus, train, probe
    python benchmarks/pretrain_sim.py --objective mae --steps 20000 --ship vit-mini-sim
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from spark_gym.trainer.ssl import SSLConfig

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))

PROBE_TASKS = (
    "SparkGym/Metaworld-assembly-v0",
    "SparkGym/Metaworld-bin-picking-v0",
    "SparkGym/Metaworld-button-press-topdown-v0",
    "SparkGym/Metaworld-drawer-open-v0",
    "SparkGym/Metaworld-hammer-v0",
)
STAGES = ("corpus", "train", "probe", "ship", "report")
PROBE_DIMS = 7
"""The probe's targets: Meta-World's state[:7] (hand xyz, gripper, object xyz); the full 39-d state's later dims
(quaternions, the previous step, the goal) barely vary within 2 held-out episodes and swing the R^2 mean."""


@dataclass
class Args:
    """Sim-foundation pretraining (issue: a pretrained embedded encoder)."""

    objective: str = "mae"
    """Self-supervised objective: mae, siammae, dino, mocov3 or simclr."""
    base: str = "vit-mini-random"
    """The architecture, with its random initial weights (its random-weight twin is the probe's reference)."""
    out_dir: str = "runs/pretrain-sim"
    """Run folder: <objective>/ (trainer run), probe.json."""
    corpus_dir: str = "runs/sim-corpus"
    """Where the corpus is (built there when missing)."""
    episodes_per_task: int = 8
    """Corpus clips per non-paper task."""
    corpus_tasks: tuple[str, ...] = ()
    """A subset of the non-paper tasks (default: all 68)."""
    clip_steps: int = 120
    """Env steps per corpus clip."""
    steps: int = 20000
    """Optimizer steps."""
    batch_size: int = 128
    """Images (pairs) per step."""
    lr: float = 1.5e-3
    """Base learning rate per 256 (the run uses lr * batch_size / 256)."""
    warmup_steps: int = 500
    """Linear warm-up steps."""
    weight_decay: float = 0.05
    """AdamW weight decay."""
    betas: tuple[float, float] = (0.9, 0.95)
    """AdamW betas (MAE's; DINO's are (0.9, 0.999))."""
    grad_clip: float = 1.0
    """Max gradient norm (DINO's recipe: 3.0)."""
    ssl: SSLConfig = field(default_factory=lambda: SSLConfig(hidden_dim=1024, dino_out_dim=4096))
    """dino / mocov3 / simclr: views, heads, temperatures, momentum, multi-crop."""
    decoder_width: int = 128
    """Decoder width (MAE / SiamMAE)."""
    decoder_depth: int = 2
    """Decoder blocks (MAE / SiamMAE)."""
    decoder_heads: int = 4
    """Decoder heads (MAE / SiamMAE)."""
    seed: int = 0
    """Seed of the trainer (data order, masks, heads)."""
    threads: int = 1
    """torch intra-op threads (1 on a shared CPU)."""
    workers: int = 1
    """Corpus and demo processes."""
    probe_tasks: tuple[str, ...] = PROBE_TASKS
    """Held-out paper tasks the probe reads (expert demos, top_cap2)."""
    probe_episodes: int = 10
    """Demos per probed task (the last 20% are scored)."""
    stages: tuple[str, ...] = ("corpus", "train", "probe")
    """Stages to run, in order; ``ship`` is added by --ship."""
    ship: str | None = None
    """Preset name to ship the encoder as (e.g. vit-mini-sim)."""
    ship_dir: str | None = None
    """Where shipped weights go (default: spark_gym/encoders/weights, inside the package)."""
    notes: dict[str, str] = field(default_factory=dict)
    """Free-form notes copied into the card."""


def _size(base: str) -> int:
    from spark_gym.encoders.registry import get_preset

    return get_preset(base).preprocess.image_size


def corpus_stage(args: Args) -> Path:
    from spark_gym.demos.corpus import CorpusConfig, build_corpus

    return build_corpus(
        CorpusConfig(
            out=args.corpus_dir,
            episodes_per_task=args.episodes_per_task,
            workers=args.workers,
            tasks=args.corpus_tasks,
            steps=args.clip_steps,
            image_size=_size(args.base),
        ),
        progress=True,
    )


def train_config(args: Args):
    from spark_gym.trainer import SparkConfig, SparkLossConfig
    from spark_gym.trainer.data import PairSampling
    from spark_gym.trainer.objective import SSL_OBJECTIVES

    size = _size(args.base)
    # The self-supervised objectives crop and flip each view themselves; the pair keeps the whole frame for them.
    ssl = args.objective in SSL_OBJECTIVES
    sampling = PairSampling(image_size=size, crop_scale=(1.0, 1.0) if ssl else (0.3, 1.0), flip=not ssl)
    return SparkConfig(
        encoder=args.base,
        objective=args.objective,
        data=[args.corpus_dir],
        out_dir=str(Path(args.out_dir) / args.objective),
        sampling=sampling,
        ssl=args.ssl,
        loss=SparkLossConfig(
            decoder_width=args.decoder_width, decoder_depth=args.decoder_depth, decoder_heads=args.decoder_heads
        ),
        batch_size=args.batch_size,
        steps=args.steps,
        lr=args.lr,
        warmup_steps=args.warmup_steps,
        weight_decay=args.weight_decay,
        betas=args.betas,
        grad_clip=args.grad_clip,
        seed=args.seed,
        save_every=250,
        log_every=25,
    )


def train_stage(args: Args) -> Path:
    from spark_gym.trainer import train

    cfg = train_config(args)
    run_dir = Path(cfg.out_dir)
    clock = run_dir / "wall_time.json"
    spent = json.loads(clock.read_text())["seconds"] if clock.exists() else 0.0
    start = time.perf_counter()
    try:
        result = train(cfg)
    finally:
        # Wall time summed over resumed runs (a paused process is not counted as training by anything else).
        run_dir.mkdir(parents=True, exist_ok=True)
        clock.write_text(json.dumps({"seconds": spent + time.perf_counter() - start}))
    return result.encoder_dir


def probe_stage(args: Args) -> dict:
    from spark_gym.probe import probe_demos
    from spark_gym.study.steps import ensure_demos

    size = _size(args.base)
    encoder_dir = Path(args.out_dir) / args.objective / "encoder"
    rows = []
    for env_id in args.probe_tasks:
        demos = ensure_demos(env_id, Path(args.out_dir) / "probe-demos", episodes=args.probe_episodes,
                             image_size=size, workers=args.workers)  # fmt: skip
        main = probe_demos(demos, [args.base, str(encoder_dir)], state_dims=PROBE_DIMS)
        full = probe_demos(demos, [args.base, str(encoder_dir)])
        for label, result, whole in zip(("random", "pretrained"), main, full, strict=True):
            rows.append({"task": env_id, "encoder": label, "r2": result.r2, "r2_full_state": whole.r2,
                         "test_frames": result.test_frames})  # fmt: skip
    record = {"objective": args.objective, "random": args.base, "state_dims": PROBE_DIMS, "rows": rows}
    for key, column in (("mean_r2", "r2"), ("mean_r2_full_state", "r2_full_state")):
        record[key] = {
            label: sum(r[column] for r in rows if r["encoder"] == label) / len(args.probe_tasks)
            for label in ("random", "pretrained")
        }
    path = Path(args.out_dir) / f"probe-{args.objective}.json"
    path.write_text(json.dumps(record, indent=1))
    for label in ("random", "pretrained"):
        print(
            f"held-out probe R^2 ({label}): state[:{PROBE_DIMS}] {record['mean_r2'][label]:.3f}, full state "
            f"{record['mean_r2_full_state'][label]:.3f} (mean over {len(args.probe_tasks)} paper tasks)"
        )
    return record


def ship_stage(args: Args, probe: dict) -> Path:
    """Copy the encoder into the package and write its card."""
    run_dir = Path(args.out_dir) / args.objective
    source = run_dir / "encoder"
    target = Path(args.ship_dir or REPO / "spark_gym" / "encoders" / "weights") / str(args.ship)
    staging = target.with_name(f".{target.name}.tmp")
    shutil.rmtree(staging, ignore_errors=True)
    shutil.copytree(source, staging)
    corpus = json.loads((Path(args.corpus_dir) / "corpus.json").read_text())
    wall = json.loads((run_dir / "wall_time.json").read_text())["seconds"]
    commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True).stdout.strip()
    from spark_gym.bc.dataset import file_fingerprint

    files = {p.name: file_fingerprint(p) for p in sorted(staging.iterdir()) if p.is_file()}
    card = {
        "name": args.ship,
        "architecture": args.base,
        "objective": args.objective,
        "train": dataclasses.asdict(train_config(args)),
        "wall_time_s": round(wall, 1),
        "threads": args.threads,
        "commit": commit,
        "data": {
            k: corpus[k]
            for k in (
                "tasks",
                "held_out",
                "clips",
                "frames",
                "image_size",
                "metaworld_cameras",
                "noise_levels",
                "random_every",
                "steps",
                "seed",
            )
        },
        "probe": probe,
        "sha256": files,
        "notes": args.notes,
    }
    (staging / "card.json").write_text(json.dumps(card, indent=1))
    (staging / "README.md").write_text(card_markdown(card))
    if target.exists():
        shutil.rmtree(target)
    os.replace(staging, target)
    print(f"shipped {target} ({sum(p.stat().st_size for p in target.iterdir()) / 1e6:.1f} MB)")
    return target


def card_markdown(card: dict) -> str:
    """The model card as a page a person reads (card.json holds the same facts)."""
    train, data, probe = card["train"], card["data"], card["probe"]
    rows = "\n".join(
        f"| {r['task'].split('/')[-1]} | {r['encoder']} | {r['r2']:.3f} | {r['r2_full_state']:.3f} |"
        for r in probe["rows"]
    )
    return f"""# {card["name"]}

A small ViT ({card["architecture"]}'s architecture: D=128, 4 blocks, patch 8, 64 px) pretrained **from scratch** on this
machine with **{card["objective"]}**, on rollout video of the registered tasks that are not paper tasks. It is a
foundation model of this simulated world, shipped so that offline runs start from learned weights; it is not CLIP,
SigLIP or DINOv2 and was not trained on natural images.

- Data: {data["clips"]} clips, {data["frames"]} frames of {len(data["tasks"])} tasks at {data["image_size"]} px
  (Meta-World cameras {", ".join(data["metaworld_cameras"])}; DMC camera 0), {data["steps"]} steps per clip, scripted
  experts with action noise {data["noise_levels"]} and smoothed random actions (every {data["random_every"]}th clip;
  every clip of a task without an expert). Held out entirely: the 15 paper tasks.
- Training: {train["steps"]} steps of {train["batch_size"]} images, lr {train["lr"]} per 256 (cosine, warm-up
  {train["warmup_steps"]}), AdamW betas {train["betas"]}, weight decay {train["weight_decay"]}, seed {train["seed"]},
  fp32, {card["threads"]} torch thread; wall time {card["wall_time_s"] / 60:.0f} min on a 2-core VM; commit
  {card["commit"][:10]}.
- Held-out probe (ridge from CLS to the true state, demos of the 5 Meta-World paper tasks, the last 20% of episodes
  scored): state[:{probe["state_dims"]}] R^2 {probe["mean_r2"]["pretrained"]:.3f} against
  {probe["mean_r2"]["random"]:.3f} for the random-weight twin; full state
  {probe["mean_r2_full_state"]["pretrained"]:.3f} against {probe["mean_r2_full_state"]["random"]:.3f}.

| task | encoder | R^2 state[:{probe["state_dims"]}] | R^2 full state |
|---|---|---|---|
{rows}

SHA-256: {", ".join(f"`{k}` {v}" for k, v in card["sha256"].items())}.
Regenerate: `python benchmarks/pretrain_sim.py --objective {card["objective"]} --steps {train["steps"]} \\
--ship {card["name"]}` (plus the recipe flags in card.json's `train`).
Notes: {json.dumps(card["notes"])}
"""


def report_stage(args: Args) -> Path:
    """All probed objectives of ``out_dir`` in one table, JSON and loss-curve figure under benchmarks/results/."""
    from spark_gym.plotting import subplots

    out = Path(args.out_dir)
    rows = []
    for probe_path in sorted(out.glob("probe-*.json")):
        probe = json.loads(probe_path.read_text())
        run = out / probe["objective"]
        history = json.loads((run / "history.json").read_text())
        config = json.loads((run / "config.json").read_text())
        wall = json.loads((run / "wall_time.json").read_text())["seconds"]
        rows.append({
            "objective": probe["objective"], "steps": config["steps"], "batch_size": config["batch_size"],
            "wall_time_s": round(wall, 1), "images_per_s": round(config["steps"] * config["batch_size"] / wall, 1),
            "final_loss": history[-1]["loss"], "probe": probe, "history": history,
        })  # fmt: skip
    if not rows:
        raise SystemExit(f"no probe-*.json in {out}: run the probe stage first")
    corpus = json.loads((Path(args.corpus_dir) / "corpus.json").read_text())
    random = rows[0]["probe"]
    tasks = [r["task"] for r in random["rows"] if r["encoder"] == "random"]
    head = (
        "| encoder | steps x batch | wall (min) | images/s (whole run) | "
        + " | ".join(t.split("-", 1)[1].removesuffix("-v0") for t in tasks)
        + " | mean R² state[:7] | mean R² full state |"
    )
    lines = [
        "# Sim-foundation pretraining: held-out probe on the paper tasks",
        "",
        f"vit-mini (D=128, 4 blocks, 64 px) from scratch on the non-paper corpus ({corpus['clips']} clips, "
        f"{corpus['frames']} frames of {len(corpus['tasks'])} tasks at {corpus['image_size']} px); ridge probe from "
        "CLS to Meta-World's state[:7] (hand xyz, gripper, object xyz) on expert demos of the 5 paper tasks, last 20% "
        "of episodes scored; 1 torch thread per run, two runs side by side on the 2-core VM.",
        "",
        head,
        "|---" * (6 + len(tasks)) + "|",
    ]

    def cells(label: str, probe: dict) -> str:
        per_task = {r["task"]: r["r2"] for r in probe["rows"] if r["encoder"] == label}
        return " | ".join(f"{per_task[t]:.3f}" for t in tasks)

    lines.append(f"| {random['random']} (random twin) | – | – | – | {cells('random', random)} | "
                 f"{random['mean_r2']['random']:.3f} | {random['mean_r2_full_state']['random']:.3f} |")  # fmt: skip
    for row in rows:
        probe = row["probe"]
        lines.append(
            f"| {row['objective']} | {row['steps']} x {row['batch_size']} | {row['wall_time_s'] / 60:.0f} | "
            f"{row['images_per_s']:.0f} | {cells('pretrained', probe)} | {probe['mean_r2']['pretrained']:.3f} | "
            f"{probe['mean_r2_full_state']['pretrained']:.3f} |"
        )
    results = REPO / "benchmarks" / "results"
    results.mkdir(parents=True, exist_ok=True)
    (results / "pretrain_sim.md").write_text("\n".join(lines) + "\n\n![loss curves](pretrain_sim.png)\n")
    slim = [{k: v for k, v in row.items() if k != "history"} for row in rows]
    (results / "pretrain_sim.json").write_text(json.dumps(slim, indent=1))
    made = subplots(len(rows), figsize=(3.6 * len(rows), 3.0))
    if made is not None:
        fig, axes = made
        for ax, row in zip(axes[0], rows, strict=True):
            ax.plot([h["step"] for h in row["history"]], [h["loss"] for h in row["history"]], lw=0.8)
            ax.set_title(f"{row['objective']}: training loss", fontsize=9)
            ax.set_xlabel("step")
        fig.tight_layout()
        fig.savefig(results / "pretrain_sim.png", dpi=110)
    print("\n".join(lines))
    return results / "pretrain_sim.md"


def main(args: Args) -> None:
    import torch

    torch.set_num_threads(args.threads)
    stages = list(args.stages) + (["ship"] if args.ship and "ship" not in args.stages else [])
    unknown = [s for s in stages if s not in STAGES]
    if unknown:
        raise SystemExit(f"unknown stages {unknown}; use some of {STAGES}")
    if "corpus" in stages:
        corpus_stage(args)
    if "train" in stages:
        train_stage(args)
    probe = None
    if "probe" in stages:
        probe = probe_stage(args)
    if "ship" in stages:
        path = Path(args.out_dir) / f"probe-{args.objective}.json"
        ship_stage(args, probe or json.loads(path.read_text()))
    if "report" in stages:
        report_stage(args)


if __name__ == "__main__":
    import tyro

    main(tyro.cli(Args))
