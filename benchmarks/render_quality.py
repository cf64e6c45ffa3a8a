"""Does fast rendering (no shadows, no reflections) change what an encoder sees? Fast vs full frames of the same states.

Per task: one seeded episode of random actions; every step's state is rendered by a ``fast`` and a ``full`` camera of
the env (the same view and size); the encoder's CLS features of the two are compared with each other and with the
features of the same camera ``lag`` steps later. A ratio ``distance(fast, full) / distance(t, t + lag)`` above 1 means
the rendering moves the features more than ``lag`` steps of motion do, so demos, cached features and evaluation must
all render alike, and a paper run renders as the paper's anchors did (shadows on). Results:
``benchmarks/results/render_quality.{json,md}``.

Run: ``python benchmarks/render_quality.py`` (``--help`` for options).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
import tyro
from results_io import ONE_TASK_PER_SUITE, write_results
from rich.console import Console
from rich.table import Table

import spark_gym.envs  # noqa: F401  (registers the SparkGym/* ids; sets MUJOCO_GL before mujoco loads)
from spark_gym.encoders import load_encoder
from spark_gym.envs.rendering import Camera

RESULTS = Path(__file__).parent / "results"


@dataclass
class Args:
    env_ids: list[str] = field(default_factory=lambda: list(ONE_TASK_PER_SUITE))
    encoder: str = "vit-mini-sim"
    """The encoder whose features are compared (default: the shipped pretrained one, at its 64 px)."""
    steps: int = 40
    """States per task."""
    lag: int = 5
    """Steps between the two frames of the motion reference."""
    seed: int = 0
    threads: int = 1
    out: str = str(RESULTS / "render_quality.json")


def measure(env_id: str, encoder, args: Args) -> dict:
    env = gym.make(env_id, image_size=encoder.image_size)
    unwrapped = env.unwrapped
    fast = unwrapped.make_camera(None, encoder.image_size)
    full = Camera(unwrapped._sim_model_data()[0], fast.camera, fast.size, "full", flip=fast.flip)
    try:
        env.reset(seed=args.seed)
        env.action_space.seed(args.seed)
        frames_fast, frames_full = [], []
        for _ in range(args.steps):
            env.step(env.action_space.sample())
            frames_fast.append(unwrapped.render_camera(fast))
            frames_full.append(unwrapped.render_camera(full))
    finally:
        fast.close()
        full.close()
        env.close()
    a, b = np.stack(frames_fast), np.stack(frames_full)
    with torch.no_grad():
        f, g = encoder(a).cls, encoder(b).cls
    quality = float((f - g).norm(dim=1).mean())
    motion = float((f[args.lag :] - f[: -args.lag]).norm(dim=1).mean())
    cosine = torch.nn.functional.cosine_similarity
    return {
        "env_id": env_id,
        "pixel_mean_abs_diff": float(np.abs(a.astype(np.int16) - b.astype(np.int16)).mean()),
        "feature_distance_fast_full": quality,
        "feature_distance_lag": motion,
        "ratio": quality / motion,
        "cosine_fast_full": float(cosine(f, g).mean()),
        "cosine_lag": float(cosine(f[args.lag :], f[: -args.lag]).mean()),
    }


def markdown(rows: list[dict], args: Args) -> str:
    lines = [
        f"# Fast vs full rendering through `{args.encoder}`\n",
        f"{args.steps} states per task (random actions, seed {args.seed}); distance = mean L2 between CLS features.\n",
        f"| task | mean pixel difference (of 255) | fast vs full | {args.lag} steps apart | ratio |",
        "|---|---|---|---|---|",
    ]
    for row in rows:
        lines.append(
            f"| {row['env_id']} | {row['pixel_mean_abs_diff']:.1f} | {row['feature_distance_fast_full']:.3f} | "
            f"{row['feature_distance_lag']:.3f} | {row['ratio']:.1f}x |"
        )
    return "\n".join(lines) + "\n"


def main(args: Args) -> list[dict]:
    torch.set_num_threads(args.threads)
    encoder = load_encoder(args.encoder)
    rows = [measure(env_id, encoder, args) for env_id in args.env_ids]
    table = Table(title=f"fast vs full rendering, {args.encoder} CLS")
    for column in ("task", "pixels |fast - full|", "features fast vs full", f"{args.lag} steps apart", "ratio"):
        table.add_column(column)
    for row in rows:
        table.add_row(row["env_id"], f"{row['pixel_mean_abs_diff']:.1f}", f"{row['feature_distance_fast_full']:.3f}",
                      f"{row['feature_distance_lag']:.3f}", f"{row['ratio']:.1f}x")  # fmt: skip
    Console().print(table)
    write_results("render_quality", args, rows, args.out, torch=torch.__version__)
    Path(args.out).with_suffix(".md").write_text(markdown(rows, args))
    return rows


if __name__ == "__main__":
    main(tyro.cli(Args))
