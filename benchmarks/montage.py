"""A PNG montage of one frame per paper task (first observation after ``reset(seed)``), as each env
renders it by default: ``benchmarks/results/paper_tasks.png``.

Run: ``python benchmarks/montage.py`` (``--help`` for options).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import tyro

import spark_gym.envs  # noqa: F401  (registers the SparkGym/* ids; sets MUJOCO_GL before mujoco loads)
from spark_gym.envs import ENV_IDS

PAPER_TASKS = [
    "Metaworld-assembly", "Metaworld-bin-picking", "Metaworld-button-press-topdown", "Metaworld-drawer-open",
    "Metaworld-hammer", "Kitchen-knob1-on", "Kitchen-light-on", "Kitchen-sdoor-open", "Kitchen-ldoor-open",
    "Kitchen-micro-open", "DMC-walker-stand", "DMC-walker-walk", "DMC-reacher-easy", "DMC-cheetah-run",
    "DMC-finger-spin",
]  # fmt: skip


@dataclass
class Args:
    image_size: int = 224
    """Frame side, pixels."""
    seed: int = 0
    """Reset seed."""
    out: str = str(Path(__file__).parent / "results" / "paper_tasks.png")
    """PNG output path."""


def main(args: Args) -> Path:
    ids = [f"SparkGym/{task}-v0" for task in PAPER_TASKS if f"SparkGym/{task}-v0" in ENV_IDS]
    columns = 5
    rows = -(-len(ids) // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(3 * columns, 3.2 * rows), squeeze=False)
    for ax in axes.flat:
        ax.axis("off")
    for ax, env_id in zip(axes.flat, ids, strict=False):
        env = gym.make(env_id, image_size=args.image_size)
        try:
            obs, _ = env.reset(seed=args.seed)
            camera = env.unwrapped.camera_name
        finally:
            env.close()
        ax.imshow(obs["pixels"])
        ax.set_title(f"{env_id.removeprefix('SparkGym/')}\n(camera {camera})", fontsize=9)
    fig.tight_layout()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=80)
    print(f"wrote {out} ({len(ids)} tasks)")
    return out


if __name__ == "__main__":
    main(tyro.cli(Args))
