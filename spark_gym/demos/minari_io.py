"""Minari interop: ``export_minari`` writes a demo file as a Minari dataset, ``import_minari`` reads one back.

Exported datasets follow Minari's standard (minari 0.5.4, HDF5 storage) with image observations, stored
raw (``jpeg_encoding=False``, so nothing is lost): ``observations`` is the env's own
``{"pixels": uint8 (T+1, S, S, 3)[, "proprio": float32 (T+1, P)]}``, ``actions`` float32 (T, A),
``rewards``, ``terminations``, ``truncations``, and ``infos`` per observation (T+1 entries, the first one
for the reset): ``state`` (float64, the oracle state), ``sim_state`` (float64, the simulator state) and,
where the task has success, ``success`` (bool; False at reset). Each episode's ``seed`` is Minari's own
episode seed; its model state, score and final flags ride in the episode metadata (``spark_gym_*``); the
demo file's attributes ride in the dataset metadata (``spark_gym``, JSON). ``env_spec`` is the registered
id with the file's kwargs, so ``dataset.recover_environment()`` makes the env the demos came from.

Exported with several ``cameras``, the env is the multi-camera one (``cameras=[...]``), whose observations are
``{"pixels/<camera>": uint8 (S, S, 3), ...[, "proprio"]}``. Minari's HDF5 storage reads a ``/`` in a key as a group
(a flat ``"pixels/<camera>"`` key is written but cannot be read back), so the dataset nests them:
``observations["pixels"][<camera>]`` uint8 (T+1, S, S, 3), stored at the very path ``observations/pixels/<camera>``
of the env's key; ``dataset.observation_space["pixels"][c]`` equals the recovered env's
``observation_space["pixels/" + c]``.

Importing such a dataset gives back the demo file exactly; other Minari datasets import too (their
observations become ``pixels`` / ``proprio`` / ``states``), without simulator states.
"""

from __future__ import annotations

import contextlib
import json
import os
import warnings
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import require
from .render import make_render_env, render_episode_cameras
from .storage import DemoFile, DemoMeta, Episode, View
from .writer import DemoWriter, check_writable_target

EXTRA = "demos"


@contextlib.contextmanager
def _datasets_root(root: str | os.PathLike | None) -> Iterator[None]:
    # Minari finds its datasets folder through MINARI_DATASETS_PATH (default ~/.minari/datasets).
    if root is None:
        yield
        return
    before = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(Path(root).resolve())
    try:
        yield
    finally:
        if before is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = before


def default_dataset_id(env_id: str) -> str:
    """``spark-gym/<env name, lower case>/expert-v0``, e.g. ``spark-gym/metaworld-assembly/expert-v0``."""
    name = env_id.split("/", 1)[-1].rsplit("-v", 1)[0].lower()
    return f"spark-gym/{name}/expert-v0"


def export_minari(
    demos: str | os.PathLike,
    dataset_id: str | None = None,
    *,
    view: View | None = None,
    cameras: Sequence[str] | None = None,
    size: int | None = None,
    root: str | os.PathLike | None = None,
    author: str | None = None,
    author_email: str | None = None,
    code_permalink: str | None = None,
    description: str | None = None,
) -> Path:
    """Write a demo file as a Minari dataset; returns the dataset's folder.

    Args:
        demos: a demo file.
        dataset_id: Minari id, ``namespace/name/dataset-vN``; default ``default_dataset_id(env id)``.
        view: ``(camera, size)`` of the image observations (key ``pixels``); default the file's only stored view,
            else the file's camera and image size. Frames that are not stored are rendered from the states.
        cameras: several cameras instead of ``view``, in this order: the dataset's env is made with
            ``cameras=[...]`` (its ``pixels/<camera>`` keys), its observations nest them as
            ``observations["pixels"][<camera>]`` (see the module notes). A file collected with several cameras
            exports them all by default.
        size: their side, pixels, instead of ``view``'s (default: the file's image size).
        root: Minari's datasets folder (default: ``MINARI_DATASETS_PATH`` or ``~/.minari/datasets``).
        author, author_email, code_permalink, description: Minari's dataset metadata.

    Raises:
        ValueError: the dataset exists already, a view is not stored and cannot be rendered, or ``view`` is given
            with ``cameras`` or ``size``.
    """
    minari = require("minari", EXTRA)
    import gymnasium as gym

    import spark_gym.envs  # noqa: F401  (registers the SparkGym/* ids; sets MUJOCO_GL before mujoco loads)
    from spark_gym.envs.base import check_cameras, check_size

    with DemoFile(demos) as file:
        meta, stored, has_states = file.meta, file.views, file.has_sim_states
        episodes = [file.episode(i, pixels=False) for i in range(len(file))]
    if view is not None and (cameras is not None or size is not None):
        raise ValueError(
            f"view={view} was given with cameras={cameras!r} / size={size!r}; pass view=(camera, size) for one camera "
            "or cameras=[...] (and size) for several"
        )
    names = check_cameras("export_minari", None, cameras)
    if names is None and view is None and meta.env_kwargs.get("cameras") is not None:
        names = meta.cameras  # a multi-camera collection: all of its cameras
    if names is None and view is None and size is not None:
        check_size("export_minari", "size", size)
        view = (_file_camera(meta), int(size))
    if names is not None:
        if size is None:
            size = int(meta.env_kwargs["image_size"])
        check_size("export_minari", "size", size)
        size = int(size)
        views = [(name, size) for name in names]
        base = {k: v for k, v in meta.env_kwargs.items() if k not in ("camera", "cameras")}
        env_kwargs = {**base, "cameras": list(names), "image_size": size}
        recorded: dict[str, Any] = {"view": [names[0], size], "cameras": list(names)}
    else:
        if view is None:
            default = (_file_camera(meta), int(meta.env_kwargs["image_size"]))
            view = stored[0] if len(stored) == 1 else default
        view = (str(view[0]), int(view[1]))
        views = [view]
        env_kwargs = {**meta.env_kwargs, "camera": view[0], "image_size": view[1]}
        env_kwargs.pop("cameras", None)
        recorded = {"view": list(view)}
    missing = [v for v in views if v not in stored]
    if missing and not has_states:
        raise ValueError(
            f"view(s) {missing} are not stored in {str(demos)!r} (stored: {stored}), which has no states either"
        )
    dataset_id = default_dataset_id(meta.env_id) if dataset_id is None else dataset_id
    env = gym.make(meta.env_id, **env_kwargs)
    observation_space = env.observation_space
    if names is not None:  # pixels/<camera> nested as pixels -> <camera> (Minari's HDF5 storage)
        spaces = env.observation_space.spaces
        nested = {"pixels": gym.spaces.Dict({c: spaces[f"pixels/{c}"] for c in names}, sort_keys=False)}
        nested |= {key: space for key, space in spaces.items() if not key.startswith("pixels/")}
        observation_space = gym.spaces.Dict(nested, sort_keys=False)
    renderer = make_render_env(meta.env_id, meta.env_kwargs) if missing else None
    cams: list[Any] = []
    try:
        cams.extend(renderer.make_camera(*v) for v in missing)
        buffers = []
        with DemoFile(demos) as file:
            for i, episode in enumerate(episodes):
                frames = file.episode(i, pixels=[v for v in views if v in stored]).pixels
                if missing:
                    rendered = render_episode_cameras(renderer, episode, [c for c, _ in missing], renderers=cams)
                    frames.update({(c, s): rendered[c] for c, s in missing})
                if names is None:
                    observations: dict[str, Any] = {"pixels": frames[views[0]]}
                else:
                    observations = {"pixels": {camera: frames[v] for camera, v in zip(names, views, strict=True)}}
                buffers.append(_buffer(minari, i, episode, observations))
        with _datasets_root(root), warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*is set to None", category=UserWarning)
            dataset = minari.create_dataset_from_buffers(
                dataset_id,
                buffers,
                env=env,
                observation_space=observation_space,
                algorithm_name=meta.expert,
                author=author,
                author_email=author_email,
                code_permalink=code_permalink,
                description=description or f"spark-gym expert demos of {meta.env_id} ({meta.expert})",
                requirements=[f"{name}=={v}" for name, v in meta.versions.items() if name in _REQUIREMENTS],
                jpeg_encoding=False,
            )
            dataset.storage.update_metadata(
                {"spark_gym": json.dumps({**meta.to_attrs(), **recorded, "episodes": len(episodes)})}
            )
            dataset.storage.update_episode_metadata([_episode_metadata(e) for e in episodes])
            return Path(dataset.storage.data_path).parent
    finally:
        env.close()
        for cam in cams:
            cam.close()
        if renderer is not None:
            renderer.close()


_REQUIREMENTS = ("mujoco", "metaworld", "gymnasium-robotics", "dm-control")


def _buffer(minari: Any, index: int, episode: Episode, pixels: dict[str, Any]) -> Any:
    """One episode as Minari's buffer; ``pixels``: ``{"pixels": frames}`` or ``{"pixels": {camera: frames}}``."""
    from minari.data_collector import EpisodeBuffer

    T = episode.length
    observations: dict[str, np.ndarray] = dict(pixels)
    if episode.proprio.shape[1]:
        observations["proprio"] = episode.proprio
    infos: dict[str, np.ndarray] = {"state": episode.states}
    if episode.sim_states is not None:
        infos["sim_state"] = episode.sim_states
    if episode.successes is not None:
        infos["success"] = np.concatenate([[False], episode.successes])
    terminations = np.zeros(T, bool)
    truncations = np.zeros(T, bool)
    if T:
        terminations[-1], truncations[-1] = episode.terminated, episode.truncated
    return EpisodeBuffer(
        id=index,
        seed=int(episode.seed),
        observations=observations,
        actions=episode.actions,
        rewards=episode.rewards,
        terminations=terminations,
        truncations=truncations,
        infos=infos,
    )


def _episode_metadata(episode: Episode) -> dict[str, Any]:
    metadata: dict[str, Any] = {
        "spark_gym_terminated": bool(episode.terminated),
        "spark_gym_truncated": bool(episode.truncated),
    }
    if episode.model_state is not None:
        metadata["spark_gym_model_state"] = episode.model_state
    if episode.score is not None:
        metadata["spark_gym_score"] = float(episode.score)
    return metadata


def _open_dataset(minari: Any, dataset: str | os.PathLike, root: str | os.PathLike | None) -> tuple[Any, str]:
    path = Path(dataset)
    if path.is_dir():
        data = path / "data" if (path / "data").is_dir() else path
        return minari.MinariDataset(data), str(path)
    with _datasets_root(root):
        try:
            return minari.load_dataset(str(dataset)), str(dataset)
        except FileNotFoundError as exc:
            raise ValueError(
                f"dataset={str(dataset)!r} is neither a folder nor a local Minari dataset id ({exc}); "
                f"local ids: {', '.join(minari.list_local_datasets()) or 'none'}"
            ) from exc


def import_minari(
    dataset: str | os.PathLike,
    out: str | os.PathLike,
    *,
    root: str | os.PathLike | None = None,
    overwrite: bool = False,
) -> Path:
    """Write a Minari dataset as a demo file; returns its path.

    Args:
        dataset: a Minari dataset id (looked up in ``root``) or the dataset's folder.
        out: the demo file to write (``.hdf5``).
        root: Minari's datasets folder (default: ``MINARI_DATASETS_PATH`` or ``~/.minari/datasets``).
        overwrite: replace an existing demo file.
    """
    minari = require("minari", EXTRA)
    out = check_writable_target(out, overwrite=overwrite)
    data, name = _open_dataset(minari, dataset, root)
    metadata = data.storage.metadata
    spark = json.loads(metadata["spark_gym"]) if "spark_gym" in metadata else None
    spec = data.env_spec
    if spark is not None:
        meta = DemoMeta.from_attrs(spark)
        view: View = (str(spark["view"][0]), int(spark["view"][1]))
    else:
        kwargs = dict(spec.kwargs) if spec is not None else {}
        meta = DemoMeta(
            env_id=spec.id if spec is not None else "",
            env_kwargs=kwargs,
            suite="",
            expert=str(metadata.get("algorithm_name", "unknown")),
            source=f"minari:{metadata.get('dataset_id', name)}",
        )
        view = (str(kwargs.get("camera", "minari")), 0)
    episode_metadata = list(data.storage.get_episode_metadata(data.episode_indices))
    has_success = True
    with DemoWriter(out, overwrite=overwrite) as writer:
        for raw, extra in zip(data.iterate_episodes(), episode_metadata, strict=True):
            episode = _episode(raw, extra, view)
            has_success &= episode.successes is not None
            writer.add(episode)
        if spark is None:
            meta.has_success = has_success and writer.count > 0
            meta.episodes_requested = meta.episodes_tried = writer.count
        return writer.close(meta)


def _episode(raw: Any, extra: dict[str, Any], view: View) -> Episode:
    T = len(raw.rewards)
    obs = raw.observations
    infos = raw.infos or {}
    pixels: dict[View, np.ndarray] = {}
    proprio = np.zeros((T + 1, 0), np.float32)
    states = np.zeros((T + 1, 0), np.float64)
    parts = obs if isinstance(obs, dict) else {"pixels" if np.asarray(obs).ndim == 4 else "state": obs}
    for key, value in parts.items():
        if key == "pixels" and isinstance(value, dict):  # exported with several cameras: pixels -> <camera>
            for camera, frames in value.items():
                frames = np.asarray(frames)
                pixels[(str(camera), view[1] or frames.shape[1])] = frames.astype(np.uint8)
            continue
        value = np.asarray(value)
        if key == "pixels" and value.ndim == 4:
            pixels[(view[0], view[1] or value.shape[1])] = value.astype(np.uint8)
        elif key.startswith("pixels/") and value.ndim == 4:  # a multi-camera env's pixels/<camera>
            pixels[(key.removeprefix("pixels/"), view[1] or value.shape[1])] = value.astype(np.uint8)
        elif key == "proprio":
            proprio = value.astype(np.float32).reshape(T + 1, -1)
        elif value.dtype != object:
            states = np.concatenate([states, value.astype(np.float64).reshape(T + 1, -1)], axis=1)
    if "state" in infos:
        states = np.asarray(infos["state"], np.float64).reshape(T + 1, -1)
    success = infos.get("success")
    model_state = extra.get("spark_gym_model_state")
    terminations, truncations = np.asarray(raw.terminations), np.asarray(raw.truncations)
    return Episode(
        seed=int(extra.get("seed", -1)) if extra.get("seed") is not None else -1,
        actions=np.asarray(raw.actions, np.float32).reshape(T, -1),
        rewards=np.asarray(raw.rewards, np.float64),
        states=states,
        proprio=proprio,
        successes=None if success is None else np.asarray(success, bool)[1:],
        sim_states=np.asarray(infos["sim_state"], np.float64) if "sim_state" in infos else None,
        model_state=None if model_state is None else np.asarray(model_state, np.float64),
        terminated=bool(extra.get("spark_gym_terminated", T and terminations[-1])),
        truncated=bool(extra.get("spark_gym_truncated", T and truncations[-1])),
        score=float(extra["spark_gym_score"]) if "spark_gym_score" in extra else None,
        pixels=pixels,
    )


def _file_camera(meta: Any) -> str:
    """The demo file's camera, or ``ValueError`` naming the fix when it records none (an imported file)."""
    if meta.camera is None:
        raise ValueError(
            f"the demo file of {meta.env_id!r} records no camera (imported frames); pass view=(camera, size) with the "
            "camera its frames are stored under"
        )
    return meta.camera
