"""Expert demonstrations: experts, the on-disk format, collection and re-rendering.

- ``collect_demos(env_id, episodes=25, out="demos")``: run the task's expert (``experts.make_expert``) in
  worker processes and keep successful episodes in one HDF5 file per task (``spark-gym demos collect``).
- ``load_demos(path)`` / ``DemoFile(path)``: read them back as typed :class:`Episode` records.
- ``render_demos(path, camera=..., size=...)``: re-render any camera (or several: ``cameras=[...]``) at any size
  from the stored simulator states, bit-identical to the live frames (``spark-gym demos render``);
  ``DemoFile.camera_frames`` reads several cameras' frames of an episode at once (camera -> frames).
- ``export_minari`` / ``import_minari``: Minari datasets with image observations, losslessly.
- ``import_lerobot``: a local LeRobot dataset (v2.x or v3.0: Parquet + MP4/PNG frames), without simulator states.

Nothing here imports h5py, minari or a simulator until it is used (``pip install "spark-gym[demos]"``).
"""

from __future__ import annotations

from .collect import collect_demos, expert_episode, replay_episode
from .lerobot_io import import_lerobot
from .minari_io import export_minari, import_minari
from .render import make_render_env, render_demos, render_episode, render_episode_cameras
from .storage import FORMAT_VERSION, DemoFile, DemoMeta, Episode, load_demos, read_meta
from .writer import DemoWriter, write_demos

__all__ = [
    "FORMAT_VERSION",
    "DemoFile",
    "DemoMeta",
    "DemoWriter",
    "Episode",
    "collect_demos",
    "expert_episode",
    "export_minari",
    "import_lerobot",
    "import_minari",
    "load_demos",
    "make_render_env",
    "read_meta",
    "render_demos",
    "render_episode",
    "render_episode_cameras",
    "replay_episode",
    "write_demos",
]
