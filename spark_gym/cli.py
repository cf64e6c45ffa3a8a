"""The ``spark-gym`` command: one tyro app whose subcommands are functions (tyro parses their signatures and
docstrings). A command either is a library function whose arguments are the command's flags (``demos collect`` is
``collect_demos``) or takes the library's config dataclass whole (``train`` takes ``SparkConfig``, ``quickstart``
``QuickstartConfig``, ``bc`` a ``BCProtocol``). Subcommands: ``encoders``, ``envs``, ``quickstart``, ``features``,
``probe``, ``train``, ``demos <collect|render|info|export-minari|import-minari|import-lerobot>``, ``bc``."""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

from tyro.conf import OmitArgPrefixes

from .errors import run_command
from .features_demo import FeaturesConfig
from .quickstart import QuickstartConfig

if TYPE_CHECKING:
    from tyro.extras import SubcommandApp

DESCRIPTION = (
    "Vision foundation models as compact features for robot control. Add --debug to see the traceback behind an error."
)


def encoders(pretrained: bool | None = None) -> None:
    """List the encoder presets.

    Args:
        pretrained: only presets with trained weights, Hub or shipped (True), or only random ones (False); all by
            default.
    """
    from rich.console import Console
    from rich.table import Table

    from .encoders.registry import PRESETS, list_encoders

    table = Table(title="spark-gym encoder presets")
    for column in ("name", "family", "D", "patch", "input px", "weights", "description"):
        table.add_column(column)
    for name in list_encoders(pretrained=pretrained):
        p = PRESETS[name]
        weights = (
            f"hf:{p.hub_id}" if p.hub_id else f"shipped: {p.weights_dir}" if p.weights else f"random (seed {p.seed})"
        )
        table.add_row(
            name, p.family, str(p.embed_dim), str(p.patch_size), str(p.preprocess.image_size), weights, p.description
        )
    Console(width=200).print(table)


def envs(paper_only: bool = False) -> None:
    """List the registered SparkGym/* environment ids.

    Args:
        paper_only: only the paper's 15 tasks.
    """
    from rich.console import Console
    from rich.table import Table

    from .envs.registration import ENV_TABLE

    table = Table(title="registered spark-gym environments (gym.make(id); import spark_gym first)")
    for column in ("id", "suite", "observation", "proprio", "camera", "horizon", "paper"):
        table.add_column(column)
    for row in ENV_TABLE:
        if paper_only and not row.paper:
            continue
        cells = (row.env_id, row.suite, row.observation, str(row.proprio_dim), row.camera, str(row.horizon))
        table.add_row(*cells, "yes" if row.paper else "")
    Console(width=160).print(table)


def quickstart(config: Annotated[QuickstartConfig, OmitArgPrefixes]) -> None:
    """Demos -> SPARK post-training -> BC with the baseline vs the SPARK encoder (about 12 minutes on 2 CPU cores).

    Args:
        config: the main job's settings.
    """
    from .quickstart import run

    run(config)


def features(config: Annotated[FeaturesConfig, OmitArgPrefixes]) -> None:
    """Roll out a registered env through the SPARK wrapper and report the features and their speed.

    Args:
        config: env, encoder and rollout settings.
    """
    from .features_demo import run

    run(config)


def probe(
    demos: tuple[str, ...],
    encoders: tuple[str, ...] = ("vit-mini-random",),
    camera: str | None = None,
    size: int | None = None,
    holdout: float = 0.2,
    features: str = "cls",
    out: str | None = None,
) -> None:
    """Ridge R^2 from encoder features (CLS by default) to the true state on held-out demo episodes, per encoder.

    Args:
        demos: demo files (``spark-gym demos collect``).
        encoders: encoders to compare: presets, ``hf:<id>`` or saved directories (e.g. a post-training run's
            ``encoder/``).
        camera: view (default: each file's camera).
        size: frame side, pixels (default: each file's image size).
        holdout: share of each file's episodes held out for scoring.
        features: the feature kind probed: ``cls``, ``mean``, ``cls+mean`` or ``tokens:KxK``.
        out: also write the results as JSON here.
    """
    import json

    from .probe import print_probe_table, probe_demos

    results = []
    for file in demos:
        results += probe_demos(file, list(encoders), camera=camera, image_size=size, holdout=holdout,
                               features=features)  # fmt: skip
    print_probe_table(results)
    if out:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_text(json.dumps([r.to_dict() for r in results], indent=1))
        print(f"wrote {out}")


def build_app(args: Sequence[str]) -> SubcommandApp:
    """Every subcommand of ``spark-gym``. ``args`` matter to ``bc`` alone: its protocol's defaults are the preset
    that ``--preset`` and the demo file's suite name (:func:`spark_gym.bc.cli.bc_command`)."""
    from tyro.extras import SubcommandApp

    from .bc.cli import bc_command
    from .demos.cli import demos_app
    from .trainer.cli import train_command

    app = SubcommandApp()
    for command in (encoders, envs, quickstart, features, probe):
        app.command(command, name=command.__name__)
    app.command(train_command, name="train")
    app.command(demos_app(), name="demos", help="Expert demos: collect, re-render, inspect, Minari/LeRobot interop.")
    app.command(bc_command(list(args[1:]) if args[:1] == ["bc"] else []), name="bc")
    return app


def main(argv: list[str] | None = None) -> None:
    """Entry point of the ``spark-gym`` console script. ``--debug`` anywhere shows tracebacks behind errors."""
    args = list(sys.argv[1:] if argv is None else argv)
    words = [a for a in args if a != "--debug"]
    if words[:1] == ["bc"]:
        from .bc.cli import bc_args

        words = bc_args(words)
    name = f"spark-gym {words[0]}" if words and not words[0].startswith("-") else "spark-gym"
    debug = ["--debug"] if "--debug" in args else []
    run_command(build_app(words), [*words, *debug], prog="spark-gym", name=name, description=DESCRIPTION)


if __name__ == "__main__":
    main()
