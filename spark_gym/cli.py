"""The ``spark-gym`` command. Subcommands: ``encoders``, ``quickstart`` (more arrive with the trainer,
demos, BC and benchmarks)."""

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


def main(argv: list[str] | None = None) -> None:
    """Entry point of the ``spark-gym`` console script."""
    import tyro

    from .quickstart import QuickstartConfig, run

    args = sys.argv[1:] if argv is None else argv
    command = tyro.extras.subcommand_cli_from_dict(
        {"encoders": EncodersCommand, "quickstart": QuickstartConfig},
        args=args,
        prog="spark-gym",
        description="Vision foundation models as compact features for robot control.",
    )
    if isinstance(command, EncodersCommand):
        list_presets(command)
    else:
        run(command)


if __name__ == "__main__":
    main()
