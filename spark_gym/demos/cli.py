"""``spark-gym demos``: collect, re-render, inspect and convert expert demonstrations.

spark-gym demos collect --env SparkGym/Metaworld-assembly-v0 --episodes 25 --out demos/
spark-gym demos render --demos demos/Metaworld-assembly-v0.hdf5 --camera corner2 --size 128
spark-gym demos render --demos demos/Kitchen-micro-open-v0.hdf5 --cameras left_cap2 right_cap2 --size 128
spark-gym demos info --demos demos/
spark-gym demos export-minari --demos demos/Metaworld-assembly-v0.hdf5
spark-gym demos import-minari --dataset spark-gym/metaworld-assembly/expert-v0 --out back.hdf5
spark-gym demos import-lerobot --dataset ~/lerobot/pusht --out pusht.hdf5 --size 224

``collect``, ``import-minari`` and ``import-lerobot`` are the library functions themselves (their arguments are the
flags); ``render``, ``info`` and ``export-minari`` add what a command does beyond them (folders, a table, defaults
read from the file).
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import TYPE_CHECKING

from .collect import collect_demos
from .lerobot_io import import_lerobot
from .minari_io import import_minari

if TYPE_CHECKING:
    from tyro.extras import SubcommandApp


def demos_app() -> SubcommandApp:
    """The ``spark-gym demos`` subcommands."""
    from tyro.extras import SubcommandApp

    app = SubcommandApp()
    app.command(functools.partial(collect_demos, progress=True), name="collect")
    app.command(render, name="render")
    app.command(info, name="info")
    app.command(export_minari, name="export-minari")
    app.command(import_minari, name="import-minari")
    app.command(import_lerobot, name="import-lerobot")
    return app


def render(
    demos: str,
    camera: str | None = None,
    size: int | None = None,
    out: str | None = None,
    workers: int | None = None,
    cameras: list[str] | None = None,
) -> None:
    """Render stored demos from a camera (or several) at a size (from the stored simulator states) into the file.

    Args:
        demos: a demo file, or a folder of them.
        camera: camera name (default: the file's camera, or every camera of a multi-camera collection).
        size: frame side, pixels (default: the file's image size).
        out: write a new file instead of updating the demo file (single files only).
        workers: worker processes (default: one per core).
        cameras: several camera names instead of ``camera``, each stored as its own view.
    """
    from .render import demo_paths, render_demos

    paths = demo_paths(demos)
    if out is not None and len(paths) > 1:
        raise ValueError(f"out={out!r} needs a single demo file; demos={demos!r} has {len(paths)}")
    for path in paths:
        written = render_demos(path, camera=camera, cameras=cameras, size=size, out=out, workers=workers, progress=True)
        print(f"wrote {written}")


def export_minari(
    demos: str,
    dataset_id: str | None = None,
    camera: str | None = None,
    size: int | None = None,
    root: str | None = None,
    author: str | None = None,
    cameras: list[str] | None = None,
) -> Path:
    """Export a demo file as a Minari dataset (image observations, stored losslessly).

    Args:
        demos: a demo file.
        dataset_id: Minari id (default ``spark-gym/<task>/expert-v0``).
        camera: camera of the image observations (default: the stored or the file's camera).
        size: their side, pixels (default: the stored or the file's size).
        root: Minari's datasets folder (default: ``$MINARI_DATASETS_PATH`` or ``~/.minari/datasets``).
        author: dataset author, recorded by Minari.
        cameras: several cameras instead of ``camera``: one view per camera, recorded as the env made with
            ``cameras=[...]`` (nested as ``observations["pixels"][<camera>]``; a multi-camera collection exports all
            of its cameras by default).
    """
    from . import minari_io

    if cameras is not None:
        if camera is not None:
            raise ValueError(f"camera={camera!r} and cameras={cameras!r} were both given; pass one of them")
        return minari_io.export_minari(demos, dataset_id, cameras=cameras, size=size, root=root, author=author)
    view = None
    if camera is not None or size is not None:
        from .storage import read_meta

        meta = read_meta(demos)
        if camera is None and meta.env_kwargs.get("cameras") is not None:  # a multi-camera file: all, at that size
            return minari_io.export_minari(demos, dataset_id, size=size, root=root, author=author)
        view = (camera or meta.camera, size or int(meta.env_kwargs["image_size"]))
    return minari_io.export_minari(demos, dataset_id, view=view, root=root, author=author)


def info(demos: str) -> None:
    """Summarise demo files: task, episodes, success, stored views.

    Args:
        demos: a demo file, or a folder of them.
    """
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
