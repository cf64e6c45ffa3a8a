"""``BCAgent``: a trained BC policy with everything needed to act: its input kind, the feature pipeline's settings,
the env it was trained for and its action-chunk queue (``reset`` / ``select_action``, as lerobot's
``ACTPolicy``). One directory holds it (``agent.json`` + ``policy.safetensors`` [+ ``encoder/``]), so

    agent = BCAgent.load("runs/bc/agents/seed-100")
    envs = agent.make_envs(num_envs=5)
    obs, info = envs.reset(seed=0); agent.reset()
    obs, *_, info = envs.step(agent.select_action(obs, info))

replays the policy that was trained.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import torch

from .policy import BCPolicy

if TYPE_CHECKING:
    from spark_gym.envs import Vectorization

CONFIG_FILE = "agent.json"
POLICY_FILE = "policy.safetensors"
ENCODER_DIR = "encoder"
INPUT_KINDS = ("features", "oracle-state")
FORMAT_VERSION = 1


@dataclass
class AgentConfig:
    """What a :class:`BCAgent` is, as JSON.

    Attributes:
        env_id: the registered task.
        env_kwargs: its ``gym.make`` keyword arguments (camera, image size at render time, ...).
        inputs: ``"features"`` (the encoder pipeline's observations) or ``"oracle-state"`` (``info["state"]``,
            the simulator's low-dimensional state; no pixels are rendered).
        encoder: a preset name, an encoder directory, or ``"encoder"`` for the copy saved in the agent's directory;
            ``None`` for the oracle.
        centre_crop: the CortexBench / R3M crop applied to the loaded encoder (``None``: none, or saved in the copy).
        encoder_sha256: the encoder's fingerprint (weights + preprocessing), checked when loading.
        policy_sha256: SHA-256 of ``policy.safetensors``, checked when loading (``None`` in agents saved before).
        pipeline: ``FeaturePipeline`` options (``proprio_key``, ``frame_stack``, ``fusion``, ``dtype``).
        chunk: actions predicted per policy call (the queue's length).
        action_low, action_high: the env's action bounds; actions are clipped to them.
        policy: ``BCPolicy`` constructor arguments (``input_dim``, ``action_dim`` = A x chunk, ``hidden``, ...).
        protocol: the BC protocol trained under, for the record.
    """

    env_id: str
    env_kwargs: dict[str, Any]
    inputs: Literal["features", "oracle-state"]
    encoder: str | None
    pipeline: dict[str, Any]
    chunk: int
    action_low: list[float]
    action_high: list[float]
    policy: dict[str, Any]
    centre_crop: float | None = None
    encoder_sha256: str | None = None
    policy_sha256: str | None = None
    protocol: dict[str, Any] = field(default_factory=dict)
    version: int = FORMAT_VERSION

    def __post_init__(self) -> None:
        if self.inputs not in INPUT_KINDS:
            raise ValueError(f"inputs={self.inputs!r} is unknown; use one of {INPUT_KINDS}")
        if (self.inputs == "features") != (self.encoder is not None):
            raise ValueError("a 'features' agent needs an encoder and an 'oracle-state' agent has none")


class BCAgent:
    """A BC policy that acts in its env: ``reset()`` at each episode start, then ``select_action(obs, info)``.

    Args:
        policy: the trained ``BCPolicy`` (put in eval mode here).
        config: see :class:`AgentConfig`.
        encoder: the loaded ``SparkEncoder`` of a ``"features"`` agent (with its crop), used by :meth:`make_envs`.
    """

    def __init__(self, policy: BCPolicy, config: AgentConfig, encoder: Any = None) -> None:
        if config.inputs == "features" and encoder is None:
            raise ValueError("a 'features' BCAgent needs its encoder (load it with BCAgent.load)")
        self.policy = policy.eval()
        self.config = config
        self.encoder = encoder
        self.action_dim = policy.action_dim // config.chunk
        self._low = np.asarray(config.action_low, np.float32)
        self._high = np.asarray(config.action_high, np.float32)
        self._queue: deque[np.ndarray] = deque()

    @classmethod
    def create(cls, policy: BCPolicy, *, env_id: str, env_kwargs: dict[str, Any], encoder: Any,
               pipeline: dict[str, Any], chunk: int, action_space: Any, protocol: dict[str, Any] | None = None,
               centre_crop: float | None = None) -> BCAgent:  # fmt: skip
        """An agent from the parts BC training has (``encoder=None``: an oracle-state agent)."""
        sha256 = None if encoder is None else encoder.fingerprint(provenance=False)
        config = AgentConfig(
            env_id=env_id, env_kwargs=dict(env_kwargs), inputs="oracle-state" if encoder is None else "features",
            encoder=None if encoder is None else str(encoder.source), pipeline=dict(pipeline), chunk=int(chunk),
            action_low=np.asarray(action_space.low, float).tolist(),
            action_high=np.asarray(action_space.high, float).tolist(),
            policy={"input_dim": policy.input_dim, "action_dim": policy.action_dim, **policy.settings},
            centre_crop=centre_crop, encoder_sha256=sha256,
            protocol=dict(protocol or {}),
        )  # fmt: skip
        return cls(policy, config, encoder)

    # -- acting --------------------------------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget queued actions: call at the start of every (batch of) episode(s)."""
        self._queue.clear()

    def policy_input(self, obs: Any, info: dict[str, Any] | None = None) -> np.ndarray:
        """float32 (N, F): the wrapped observation, or ``info["state"]`` for an oracle-state agent."""
        if self.config.inputs == "oracle-state":
            if info is None or "state" not in info:
                raise ValueError("an oracle-state agent reads info['state']: pass select_action(obs, info)")
            return np.asarray(info["state"], np.float32)
        return np.asarray(obs, np.float32)

    def select_action(self, obs: Any, info: dict[str, Any] | None = None) -> np.ndarray:
        """float32 (N, A) actions for a batch of N envs, clipped to the env's bounds; the policy runs once per
        ``chunk`` calls and the queue hands out its predictions in order."""
        if not self._queue:
            inputs = self.policy_input(obs, info)
            with torch.no_grad():
                out = self.policy(torch.as_tensor(inputs, dtype=torch.float32)).numpy()
            self._queue.extend(out.reshape(len(inputs), self.config.chunk, self.action_dim).transpose(1, 0, 2))
        return np.clip(self._queue.popleft(), self._low, self._high).astype(np.float32)

    def make_envs(self, num_envs: int = 1, *, vectorization: Vectorization = "sync", workers: int | None = None) -> Any:
        """A vector env of the agent's task whose observations are what :meth:`select_action` takes.

        Args:
            num_envs: sub-envs.
            vectorization: ``"sync"`` (every env in this process) or ``"async"`` (one spawned process per env,
                stepped in parallel; see :func:`spark_gym.envs.make_vector_env`). Either way the encoder runs here,
                once per step on the batch of all envs' frames, and the episodes are the same.
            workers: async only: envs stepping at once (default: one per core); each worker keeps to
                ``cores // min(workers, num_envs)`` threads (at least 1).

        Raises:
            ValueError: an unknown ``vectorization``.
        """
        from spark_gym.envs import make_vector_env
        from spark_gym.envs.vector import check_vectorization
        from spark_gym.wrappers import SparkVectorObservationWrapper

        oracle = self.config.inputs == "oracle-state"  # the oracle never looks at pixels: skip the renderer
        check_vectorization(vectorization, "BCAgent.make_envs: vectorization")
        envs = make_vector_env(self.config.env_id, num_envs, vectorization=vectorization, workers=workers,
                               render_pixels=not oracle, **self.config.env_kwargs)  # fmt: skip
        if oracle:
            return envs
        try:
            return SparkVectorObservationWrapper(envs, encoder=self.encoder, **self.config.pipeline)
        except BaseException:
            envs.close()
            raise

    # -- one directory ---------------------------------------------------------------------------------------------
    def save(self, directory: str | os.PathLike[str], *, copy_encoder: bool | None = None) -> Path:
        """Write ``agent.json`` and ``policy.safetensors`` (and ``encoder/`` when copied), atomically: the directory
        appears complete or not at all.

        Args:
            directory: the agent's folder (replaced if it exists).
            copy_encoder: save the encoder into the folder. ``None``: only when it cannot be loaded by its spec (a
                preset name or an existing encoder directory are referenced, not copied: BC runs of one encoder
                share it, and loading checks the fingerprint).
        """
        from safetensors.torch import save_file

        from spark_gym.encoders import list_encoders
        from spark_gym.files import file_sha256, remove_stale_staging, replace_directory, staging_path

        target = Path(directory).absolute()
        target.parent.mkdir(parents=True, exist_ok=True)
        remove_stale_staging(target)
        staging = staging_path(target)
        staging.mkdir()
        try:
            config = self.config
            if self.encoder is not None:
                spec = str(config.encoder)
                # An agent loaded with a copied encoder copies it again ("encoder" names its own folder).
                loadable = spec != ENCODER_DIR and (spec in list_encoders() or Path(spec).is_dir())
                if copy_encoder or (copy_encoder is None and not loadable):
                    source = self.encoder.source
                    try:  # its preprocessing (and crop) saved with it
                        self.encoder.save_pretrained(staging / ENCODER_DIR)
                    finally:  # save_pretrained repoints source at the staging folder, which is about to move
                        self.encoder.source = source
                    config = dataclasses.replace(config, encoder=ENCODER_DIR, centre_crop=None)
                elif Path(spec).is_dir():
                    config = dataclasses.replace(config, encoder=str(Path(spec).absolute()))
            state = {k: v.detach().cpu().contiguous() for k, v in self.policy.state_dict().items()}
            save_file(state, staging / POLICY_FILE)
            config = dataclasses.replace(config, policy_sha256=file_sha256(staging / POLICY_FILE))
            (staging / CONFIG_FILE).write_text(json.dumps(dataclasses.asdict(config), indent=1))
            replace_directory(staging, target)
        except BaseException:
            shutil.rmtree(staging, ignore_errors=True)
            raise
        return target

    @classmethod
    def load(cls, directory: str | os.PathLike[str], *, device: str = "cpu") -> BCAgent:
        """The agent saved in ``directory`` by :meth:`save`.

        Raises:
            FileNotFoundError: not an agent directory.
            ValueError: a damaged file (``agent.json`` unreadable, ``policy.safetensors`` not matching its SHA-256
                or unreadable), or its encoder's weights differ from those it was trained with.
        """
        from safetensors.torch import load_file

        from spark_gym.encoders import load_encoder
        from spark_gym.files import file_sha256

        folder = Path(directory)
        if not (folder / CONFIG_FILE).is_file() or not (folder / POLICY_FILE).is_file():
            raise FileNotFoundError(
                f"{str(folder)!r} is not a BC agent directory (it needs {CONFIG_FILE} and {POLICY_FILE}); agents are "
                "written by run_bc under <out_dir>/agents/ or by BCAgent.save"
            )
        damaged = "is damaged (truncated or changed on disk); save the agent again or rerun its BC run"
        try:
            config = AgentConfig(**json.loads((folder / CONFIG_FILE).read_text()))
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ValueError(f"{str(folder / CONFIG_FILE)!r} {damaged} ({exc})") from exc
        weights = folder / POLICY_FILE
        if config.policy_sha256 is not None and file_sha256(weights) != config.policy_sha256:
            raise ValueError(f"{str(weights)!r} does not match the SHA-256 recorded when it was saved: it {damaged}")
        try:
            state = load_file(weights)
        except Exception as exc:  # safetensors' own error types (SafetensorError, OSError) on a broken file
            raise ValueError(f"{str(weights)!r} {damaged} ({exc})") from exc
        policy = BCPolicy(**config.policy)
        policy.load_state_dict(state)
        encoder = None
        if config.encoder is not None:
            spec = folder / ENCODER_DIR if config.encoder == ENCODER_DIR else config.encoder
            encoder = load_encoder(spec, device=device)
            if config.centre_crop is not None:
                encoder = encoder.with_centre_crop(config.centre_crop)
            if config.encoder_sha256 is not None and encoder.fingerprint(provenance=False) != config.encoder_sha256:
                raise ValueError(
                    f"the encoder {str(spec)!r} of agent {str(folder)!r} is not the one it was trained with (its "
                    "weights or preprocessing changed); retrain the agent or restore that encoder"
                )
        return cls(policy, config, encoder)
