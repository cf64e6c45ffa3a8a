"""``spark-gym bc``: behaviour cloning on one demo file with a protocol preset and overrides."""

from __future__ import annotations

import sys
from dataclasses import dataclass


@dataclass
class BCCommand:
    """Behaviour cloning on frozen encoder features (or --oracle state) with online evaluation."""

    demos: str
    """A demo file (spark-gym demos collect)."""
    env: str | None = None
    """The task; must match the demos (default: the demos' env)."""
    encoder: str = "vit-tiny-random"
    """Encoder preset, hf:<id> or a saved directory (e.g. a SPARK run's encoder/)."""
    oracle: bool = False
    """Train on the simulator's low-dimensional state instead of pixels (the pipeline's ceiling)."""
    preset: str = "auto"
    """cortexbench-metaworld, cortexbench-dmc, r3m-kitchen, paper, or auto (the suite's standard one)."""
    seeds: list[int] | None = None
    """Override the preset's training seeds."""
    epochs: int | None = None
    steps: int | None = None
    eval_every: int | None = None
    eval_episodes: int | None = None
    num_demos: int | None = None
    """Demos to train on (default: the preset's)."""
    image_size: int | None = None
    """Side of the frames the encoder is given (default: the preset's, 224)."""
    centre_crop: float | None = None
    """Share of the rendered side kept (default: the preset's, 224 / 256: render 256, keep the central 224; 1 keeps
    the whole frame)."""
    chunk: int | None = None
    """Action chunk length (1: none)."""
    horizon: int | None = None
    out_dir: str = "runs/bc"
    num_envs: int = 5
    device: str = "cpu"
    cache_dir: str | None = None
    progress: bool = True


def run(cmd: BCCommand) -> None:
    """Run the command and print its results table."""
    from spark_gym.demos.storage import read_meta

    from .protocols import default_preset, preset
    from .report import print_table
    from .run import run_bc

    suite = read_meta(cmd.demos).suite
    protocol = default_preset(suite) if cmd.preset == "auto" else preset(cmd.preset, suite)
    overrides = {
        "seeds": tuple(cmd.seeds) if cmd.seeds is not None else None,
        "eval_every": cmd.eval_every,
        "eval_episodes": cmd.eval_episodes,
        "demos": cmd.num_demos,
        "image_size": cmd.image_size,
        "centre_crop": cmd.centre_crop,
        "chunk": cmd.chunk,
        "horizon": cmd.horizon,
    }
    changes = {k: v for k, v in overrides.items() if v is not None}
    if cmd.epochs is not None:
        changes.update(epochs=cmd.epochs, steps=None)
    if cmd.steps is not None:
        changes.update(steps=cmd.steps, epochs=None)
    result = run_bc(
        cmd.demos,
        protocol.replace(**changes),
        encoder=None if cmd.oracle else cmd.encoder,
        env_id=cmd.env,
        out_dir=cmd.out_dir,
        num_envs=cmd.num_envs,
        device=cmd.device,
        cache_dir=cmd.cache_dir,
        progress=cmd.progress,
    )
    print_table([result])


def main(argv: list[str] | None = None) -> None:
    """Entry point of ``spark-gym bc``; bad input exits with a one-line error (status 1), no traceback."""

    import tyro

    from spark_gym.errors import one_line_errors

    command = tyro.cli(BCCommand, args=sys.argv[1:] if argv is None else argv, prog="spark-gym bc")
    from spark_gym.errors import show_status_lines

    show_status_lines()
    with one_line_errors("spark-gym bc"):
        run(command)
