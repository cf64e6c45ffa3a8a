"""The ``spark-gym`` command. Subcommands: ``encoders``, ``envs``, ``quickstart``, ``train``, ``demos``, ``bc``."""

from __future__ import annotations

import sys
from dataclasses import dataclass


@dataclass
class EncodersCommand:
    """List the encoder presets."""

    pretrained: bool | None = None
    """Only presets with Hub weights (True) or only random ones (False); all by default."""


def list_presets(cmd: EncodersCommand) -> None:
    from rich.console import Console
    from rich.table import Table

    from .encoders.registry import PRESETS, list_encoders

    table = Table(title="spark-gym encoder presets")
    for column in ("name", "family", "D", "patch", "input px", "weights", "description"):
        table.add_column(column)
    for name in list_encoders(pretrained=cmd.pretrained):
        p = PRESETS[name]
        weights = f"hf:{p.hub_id}" if p.hub_id else f"random (seed {p.seed})"
        table.add_row(
            name, p.family, str(p.embed_dim), str(p.patch_size), str(p.preprocess.image_size), weights, p.description
        )
    Console(width=200).print(table)


@dataclass
class EnvsCommand:
    """List the registered SparkGym/* environment ids."""

    paper_only: bool = False
    """Only the paper's 15 tasks."""


def list_envs(cmd: EnvsCommand) -> None:
    from rich.console import Console
    from rich.table import Table

    from .envs.registration import ENV_TABLE

    table = Table(title="registered spark-gym environments (gym.make(id); import spark_gym first)")
    for column in ("id", "suite", "observation", "proprio", "camera", "horizon", "paper"):
        table.add_column(column)
    for row in ENV_TABLE:
        if cmd.paper_only and not row.paper:
            continue
        table.add_row(
            row.env_id,
            row.suite,
            row.observation,
            str(row.proprio_dim),
            row.camera,
            str(row.horizon),
            "yes" if row.paper else "",
        )
    Console(width=160).print(table)


def main(argv: list[str] | None = None) -> None:
    """Entry point of the ``spark-gym`` console script."""
    import tyro

    from .quickstart import QuickstartConfig, run

    args = sys.argv[1:] if argv is None else argv
    if args[:1] == ["train"]:  # its own flat CLI over SparkConfig (torchrun runs python -m spark_gym.trainer)
        from .trainer.cli import main as train_main

        train_main(args[1:])
        return
    if args[:1] == ["demos"]:  # its own subcommands (collect, render, info, Minari export/import)
        from .demos.cli import main as demos_main

        demos_main(args[1:])
        return
    if args[:1] == ["bc"]:  # behaviour cloning on one demo file
        from .bc.cli import main as bc_main

        bc_main(args[1:])
        return
    command = tyro.extras.subcommand_cli_from_dict(
        {"encoders": EncodersCommand, "envs": EnvsCommand, "quickstart": QuickstartConfig},
        args=args,
        prog="spark-gym",
        description="Vision foundation models as compact features for robot control. "
        "Also: spark-gym train --help (SPARK post-training), spark-gym demos --help (expert demos), "
        "spark-gym bc --help (behaviour cloning).",
    )
    if isinstance(command, EncodersCommand):
        list_presets(command)
    elif isinstance(command, EnvsCommand):
        list_envs(command)
    else:
        run(command)


if __name__ == "__main__":
    main()
