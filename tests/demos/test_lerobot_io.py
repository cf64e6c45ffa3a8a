"""``import_lerobot`` on LeRobot datasets written here by the format's layout (v2.1 per-episode files with an H.264
video, v3.0 multi-episode files with an AV1 video, LeRobot's default codec), with real Parquet, MP4 and PNG files."""

from __future__ import annotations

import io
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pa = pytest.importorskip("pyarrow")
pq = pytest.importorskip("pyarrow.parquet")
av = pytest.importorskip("av")
Image = pytest.importorskip("PIL.Image")

from spark_gym.demos import DemoFile, import_lerobot, load_demos, read_meta  # noqa: E402

FPS = 10
LENGTHS = (5, 7)
H, W, MARGIN = 48, 64, 8  # the top camera is 48 x 64: an 8-column margin on each side is cropped away


def level(episode: int, frame: int) -> int:
    """The grey level of the top camera's centre in (episode, frame): 25 apart, so a decoded frame names itself."""
    return 20 + 25 * frame + 10 * episode


def make_episode(e: int, n: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(e)
    top = np.zeros((n, H, W, 3), np.uint8)
    for f in range(n):
        top[f, :, MARGIN : W - MARGIN] = level(e, f)
    top[:, :, :MARGIN] = (255, 0, 0)
    top[:, :, W - MARGIN :] = (0, 0, 255)
    success = np.zeros(n, bool)
    success[-1] = True  # reached by the last action, as LeRobot's sim datasets mark it
    return {
        "observation.state": rng.normal(size=(n, 3)).astype(np.float32),
        "observation.environment_state": rng.normal(size=(n, 2)).astype(np.float32),
        "action": rng.normal(size=(n, 2)).astype(np.float32),
        "next.reward": rng.uniform(size=n).astype(np.float32),
        "next.success": success,
        "next.done": success.copy(),
        "observation.images.top": top,
        "observation.images.wrist": rng.integers(0, 256, (n, 32, 32, 3), dtype=np.uint8),
    }


EPISODES = [make_episode(e, n) for e, n in enumerate(LENGTHS)]

FEATURES = {
    "observation.state": {"dtype": "float32", "shape": [3], "names": None},
    "observation.environment_state": {"dtype": "float32", "shape": [2], "names": None},
    "action": {"dtype": "float32", "shape": [2], "names": None},
    "next.reward": {"dtype": "float32", "shape": [1], "names": None},
    "next.success": {"dtype": "bool", "shape": [1], "names": None},
    "next.done": {"dtype": "bool", "shape": [1], "names": None},
    "observation.images.top": {"dtype": "video", "shape": [H, W, 3], "names": ["height", "width", "channel"]},
    "observation.images.wrist": {"dtype": "image", "shape": [32, 32, 3], "names": ["height", "width", "channel"]},
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}


def write_video(path: Path, frames: np.ndarray, codec: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(path), "w") as container:
        stream = container.add_stream(codec, rate=FPS)
        stream.height, stream.width, stream.pix_fmt = H, W, "yuv420p"
        for frame in frames:
            container.mux(stream.encode(av.VideoFrame.from_ndarray(frame, format="rgb24")))
        container.mux(stream.encode())


def png(image: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    Image.fromarray(image).save(buffer, format="PNG")
    return buffer.getvalue()


def table(episodes: list[tuple[int, dict[str, np.ndarray]]], start: int) -> pa.Table:
    """Frame rows of ``episodes`` (index, arrays) as LeRobot writes them (images as PNG structs, no video columns)."""
    columns: dict[str, list] = {key: [] for key, f in FEATURES.items() if f["dtype"] != "video"}
    index = start
    for e, ep in episodes:
        for f in range(len(ep["action"])):
            for key in ("observation.state", "observation.environment_state", "action"):
                columns[key].append(ep[key][f].tolist())
            for key in ("next.reward", "next.success", "next.done"):
                columns[key].append(ep[key][f].item())
            columns["observation.images.wrist"].append({"bytes": png(ep["observation.images.wrist"][f]), "path": None})
            columns["timestamp"].append(f / FPS)
            columns["frame_index"].append(f)
            columns["episode_index"].append(e)
            columns["index"].append(index)
            columns["task_index"].append(0)
            index += 1
    # Frames out of order on disk: the reader must sort by frame_index.
    order = np.random.default_rng(0).permutation(index - start)
    return pa.table({key: [values[i] for i in order] for key, values in columns.items()})


def info(version: str, data_path: str, video_path: str) -> dict:
    return {
        "codebase_version": version,
        "robot_type": "test-arm",
        "fps": FPS,
        "chunks_size": 1000,
        "total_episodes": len(LENGTHS),
        "total_frames": sum(LENGTHS),
        "data_path": data_path,
        "video_path": video_path,
        "features": FEATURES,
    }


def write_v21(root: Path) -> Path:
    (root / "meta").mkdir(parents=True)
    spec = info(
        "v2.1",
        "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
        "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4",
    )
    (root / "meta" / "info.json").write_text(json.dumps(spec))
    lines, start = [], 0
    for e, ep in enumerate(EPISODES):
        data = root / f"data/chunk-000/episode_{e:06d}.parquet"
        data.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(table([(e, ep)], start), data)
        write_video(root / f"videos/chunk-000/observation.images.top/episode_{e:06d}.mp4", ep["observation.images.top"],
                    "libx264")  # fmt: skip
        lines.append(json.dumps({"episode_index": e, "tasks": ["push"], "length": len(ep["action"])}))
        start += len(ep["action"])
    (root / "meta" / "episodes.jsonl").write_text("\n".join(lines) + "\n")
    return root


def write_v30(root: Path) -> Path:
    (root / "meta" / "episodes" / "chunk-000").mkdir(parents=True)
    spec = info(
        "v3.0",
        "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4",
    )
    (root / "meta" / "info.json").write_text(json.dumps(spec))
    data = root / "data/chunk-000/file-000.parquet"
    data.parent.mkdir(parents=True)
    pq.write_table(table(list(enumerate(EPISODES)), 0), data)
    # One video holds both episodes back to back; each episode's rows say where its frames start.
    frames = np.concatenate([ep["observation.images.top"] for ep in EPISODES])
    # AV1 is LeRobot's default codec; a PyAV build without the SVT-AV1 encoder still tests the layout with H.264.
    codec = "libsvtav1" if "libsvtav1" in av.codecs_available else "libx264"
    write_video(root / "videos/observation.images.top/chunk-000/file-000.mp4", frames, codec)
    rows, start = [], 0
    for e, n in enumerate(LENGTHS):
        key = "videos/observation.images.top"
        rows.append({"episode_index": e, "tasks": ["push"], "length": n, "data/chunk_index": 0, "data/file_index": 0,
                     "dataset_from_index": start, "dataset_to_index": start + n, f"{key}/chunk_index": 0,
                     f"{key}/file_index": 0, f"{key}/from_timestamp": start / FPS,
                     f"{key}/to_timestamp": (start + n) / FPS})  # fmt: skip
        start += n
    pq.write_table(pa.Table.from_pylist(rows), root / "meta/episodes/chunk-000/file-000.parquet")
    return root


@pytest.fixture(params=["v2.1", "v3.0"])
def dataset(request, tmp_path) -> Path:
    return (write_v21 if request.param == "v2.1" else write_v30)(tmp_path / f"lerobot-{request.param}")


def test_import_gives_steps_states_rewards_success_and_frames(dataset, tmp_path):
    out = import_lerobot(dataset, tmp_path / "demos.hdf5", env_id="SparkGym/Metaworld-reach-v0")
    episodes = load_demos(out)
    assert [e.length for e in episodes] == [n - 1 for n in LENGTHS]
    for e, (episode, source) in enumerate(zip(episodes, EPISODES, strict=True)):
        n = len(source["action"])
        np.testing.assert_array_equal(episode.actions, source["action"][: n - 1])  # the last action is dropped
        np.testing.assert_array_equal(episode.proprio, source["observation.state"])
        expected_states = np.concatenate([source["observation.state"], source["observation.environment_state"]], 1)
        np.testing.assert_array_equal(episode.states, expected_states.astype(np.float64))
        rewards = source["next.reward"].astype(np.float64)
        np.testing.assert_allclose(episode.rewards[:-1], rewards[: n - 2])
        assert episode.rewards[-1] == pytest.approx(rewards[n - 2] + rewards[n - 1])  # the dropped action's reward
        assert episode.episode_return == pytest.approx(rewards.sum())
        assert episode.success is True and not episode.successes[:-1].any()
        assert episode.terminated and not episode.truncated and episode.sim_states is None
        top = episode.pixels[("top", H)]
        assert top.shape == (n, H, H, 3) and top.dtype == np.uint8
        # Every frame is the right one (episode 1 of v3.0 starts mid-video) and the coloured margins are cropped off.
        centre = top[:, 4:-4, 4:-4].reshape(n, -1, 3).astype(float)
        np.testing.assert_allclose(centre.mean(axis=1), [[level(e, f)] * 3 for f in range(n)], atol=4)
        assert np.abs(centre - centre.mean(axis=1, keepdims=True)).max() < 12
        np.testing.assert_array_equal(episode.pixels[("wrist", 32)], source["observation.images.wrist"])  # PNG
    with DemoFile(out) as file:
        meta = file.meta
        assert sorted(file.views) == [("top", H), ("wrist", 32)] and not file.has_sim_states
    assert meta.env_id == "SparkGym/Metaworld-reach-v0" and meta.has_success and meta.episodes_tried == 2
    assert meta.env_kwargs == {"image_size": H}  # "top" is no camera of the named env
    assert meta.source.startswith("lerobot:") and "test-arm" in meta.expert


def test_cameras_and_size(dataset, tmp_path):
    out = import_lerobot(dataset, tmp_path / "small.hdf5", cameras=["observation.images.top"], size=24)
    assert read_meta(out).env_kwargs == {"image_size": 24, "camera": "top"}  # no env named: the camera is recorded
    first = load_demos(out)[0]
    assert list(first.pixels) == [("top", 24)] and first.pixels[("top", 24)].shape == (LENGTHS[0], 24, 24, 3)
    np.testing.assert_allclose(first.pixels[("top", 24)][:, 4:-4, 4:-4].mean(axis=(1, 2, 3)),
                               [level(0, f) for f in range(LENGTHS[0])], atol=4)  # fmt: skip
    none = load_demos(import_lerobot(dataset, tmp_path / "states.hdf5", cameras=[]))
    assert all(not e.pixels for e in none) and none[1].actions.shape == (LENGTHS[1] - 1, 2)
    # Both cameras at one size, no env named: the file names both, and they are read back together.
    both = import_lerobot(dataset, tmp_path / "both.hdf5", size=24)
    assert read_meta(both).env_kwargs == {"image_size": 24, "cameras": ["top", "wrist"]}
    with DemoFile(both) as file:
        frames = file.camera_frames(0)
    assert list(frames) == ["top", "wrist"] and all(f.shape == (LENGTHS[0], 24, 24, 3) for f in frames.values())
    np.testing.assert_array_equal(frames["top"], first.pixels[("top", 24)])


def test_minimal_dataset_without_rewards_and_with_images_stored_by_path(tmp_path):
    # pusht-style: one camera called observation.image, no next.* columns; images as files beside the dataset.
    root = tmp_path / "minimal"
    (root / "meta").mkdir(parents=True)
    (root / "images").mkdir()
    features = {key: FEATURES[key] for key in ("observation.state", "action", "timestamp", "frame_index",
                                                  "episode_index", "index", "task_index")}  # fmt: skip
    features["observation.image"] = {"dtype": "image", "shape": [32, 32, 3], "names": None}
    spec = info("v2.0", "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet", None)
    (root / "meta" / "info.json").write_text(json.dumps({**spec, "features": features}))
    (root / "meta" / "episodes.jsonl").write_text(json.dumps({"episode_index": 0, "length": 4}) + "\n")
    source = EPISODES[1]
    for f in range(4):
        Image.fromarray(source["observation.images.wrist"][f]).save(root / "images" / f"{f}.png")
    rows = {"observation.state": source["observation.state"][:4].tolist(), "action": source["action"][:4].tolist(),
            "observation.image": [{"bytes": None, "path": f"images/{f}.png"} for f in range(4)],
            "timestamp": [f / FPS for f in range(4)], "frame_index": list(range(4)), "episode_index": [0] * 4,
            "index": list(range(4)), "task_index": [0] * 4}  # fmt: skip
    (root / "data" / "chunk-000").mkdir(parents=True)
    pq.write_table(pa.table(rows), root / "data/chunk-000/episode_000000.parquet")
    (episode,) = load_demos(import_lerobot(root, tmp_path / "m.hdf5"))
    assert episode.length == 3 and episode.successes is None and episode.truncated and not episode.terminated
    np.testing.assert_array_equal(episode.rewards, np.zeros(3))
    np.testing.assert_array_equal(episode.pixels[("image", 32)], source["observation.images.wrist"][:4])
    assert not read_meta(tmp_path / "m.hdf5").has_success
    (root / "images" / "2.png").unlink()
    with pytest.raises(FileNotFoundError, match=r"the image images/2\.png of 'observation\.image' is missing"):
        import_lerobot(root, tmp_path / "m2.hdf5")


def test_bad_input(tmp_path):
    root = write_v21(tmp_path / "ds")
    with pytest.raises(ValueError, match="not a LeRobot dataset folder"):
        import_lerobot(tmp_path, tmp_path / "x.hdf5")
    with pytest.raises(ValueError, match=r"\['side'\] not in the dataset; it has \['observation.images.top'"):
        import_lerobot(root, tmp_path / "x.hdf5", cameras=["top", "side"])
    with pytest.raises(ValueError, match="size=0 must be a positive int"):
        import_lerobot(root, tmp_path / "x.hdf5", size=0)
    with pytest.raises(TypeError, match=r"pass a list of camera keys or names, e\.g\. \['top'\]"):
        import_lerobot(root, tmp_path / "x.hdf5", cameras="top")
    spec = json.loads((root / "meta/info.json").read_text())
    listed = {**spec, "features": {**spec["features"], "observation.velocity": {"dtype": "float32", "shape": [3]}}}
    (root / "meta/info.json").write_text(json.dumps(listed))
    with pytest.raises(ValueError, match=r"lists \['observation\.velocity'\] but the data of episode 0 has no"):
        import_lerobot(root, tmp_path / "x.hdf5")
    (root / "meta/info.json").write_text(json.dumps(spec))
    (root / "videos/chunk-000/observation.images.top/episode_000001.mp4").unlink()
    with pytest.raises(FileNotFoundError, match=r"episode_000001\.mp4 of 'observation\.images\.top' is missing"):
        import_lerobot(root, tmp_path / "x.hdf5")
    assert not (tmp_path / "x.hdf5").exists() and not list(tmp_path.glob(".x.hdf5*"))  # nothing half-written
    (root / "meta/info.json").write_text(json.dumps({**spec, "codebase_version": "v1.6"}))
    with pytest.raises(ValueError, match=r"LeRobot format 'v1\.6'; spark-gym reads v2\.0, v2\.1, v3\.0"):
        import_lerobot(root, tmp_path / "x.hdf5")


def test_cli_import(tmp_path):
    root = write_v21(tmp_path / "ds")
    cmd = [sys.executable, "-m", "spark_gym.cli", "demos", "import-lerobot", "--dataset", str(root)]
    done = subprocess.run([*cmd, "--out", str(tmp_path / "d.hdf5"), "--size", "16"], capture_output=True, text=True,
                          timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert len(load_demos(tmp_path / "d.hdf5")) == 2
    bad = subprocess.run([*cmd[:-1], str(tmp_path), "--out", str(tmp_path / "e.hdf5")], capture_output=True,
                         text=True, timeout=300)  # fmt: skip
    assert bad.returncode == 1 and "spark-gym demos: error:" in bad.stderr and "not a LeRobot dataset" in bad.stderr
    assert "Traceback" not in bad.stderr
