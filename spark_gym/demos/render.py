"""Re-render stored demos from any camera(s) at any size: ``render_demos`` (``spark-gym demos render``).

Frames come from the stored simulator states (``sim_states`` with the episode's ``model_state``) through
the env's own renderer, so they equal what a live env with that camera and image size shows, bit for bit:
one collection serves every camera and resolution. Several cameras render in one pass over the states
(``render_episode_cameras``); each is stored as its own view ``(camera, size)``.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .parallel import check_workers, on_release, ordered_map
from .storage import DemoFile, Episode
from .writer import update_demos, write_pixels


def make_render_env(env_id: str, env_kwargs: dict[str, Any]) -> Any:
    """The unwrapped env a demo file was collected in, with its own rendering switched off."""
    import gymnasium as gym

    import spark_gym.envs  # noqa: F401  (registers the SparkGym/* ids; sets MUJOCO_GL before mujoco loads)

    env = gym.make(env_id, **env_kwargs).unwrapped
    env.render_pixels = False
    return env


def render_episode(
    env: Any, episode: Episode, camera: str | None = None, size: int | None = None, *, renderer: Any = None
) -> np.ndarray:
    """An episode's frames from ``camera`` at ``size``: uint8 (T+1, size, size, 3).

    Args:
        env: the unwrapped env of the demo file's id (e.g. from ``make_render_env``).
        episode: an episode with ``sim_states`` and ``model_state``.
        camera: one of ``env.valid_cameras``; ``None`` is the env's camera.
        size: frame side, pixels; ``None`` is the env's ``image_size``.
        renderer: a ``env.make_camera(camera, size)`` to reuse (then ``camera`` and ``size`` are ignored).
            Each new one costs a GL context (seconds with software rendering), so reuse it across episodes.

    Raises:
        ValueError: the episode has no simulator states, or the camera or size is invalid.
    """
    _check_states(episode)
    own = renderer is None
    renderer = env.make_camera(camera, size) if own else renderer
    try:
        env.set_model_state(episode.model_state)
        frames = []
        for state in episode.sim_states:
            env.set_sim_state(state)
            frames.append(env.render_camera(renderer))
    finally:
        if own:
            renderer.close()
    return np.stack(frames)


def render_episode_cameras(
    env: Any,
    episode: Episode,
    cameras: Sequence[str],
    size: int | None = None,
    *,
    renderers: Sequence[Any] | None = None,
) -> dict[str, np.ndarray]:
    """An episode's frames from several cameras, in one pass over its states: camera -> frames.

    Each camera's frames equal ``render_episode(env, episode, camera, size)`` (and a live ``cameras=[...]`` env's
    ``pixels/<camera>``) bit for bit.

    Args:
        env: the unwrapped env of the demo file's id (e.g. from ``make_render_env``).
        episode: an episode with ``sim_states`` and ``model_state``.
        cameras: camera names, each one of ``env.valid_cameras``.
        size: frame side, pixels; ``None`` is the env's ``image_size``.
        renderers: one ``env.make_camera(camera, size)`` per camera to reuse (then ``size`` is ignored).

    Returns:
        camera -> uint8 (T+1, size, size, 3), in the order of ``cameras``.

    Raises:
        ValueError: the episode has no simulator states, a camera or the size is invalid, or ``renderers`` does not
            match ``cameras``.
        TypeError: ``cameras`` is a str, not a list.
    """
    _check_states(episode)
    if isinstance(cameras, str):
        raise TypeError(f"cameras={cameras!r} must be a list of camera names, e.g. cameras=[{cameras!r}]")
    cameras = list(cameras)
    own = renderers is None
    if own:
        renderers = []
        try:
            for camera in cameras:
                renderers.append(env.make_camera(camera, size))
        except BaseException:
            for renderer in renderers:
                renderer.close()
            raise
    elif len(renderers) != len(cameras):
        raise ValueError(f"renderers: {len(renderers)} given for {len(cameras)} cameras {cameras}; give one each")
    try:
        env.set_model_state(episode.model_state)
        frames: list[list[np.ndarray]] = [[] for _ in cameras]
        for state in episode.sim_states:
            env.set_sim_state(state)
            for out, renderer in zip(frames, renderers, strict=True):
                out.append(env.render_camera(renderer))
    finally:
        if own:
            for renderer in renderers:
                renderer.close()
    return {camera: np.stack(out) for camera, out in zip(cameras, frames, strict=True)}


def _check_states(episode: Episode) -> None:
    if episode.sim_states is None or episode.model_state is None:
        raise ValueError(
            "this episode has no stored simulator states (imported from a dataset without them?), so it cannot "
            "be re-rendered; collect demos with spark-gym demos collect, which always stores them"
        )


_WORKER: dict[str, Any] = {}


def _init_worker(path: str, env_id: str, env_kwargs: dict[str, Any], cameras: tuple[str, ...], size: int) -> None:
    env = make_render_env(env_id, env_kwargs)
    _WORKER.update(path=path, env=env, cameras=cameras, renderers=[])
    on_release(_close_worker)
    for camera in cameras:
        _WORKER["renderers"].append(env.make_camera(camera, size))


def _close_worker() -> None:
    env, renderers = _WORKER.pop("env", None), _WORKER.pop("renderers", None)
    _WORKER.clear()
    for renderer in renderers or ():
        renderer.close()
    if env is not None:
        env.close()


def _render_one(index: int) -> dict[str, np.ndarray]:
    with DemoFile(_WORKER["path"]) as demos:
        episode = demos.episode(index, pixels=False)
    return render_episode_cameras(_WORKER["env"], episode, _WORKER["cameras"], renderers=_WORKER["renderers"])


def demo_paths(demos: str | os.PathLike) -> list[Path]:
    """``demos`` itself if it is a file, else the ``*.hdf5`` files in that folder (sorted)."""
    path = Path(demos)
    if path.is_dir():
        found = sorted(path.glob("*.hdf5"))
        if not found:
            raise ValueError(f"demos={str(path)!r} is a folder without .hdf5 demo files")
        return found
    if not path.exists():
        raise FileNotFoundError(f"demos={str(path)!r}: no such file or folder")
    return [path]


def render_demos(
    demos: str | os.PathLike,
    *,
    camera: str | None = None,
    cameras: Sequence[str] | None = None,
    size: int | None = None,
    out: str | os.PathLike | None = None,
    workers: int | None = None,
    progress: bool = False,
) -> Path:
    """Render every episode of a demo file from ``camera`` (or each of ``cameras``) at ``size`` and store the frames.

    The frames go to ``episodes/<i>/pixels/<camera>/<size>`` (replacing that view if present), in the same
    file by default, written to a copy that is renamed into place when complete. Several cameras render in one
    pass over the states, one view each.

    Args:
        demos: a demo file.
        camera: a camera of the file's env.
        cameras: several cameras of the file's env instead of ``camera``, e.g. ``["left_cap2", "right_cap2"]``.
            With neither: the file's cameras (``meta.cameras``: its one camera, or every camera of a multi-camera
            collection).
        size: frame side, pixels (``None``: the file's image size).
        out: write a new file there instead of updating ``demos``.
        workers: processes (> 0); ``None``: one per core.
        progress: show a progress bar.

    Returns:
        The path written.

    Raises:
        ValueError: the file has no simulator states, a camera is not the env's (or named twice, or both
            ``camera`` and ``cameras`` are given), the size is invalid.
        TypeError: ``cameras`` is a str, not a list.
    """
    from tqdm import tqdm

    from ..envs.base import check_cameras, unknown_name

    names = check_cameras("render_demos", camera, cameras)
    workers = check_workers(workers)
    path = Path(demos)
    with DemoFile(path) as file:
        meta, count, has_states = file.meta, len(file), file.has_sim_states
    if not has_states:
        raise ValueError(
            f"demos={str(path)!r} stores no simulator states ({meta.source}), so it cannot be re-rendered; "
            f"collect demos with: spark-gym demos collect --env {meta.env_id}"
        )
    probe = make_render_env(meta.env_id, meta.env_kwargs)
    try:
        if names is not None:
            for i, name in enumerate(names):
                if name not in probe.valid_cameras:
                    raise unknown_name(f"{probe.suite} camera", name, list(probe.valid_cameras), f"cameras[{i}]")
        else:
            names = tuple(probe.camera_names) if camera is None else (camera,)
        probe.make_camera(names[0], size).close()  # validates the camera and size before any work
        size = probe.image_size if size is None else int(size)
        quality = probe.render_quality
    finally:
        probe.close()
    frames = ordered_map(
        _render_one,
        range(count),
        workers=min(workers, count),
        initializer=_init_worker,
        initargs=(str(path), meta.env_id, meta.env_kwargs, names, size),
    )
    description = f"render {' '.join(names)} {size}px"
    with (
        update_demos(path, out) as file,
        tqdm(total=count, desc=description, unit="episode", dynamic_ncols=True, disable=not progress) as bar,
    ):
        try:
            for name, episode_frames in zip(sorted(file["episodes"]), frames, strict=True):
                for view_camera, view_frames in episode_frames.items():
                    write_pixels(file["episodes"][name], (view_camera, size), view_frames, render_quality=quality)
                bar.update(1)
        finally:
            frames.close()
    return Path(path if out is None else out)
