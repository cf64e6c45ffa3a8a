"""Behaviour-cloning protocols: the published settings of CortexBench (Meta-World, DMC), R3M (Kitchen) and the
SPARK paper, as presets of one dataclass whose every field can be overridden.

Settings from the public configs (see DESIGN.md, "Behaviour-cloning protocols"). Where spark-gym differs and why:

* Images: CortexBench and R3M render 256 px, resize to 256 (bicubic) and centre-crop 224. The presets do the same
  (``centre_crop`` = 224 / 256): demos and evaluation envs render at ``render_size`` and one encoder,
  ``SparkEncoder.with_centre_crop``, crops for the cached demo features, the online evaluation and the probe alike.
  At other ``image_size`` the same fraction is kept (64 px: render 73, keep the central 64).
* Kitchen horizon: R3M's 50 steps fit our scripted experts on sdoor and light only (R3M resets, demo noise 0.1:
  knob1, ldoor and micro need 72, 113 and 133 steps on average), so evaluation runs for each registered env's own
  horizon (``horizon=None``); ``horizon=50`` evaluates at R3M's.
"""

from __future__ import annotations

import dataclasses
import difflib
from dataclasses import dataclass

ACTIVATIONS = ("relu", "tanh")
CAMERA_MODES = ("average", "fuse")
CRITERIA = ("last", "any", "score")
PAPER_CROP = 224 / 256  # CortexBench and R3M: render 256, resize 256, centre-crop 224
R3M_KITCHEN_CAMERAS = ("left_cap2", "right_cap2")  # R3M's Kitchen views, averaged (spark_gym.envs.kitchen)
SUITES = ("Meta-World", "Kitchen", "DeepMind Control")


@dataclass
class BCProtocol:
    """How one behaviour-cloning evaluation runs.

    Attributes:
        name: the preset it came from.
        demos: demonstrations to train on (the first ``demos`` episodes of the file).
        image_size: side of the frames the encoder is given, pixels (it resizes them to its input size).
        centre_crop: CortexBench's and R3M's image pipeline, the share of the rendered side kept: envs render at
            ``render_size = round(image_size / centre_crop)`` and the encoder resizes to that (bicubic) and keeps the
            central part (224 / 256 = 0.875 in the presets); ``None`` renders at ``image_size``, no crop.
        camera: env camera; ``None`` is the env's protocol camera (the demos' camera must match).
        cameras: several views (``r3m-kitchen``: ``left_cap2`` and ``right_cap2``); ``None``: ``camera`` alone. What
            happens to them is ``camera_mode``'s.
        camera_mode: ``"average"`` (R3M's report: a study trains one policy per camera and averages per seed;
            ``run_bc`` itself then runs ``camera`` alone) or ``"fuse"`` (one policy on every camera's features, one
            batched forward per step; ``run_bc`` runs it).
        camera_fusion: with ``camera_mode="fuse"``: ``"concat"`` or ``"mean"`` over the cameras' features.
        features: a frame's feature: ``"cls"`` (the papers'), ``"mean"``, ``"cls+mean"`` or ``"tokens:KxK"``.
        neck: between the features and the MLP: ``"auto"`` (``conv`` for token features, else ``none``), ``"none"``,
            ``"conv"`` (CortexBench's compression layer) or ``"attention"`` (:mod:`spark_gym.necks`).
        neck_flat_size: a conv neck's output per view, C x K x K (eai-vc: 2048).
        cache_storage: the demo feature cache's dtype on disk, ``"float32"`` or ``"float16"`` (half the size, for
            token features; training then sees float16-rounded features).
        frame_stack: frames of history in the policy input.
        fusion: ``"concat"`` or ``"flare"`` (CortexBench's feature deltas).
        proprio: append the env's proprioception to the features.
        hidden: MLP hidden widths.
        activation: ``"relu"`` or ``"tanh"``.
        batchnorm: BatchNorm1d on the policy input (both papers; statistics frozen at evaluation).
        epochs: passes over the demo frames (CortexBench); ``None`` when ``steps`` is used.
        steps: optimizer steps (R3M); ``None`` when ``epochs`` is used.
        batch_size: samples per step.
        lr: Adam learning rate.
        eval_every: epochs (or steps, for step-based protocols) between evaluations; the last one always runs.
        eval_episodes: rollouts per evaluation.
        seeds: training seeds; each trains its own policy. Evaluation episode ``i`` uses env seed ``10_000 + i``
            for every seed and encoder, so comparisons see the same starts.
        criterion: ``"last"`` (success at the final step, CortexBench's Meta-World rule), ``"any"`` (at any step),
            or ``"score"`` (DMC: return / 1000).
        horizon: evaluation steps per episode; ``None`` is the registered env's ``max_episode_steps``.
        chunk: predict the next ``chunk`` actions and execute them open-loop (action chunking; 1 disables it).
    """

    name: str
    demos: int
    image_size: int = 224
    centre_crop: float | None = None
    camera: str | None = None
    cameras: tuple[str, ...] | None = None
    camera_mode: str = "average"
    camera_fusion: str = "concat"
    features: str = "cls"
    neck: str = "auto"
    neck_flat_size: int = 2048
    cache_storage: str = "float32"
    frame_stack: int = 3
    fusion: str = "flare"
    proprio: bool = True
    hidden: tuple[int, ...] = (256, 256, 256)
    activation: str = "relu"
    batchnorm: bool = True
    epochs: int | None = 100
    steps: int | None = None
    batch_size: int = 256
    lr: float = 1e-3
    eval_every: int = 5
    eval_episodes: int = 25
    seeds: tuple[int, ...] = (100, 200, 300)
    criterion: str = "last"
    horizon: int | None = None
    chunk: int = 1

    def __post_init__(self) -> None:
        self.hidden = tuple(int(h) for h in self.hidden)
        self.seeds = tuple(int(s) for s in self.seeds)
        from spark_gym.envs.base import check_cameras
        from spark_gym.necks import resolve_neck
        from spark_gym.wrappers import FeatureKind, check_camera_fusion, check_history_fusion

        self.cameras = check_cameras("BCProtocol", None, self.cameras)

        if self.camera_mode not in CAMERA_MODES:
            raise ValueError(
                f"BCProtocol.camera_mode={self.camera_mode!r} is unknown; use 'average' (one policy per camera, R3M's "
                "report) or 'fuse' (one policy on all cameras)"
            )
        if self.camera_mode == "fuse" and (self.cameras is None or len(self.cameras) < 2):
            raise ValueError(
                f"BCProtocol.camera_mode='fuse' fuses several cameras, but cameras={self.cameras!r}; give two or more "
                "(e.g. cameras=('left_cap2', 'right_cap2')), or use camera= for one"
            )
        if self.cache_storage not in ("float32", "float16"):
            raise ValueError(f"BCProtocol.cache_storage={self.cache_storage!r} is unknown; use 'float32' or 'float16'")
        check_camera_fusion(self.camera_fusion, "BCProtocol")
        self.features = FeatureKind.parse(self.features, "BCProtocol").spec
        resolve_neck(self.neck, self.features, "BCProtocol")
        names = ("demos", "image_size", "frame_stack", "batch_size", "eval_every", "eval_episodes", "chunk",
                 "neck_flat_size")  # fmt: skip
        for name in names:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"BCProtocol.{name}={value!r} must be an int >= 1")
        if (self.epochs is None) == (self.steps is None):
            raise ValueError(
                f"BCProtocol: set exactly one of epochs={self.epochs!r} (CortexBench) and steps={self.steps!r} (R3M)"
            )
        for name in ("epochs", "steps", "horizon"):
            value = getattr(self, name)
            if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
                raise ValueError(f"BCProtocol.{name}={value!r} must be an int >= 1 or None")
        if not self.seeds:
            raise ValueError("BCProtocol.seeds is empty; give at least one training seed, e.g. seeds=(100,)")
        check_history_fusion(self.fusion, "BCProtocol")
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"BCProtocol.activation={self.activation!r} is unknown; use 'relu' or 'tanh'")
        if self.criterion not in CRITERIA:
            raise ValueError(f"BCProtocol.criterion={self.criterion!r} is unknown; use one of {CRITERIA}")
        if not self.lr > 0:
            raise ValueError(f"BCProtocol.lr={self.lr!r} must be > 0")
        crop = self.centre_crop
        if crop is not None and (isinstance(crop, bool) or not isinstance(crop, (int, float)) or not 0 < crop <= 1):
            raise ValueError(f"BCProtocol.centre_crop={crop!r} must be in (0, 1] (the papers': 224 / 256) or None")
        if any(h < 1 for h in self.hidden):
            raise ValueError(f"BCProtocol.hidden={self.hidden!r}: every width must be >= 1")

    @property
    def render_size(self) -> int:
        """Side envs and demos render at, pixels: ``image_size``, or more when ``centre_crop`` keeps a part."""
        return self.image_size if self.centre_crop is None else round(self.image_size / self.centre_crop)

    def pipeline_options(self) -> dict[str, object]:
        """The :class:`~spark_gym.wrappers.FeaturePipeline` settings of this protocol, one dict for the offline
        training inputs and the online evaluation wrapper alike (so they cannot drift apart)."""
        return {
            "proprio_key": "proprio" if self.proprio else None,
            "frame_stack": self.frame_stack,
            "fusion": self.fusion,
            "dtype": "float32",
            "features": self.features,
            "camera_fusion": self.camera_fusion,
        }

    @property
    def fused_cameras(self) -> tuple[str, ...] | None:
        """The cameras one policy sees together (``camera_mode="fuse"`` with several ``cameras``), else ``None``."""
        if self.camera_mode == "fuse" and self.cameras is not None and len(self.cameras) > 1:
            return self.cameras
        return None

    @property
    def resolved_neck(self) -> str:
        """``neck`` with ``auto`` decided by ``features``."""
        from spark_gym.necks import resolve_neck

        return resolve_neck(self.neck, self.features, "BCProtocol")

    @property
    def step_based(self) -> bool:
        return self.steps is not None

    def replace(self, **overrides: object) -> BCProtocol:
        """A copy with ``overrides`` applied (validated again)."""
        unknown = sorted(set(overrides) - {f.name for f in dataclasses.fields(self)})
        if unknown:
            names = [f.name for f in dataclasses.fields(self)]
            raise ValueError(f"BCProtocol has no field(s) {unknown}; fields: {names}")
        return dataclasses.replace(self, **overrides)


def _cortexbench_metaworld() -> BCProtocol:
    return BCProtocol(
        name="cortexbench-metaworld", demos=25, centre_crop=PAPER_CROP, eval_episodes=25, criterion="last"
    )


def _cortexbench_dmc() -> BCProtocol:
    return BCProtocol(
        name="cortexbench-dmc", demos=100, centre_crop=PAPER_CROP, proprio=False, eval_episodes=10, criterion="score"
    )


def _r3m_kitchen() -> BCProtocol:
    return BCProtocol(
        name="r3m-kitchen",
        demos=25,
        centre_crop=PAPER_CROP,
        cameras=R3M_KITCHEN_CAMERAS,
        frame_stack=1,
        fusion="concat",
        hidden=(256, 256),
        activation="tanh",
        epochs=None,
        steps=20_000,
        batch_size=32,
        eval_every=1000,
        eval_episodes=50,
        seeds=(0, 1, 2),
        criterion="any",
    )


PRESET_NAMES = ("cortexbench-metaworld", "cortexbench-dmc", "r3m-kitchen", "paper")
SUITE_PRESETS = {"Meta-World": "cortexbench-metaworld", "DeepMind Control": "cortexbench-dmc", "Kitchen": "r3m-kitchen"}


def preset(name: str, suite: str | None = None) -> BCProtocol:
    """A protocol by name. ``"paper"`` needs the ``suite``: the SPARK paper's own runs (Kitchen: R3M's settings,
    20k steps, eval every 1k, 4 seeds; Meta-World and DMC: CortexBench's, 100 epochs, eval every 5, 5 seeds).

    Raises:
        ValueError: unknown name (with the closest ones), or ``"paper"`` without a known suite.
    """
    if name not in PRESET_NAMES:
        close = difflib.get_close_matches(name, PRESET_NAMES, n=2, cutoff=0.4)
        hint = f" Did you mean {' or '.join(map(repr, close))}?" if close else ""
        raise ValueError(f"BC preset {name!r} is unknown.{hint} Presets: {', '.join(PRESET_NAMES)}")
    if name == "paper":
        if suite not in SUITE_PRESETS:
            raise ValueError(f"the 'paper' preset depends on the suite; got suite={suite!r}, use one of {SUITES}")
        base = preset(SUITE_PRESETS[suite])
        seeds = (0, 1, 2, 3) if suite == "Kitchen" else (100, 200, 300, 400, 500)
        return base.replace(name="paper", seeds=seeds)
    return {"cortexbench-metaworld": _cortexbench_metaworld, "cortexbench-dmc": _cortexbench_dmc,
            "r3m-kitchen": _r3m_kitchen}[name]()  # fmt: skip


def default_preset(suite: str) -> BCProtocol:
    """The suite's standard protocol (CortexBench for Meta-World and DMC, R3M for Kitchen)."""
    if suite not in SUITE_PRESETS:
        raise ValueError(f"no BC protocol for suite {suite!r}; suites: {SUITES}")
    return preset(SUITE_PRESETS[suite])
