"""The records of a demo file: :class:`Episode` (one demonstration) and :class:`DemoMeta` (how the file was made).

The layout they are stored in is described in :mod:`spark_gym.demos.storage`.
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import datetime, timezone
from typing import Any

import numpy as np

FORMAT_NAME = "spark-gym-demos"
FORMAT_VERSION = 1
SIM_STATE_SPEC = "mjSTATE_INTEGRATION"
View = tuple[str, int]  # (camera, frame side in pixels)


@dataclass
class Episode:
    """One demonstration. ``T`` steps; arrays indexed by step (``T + 1`` where the final observation counts).

    Attributes:
        seed: the ``reset(seed=...)`` that started it (the expert's noise was seeded with it too).
        actions: float32 (T, A).
        rewards: float64 (T,).
        states: float64 (T+1, S): ``info["state"]`` at reset and after each step.
        proprio: float32 (T+1, P); P = 0 where the task has no proprio.
        successes: bool (T,) of ``info["success"]`` after each step; ``None`` where the task defines none (DMC).
        sim_states: float64 (T+1, N) simulator states (``get_sim_state``), or ``None`` (imported without them).
        model_state: float64 (M,) (``get_model_state`` after reset), or ``None``.
        terminated, truncated: how the episode ended.
        score: DMC's ``info["score"]`` (return / 1000) at the last step, else ``None``.
        pixels: frames by view ``(camera, size)``: uint8 (T+1, size, size, 3).

    Example:
        >>> episode = load_demos("demos/Metaworld-assembly-v0.hdf5")[0]
        >>> episode.length, episode.success, episode.actions.shape
        (500, True, (500, 4))
    """

    seed: int
    actions: np.ndarray
    rewards: np.ndarray
    states: np.ndarray
    proprio: np.ndarray
    successes: np.ndarray | None = None
    sim_states: np.ndarray | None = None
    model_state: np.ndarray | None = None
    terminated: bool = False
    truncated: bool = False
    score: float | None = None
    pixels: dict[View, np.ndarray] = field(default_factory=dict)

    @property
    def length(self) -> int:
        """Number of steps T."""
        return len(self.actions)

    @property
    def success(self) -> bool | None:
        """Success at the final step (CortexBench's criterion), or ``None`` without success flags."""
        if self.successes is None:
            return None
        return bool(self.successes[-1]) if len(self.successes) else False

    @property
    def episode_return(self) -> float:
        """Sum of the rewards."""
        return float(np.sum(self.rewards))

    def camera_frames(self, cameras: Sequence[str], size: int) -> dict[str, np.ndarray]:
        """The loaded frames of several cameras at one size, by camera in the order given.

        Args:
            cameras: camera names, e.g. ``["left_cap2", "right_cap2"]``.
            size: frame side, pixels.

        Returns:
            camera -> uint8 (T+1, size, size, 3) (the arrays of ``pixels``, not copies).

        Raises:
            ValueError: a view ``(camera, size)`` is not among the loaded ``pixels``.
        """
        if isinstance(cameras, str):
            raise TypeError(f"cameras={cameras!r} must be a list of camera names, e.g. cameras=[{cameras!r}]")
        missing = [camera for camera in cameras if (camera, int(size)) not in self.pixels]
        if missing:
            raise ValueError(
                f"this episode holds no {int(size)} px frames of camera(s) {missing} (loaded views: "
                f"{sorted(self.pixels) or 'none'}); read them with DemoFile.camera_frames, or render them first: "
                f"spark-gym demos render --cameras {' '.join(missing)} --size {int(size)}"
            )
        return {camera: self.pixels[(camera, int(size))] for camera in cameras}


@dataclass
class DemoMeta:
    """What a demo file records about how it was made (the root attributes).

    Attributes:
        env_id: the registered id, e.g. ``"SparkGym/Metaworld-assembly-v0"``.
        env_kwargs: the ``gym.make`` keyword arguments (``image_size``, ``render_quality``, and ``camera`` or, for
            a multi-camera env, ``cameras``); ``cameras`` lists the observed cameras either way.
        suite: ``"Meta-World"``, ``"Kitchen"`` or ``"DeepMind Control"``.
        expert: the expert's class name (or where imported data came from).
        noise: the expert's action noise (std, in the expert's action units: see ``Expert.noise_scale``;
            Kitchen's are FrankaKitchen-v1's, 1 = 2 rad/s).
        seed: base seed; attempt ``i`` used seed ``seed + i``.
        episodes_requested: how many demos were asked for.
        episodes_tried: how many episodes were run to get them (failures included).
        has_success: whether episodes carry success flags (only successful ones were kept).
        versions: library versions that made it.
        source: ``"spark-gym demos collect"`` or ``"minari:<dataset id>"``.
        created: ISO 8601 time, UTC.
        format_version: the layout version.
    """

    env_id: str
    env_kwargs: dict[str, Any]
    suite: str
    expert: str
    noise: float = 0.0
    seed: int = 0
    episodes_requested: int = 0
    episodes_tried: int = 0
    has_success: bool = True
    versions: dict[str, str] = field(default_factory=dict)
    source: str = "spark-gym demos collect"
    created: str = ""
    format_version: int = FORMAT_VERSION

    @property
    def cameras(self) -> tuple[str, ...]:
        """The cameras the env was observed from: ``env_kwargs["cameras"]``, else ``(env_kwargs["camera"],)``, else
        ``()`` (an imported file that names none)."""
        if self.env_kwargs.get("cameras") is not None:
            return tuple(self.env_kwargs["cameras"])
        camera = self.env_kwargs.get("camera")
        return () if camera is None else (str(camera),)

    @property
    def camera(self) -> str | None:
        """The file's first camera (the one a single-camera reader takes), or ``None`` when it names none."""
        return self.cameras[0] if self.cameras else None

    def to_attrs(self) -> dict[str, Any]:
        return {
            "format": FORMAT_NAME,
            "format_version": self.format_version,
            "env_id": self.env_id,
            "env_kwargs": json.dumps(self.env_kwargs, sort_keys=True),
            "suite": self.suite,
            "expert": self.expert,
            "noise": float(self.noise),
            "seed": int(self.seed),
            "episodes_requested": int(self.episodes_requested),
            "episodes_tried": int(self.episodes_tried),
            "has_success": bool(self.has_success),
            "versions": json.dumps(self.versions, sort_keys=True),
            "source": self.source,
            "created": self.created or datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "sim_state_spec": SIM_STATE_SPEC,
        }

    @classmethod
    def from_attrs(cls, attrs: Any) -> DemoMeta:
        return cls(
            env_id=str(attrs["env_id"]),
            env_kwargs=json.loads(attrs["env_kwargs"]),
            suite=str(attrs["suite"]),
            expert=str(attrs["expert"]),
            noise=float(attrs["noise"]),
            seed=int(attrs["seed"]),
            episodes_requested=int(attrs["episodes_requested"]),
            episodes_tried=int(attrs["episodes_tried"]),
            has_success=bool(attrs["has_success"]),
            versions=json.loads(attrs["versions"]),
            source=str(attrs["source"]),
            created=str(attrs["created"]),
            format_version=int(attrs["format_version"]),
        )


def library_versions() -> dict[str, str]:
    """Versions of spark-gym and the simulator packages that are installed."""
    import importlib.metadata

    versions = {}
    for name in ("spark-gym", "mujoco", "metaworld", "gymnasium-robotics", "dm-control", "gymnasium", "numpy", "h5py"):
        with contextlib.suppress(importlib.metadata.PackageNotFoundError):
            versions[name] = importlib.metadata.version(name)
    return versions
