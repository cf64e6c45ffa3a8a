"""``spark-gym demos``: collect, re-render, inspect and convert expert demonstrations.

spark-gym demos collect --env SparkGym/Metaworld-assembly-v0 --episodes 25 --out demos/
spark-gym demos render --demos demos/Metaworld-assembly-v0.hdf5 --camera corner2 --size 128
spark-gym demos info --demos demos/
spark-gym demos export-minari --demos demos/Metaworld-assembly-v0.hdf5
spark-gym demos import-minari --dataset spark-gym/metaworld-assembly/expert-v0 --out back.hdf5
spark-gym demos import-lerobot --dataset ~/lerobot/pusht --out pusht.hdf5 --size 224
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class CollectCommand:
    """Collect expert demos of one registered task into <out>/<id without namespace>.hdf5."""

    env: str
    """Registered id, e.g. SparkGym/Metaworld-assembly-v0 (spark-gym envs lists them)."""
    episodes: int = 25
    """Demos to keep: successful ones where the task has success (Meta-World, Kitchen), any for DMC."""
    out: str = "demos"
    """Output folder (or an .hdf5 file path)."""
    seed: int = 0
    """Attempt i resets the env (and seeds the expert's noise) with seed + i."""
    noise: float = 0.0
    """Gaussian noise added to the expert's actions (std, action units)."""
    image_size: int = 224
    """The env's frame side, pixels (recorded; frames are stored only with --pixels)."""
    camera: str | None = None
    """The env's camera (default: the suite's protocol camera)."""
    pixels: bool = False
    """Also store the live frames; without them, render later with spark-gym demos render."""
    workers: int | None = None
    """Worker processes, one simulator each (default: one per core)."""
    max_attempts: int | None = None
    """Give up after this many episodes (default 4 x episodes)."""
    overwrite: bool = False
    """Replace an existing demo file."""


@dataclass
class RenderCommand:
    """Render stored demos from a camera at a size (from the stored simulator states) into the file."""

    demos: str
    """A demo file, or a folder of them."""
    camera: str | None = None
    """Camera name (default: the file's camera)."""
    size: int | None = None
    """Frame side, pixels (default: the file's image size)."""
    out: str | None = None
    """Write a new file instead of updating the demo file (single files only)."""
    workers: int | None = None
    """Worker processes (default: one per core)."""


@dataclass
class InfoCommand:
    """Summarise demo files: task, episodes, success, stored views."""

    demos: str
    """A demo file, or a folder of them."""


@dataclass
class ExportMinariCommand:
    """Export a demo file as a Minari dataset (image observations, stored losslessly)."""

    demos: str
    """A demo file."""
    dataset_id: str | None = None
    """Minari id (default spark-gym/<task>/expert-v0)."""
    camera: str | None = None
    """Camera of the image observations (default: the stored or the file's camera)."""
    size: int | None = None
    """Their side, pixels (default: the stored or the file's size)."""
    root: str | None = None
    """Minari's datasets folder (default: $MINARI_DATASETS_PATH or ~/.minari/datasets)."""
    author: str | None = None
    """Dataset author, recorded by Minari."""


@dataclass
class ImportMinariCommand:
    """Import a Minari dataset (an id or a folder) as a demo file."""

    dataset: str
    """Minari dataset id or folder."""
    out: str
    """The demo file to write (.hdf5)."""
    root: str | None = None
    """Minari's datasets folder (default: $MINARI_DATASETS_PATH or ~/.minari/datasets)."""
    overwrite: bool = False
    """Replace an existing demo file."""


@dataclass
class ImportLeRobotCommand:
    """Import a local LeRobot dataset folder (format v2.0, v2.1 or v3.0) as a demo file."""

    dataset: str
    """The dataset folder (holding meta/info.json)."""
    out: str
    """The demo file to write (.hdf5)."""
    cameras: tuple[str, ...] | None = None
    """Camera keys or short names to import (default: all)."""
    size: int | None = None
    """Side of the square (centre-cropped) frames, pixels (default: each camera's shorter side)."""
    env_id: str = ""
    """The registered env the demos belong to, recorded in the file (default: none)."""
    overwrite: bool = False
    """Replace an existing demo file."""


def info(demos: str) -> None:
    from rich.console import Console
    from rich.table import Table

    from .render import demo_paths
    from .storage import DemoFile

    table = Table(title="spark-gym demos")
    for column in ("file", "env", "expert", "episodes", "tried", "success", "mean return", "views", "states"):
        table.add_column(column)
    for path in demo_paths(demos):
        with DemoFile(path) as file:
            meta = file.meta
            episodes = [file.episode(i, pixels=False) for i in range(len(file))]
            views = ", ".join(f"{c} {s}px" for c, s in file.views) or "none"
            states = "yes" if file.has_sim_states else "no"
        returns = [e.episode_return for e in episodes]
        kept = len(episodes)
        success = f"{kept / meta.episodes_tried:.0%} kept" if meta.has_success and meta.episodes_tried else "n/a"
        mean = f"{sum(returns) / kept:.1f}" if kept else "-"
        row = (path.name, meta.env_id, meta.expert, str(kept), str(meta.episodes_tried), success, mean, views, states)
        table.add_row(*row)
    Console(width=200).print(table)


def main(argv: list[str]) -> None:
    """Entry point of ``spark-gym demos``; bad input exits with a one-line error (status 1), no traceback."""

    from spark_gym.errors import show_status_lines

    from ..errors import one_line_errors

    show_status_lines()
    with one_line_errors("spark-gym demos", also=(RuntimeError,)):
        run(argv)


def run(argv: list[str]) -> None:
    """Parse ``argv`` and run the command (errors propagate)."""
    import tyro

    command = tyro.extras.subcommand_cli_from_dict(
        {
            "collect": CollectCommand,
            "render": RenderCommand,
            "info": InfoCommand,
            "export-minari": ExportMinariCommand,
            "import-minari": ImportMinariCommand,
            "import-lerobot": ImportLeRobotCommand,
        },
        args=argv,
        prog="spark-gym demos",
        description="Expert demonstrations: collect, re-render from stored states, inspect, Minari/LeRobot interop.",
    )
    if isinstance(command, CollectCommand):
        run_collect(command)
    elif isinstance(command, RenderCommand):
        run_render(command)
    elif isinstance(command, InfoCommand):
        info(command.demos)
    elif isinstance(command, ExportMinariCommand):
        run_export_minari(command)
    elif isinstance(command, ImportLeRobotCommand):
        run_import_lerobot(command)
    else:
        run_import_minari(command)


def run_collect(command: CollectCommand) -> None:
    """``spark-gym demos collect``: one demo file, with a progress bar; prints its path."""
    from .collect import collect_demos

    path = collect_demos(
        command.env,
        episodes=command.episodes,
        out=command.out,
        seed=command.seed,
        noise=command.noise,
        image_size=command.image_size,
        camera=command.camera,
        pixels=command.pixels,
        workers=command.workers,
        max_attempts=command.max_attempts,
        overwrite=command.overwrite,
        progress=True,
    )
    print(f"wrote {path}")


def run_render(command: RenderCommand) -> None:
    """``spark-gym demos render``: each demo file's view, with a progress bar; prints each path written."""
    from .render import demo_paths, render_demos

    paths = demo_paths(command.demos)
    if command.out is not None and len(paths) > 1:
        raise ValueError(f"out={command.out!r} needs a single demo file; demos={command.demos!r} has {len(paths)}")
    for path in paths:
        written = render_demos(
            path, camera=command.camera, size=command.size, out=command.out, workers=command.workers, progress=True
        )
        print(f"wrote {written}")


def run_export_minari(command: ExportMinariCommand) -> None:
    """``spark-gym demos export-minari``; prints the dataset folder."""
    from .minari_io import export_minari

    view = None
    if command.camera is not None or command.size is not None:
        from .storage import read_meta

        meta = read_meta(command.demos)
        view = (command.camera or meta.env_kwargs["camera"], command.size or int(meta.env_kwargs["image_size"]))
    folder = export_minari(command.demos, command.dataset_id, view=view, root=command.root, author=command.author)
    print(f"wrote {folder}")


def run_import_lerobot(command: ImportLeRobotCommand) -> None:
    """``spark-gym demos import-lerobot``; prints the demo file's path."""
    from .lerobot_io import import_lerobot

    cameras = None if command.cameras is None else list(command.cameras)
    path = import_lerobot(command.dataset, command.out, cameras=cameras, size=command.size, env_id=command.env_id,
                          overwrite=command.overwrite)  # fmt: skip
    print(f"wrote {path}")


def run_import_minari(command: ImportMinariCommand) -> None:
    """``spark-gym demos import-minari``; prints the demo file's path."""
    from .minari_io import import_minari

    print(f"wrote {import_minari(command.dataset, command.out, root=command.root, overwrite=command.overwrite)}")
