"""Pair datasets on real files: small videos written with PyAV, .npz arrays and arrays in memory."""

from __future__ import annotations

from pathlib import Path

import av
import numpy as np
import pytest
import torch
import torch.nn.functional as F

from spark_gym import video_decode
from spark_gym.trainer.data import (
    ArrayClips,
    ClipReadError,
    FrameArrays,
    PairDataset,
    PairSampling,
    VideoFolder,
    offset_range,
)

HEIGHT, WIDTH = 48, 64
CODEC = "libx264" if "libx264" in av.codecs_available else "mpeg4"
# Full-frame boxes and no flip, so each output frame still shows its frame code.
WHOLE_FRAME = {"crop_scale": (1.0, 1.0), "crop_ratio": (WIDTH / HEIGHT, WIDTH / HEIGHT), "flip": False}


def code_frame(i: int) -> np.ndarray:
    """Frame ``i``: grey top half (i % 16) * 16 + 8, bottom half (i // 16) * 16 + 8; survives lossy codecs."""
    img = np.empty((HEIGHT, WIDTH, 3), np.uint8)
    img[: HEIGHT // 2] = (i % 16) * 16 + 8
    img[HEIGHT // 2 :] = (i // 16) * 16 + 8
    return img


def frame_id(img: np.ndarray) -> int:
    """Inverse of ``code_frame``, from the interior of each half (away from the block edge)."""
    h = img.shape[0]
    low = round((float(img[2 : h // 2 - 3, 4:-4].mean()) - 8) / 16)
    high = round((float(img[h // 2 + 3 : -2, 4:-4].mean()) - 8) / 16)
    return high * 16 + low


def write_video(path: Path, frames: int, fps: int, codec: str = CODEC, b_frames: int = 0, **options: str) -> Path:
    with av.open(str(path), "w", options=options) as container:
        stream = container.add_stream(codec, rate=fps)
        stream.width, stream.height, stream.pix_fmt = WIDTH, HEIGHT, "yuv420p"
        stream.gop_size = 12  # keyframes every 12 frames: reads must seek and decode forward
        if b_frames:  # reordered, non-reference frames; AVI then starts at pts 1
            stream.codec_context.max_b_frames = b_frames
            stream.bit_rate = 4_000_000
        for i in range(frames):
            container.mux(stream.encode(av.VideoFrame.from_ndarray(code_frame(i), format="rgb24")))
        container.mux(stream.encode())
    return path


def decode_all(path: Path) -> list[np.ndarray]:
    with av.open(str(path)) as container:
        return [frame.to_ndarray(format="rgb24") for frame in container.decode(video=0)]


@pytest.fixture(scope="module")
def videos(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("videos")
    (root / "walk").mkdir()
    (root / "run").mkdir()
    write_video(root / "walk" / "a30.mp4", 150, 30)
    write_video(root / "walk" / "b15.mkv", 90, 15)
    write_video(root / "run" / "c30.avi", 120, 30, codec="mpeg4", b_frames=2)
    return root


def test_folder_lists_videos_sorted(videos: Path) -> None:
    (videos / "notes.txt").write_text("not a video")
    source = VideoFolder(videos)
    assert [Path(source.describe(i)).name for i in range(len(source))] == ["c30.avi", "a30.mp4", "b15.mkv"]
    assert [source.num_frames(i) for i in range(3)] == [120, 150, 90]  # the .mkv header has no count: demuxed
    assert [source.fps(i) for i in range(3)] == [30.0, 30.0, 15.0]


@pytest.mark.parametrize("name", ["walk/a30.mp4", "walk/b15.mkv", "run/c30.avi"])
def test_read_is_frame_accurate(videos: Path, name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    path = videos / name
    sequential = decode_all(path)
    source = VideoFolder(path)
    assert source.num_frames(0) == len(sequential)
    last = len(sequential) - 1
    requests = [[10, 50], [0], [last], [77 % last, 3, 3, last, 12], list(range(0, last, 7)), [last - 1, 1]]
    for frames in requests:
        got = source.read(0, frames)
        assert got.dtype == np.uint8 and got.shape == (len(frames), HEIGHT, WIDTH, 3)
        for image, wanted in zip(got, frames, strict=True):
            np.testing.assert_array_equal(image, sequential[wanted])
            assert frame_id(image) == wanted
    # A seek per gap, and skipping forced up to the wanted frames themselves: the read detects the missing frame
    # and decodes again without skipping, so the result is still exact.
    if name.endswith(".avi"):
        with av.open(str(path)) as container:
            container.streams.video[0].codec_context.skip_frame = "NONREF"
            assert len(list(container.decode(video=0))) < len(sequential) / 2  # the skip path is exercised
    source.seek_gap_frames = 10
    monkeypatch.setattr(video_decode, "_SKIP_MARGIN_FRAMES", -1000)
    frames = [5, 40, last - 30, last]
    for image, wanted in zip(source.read(0, frames), frames, strict=True):
        np.testing.assert_array_equal(image, sequential[wanted])


@pytest.mark.timeout(120)
def test_a_frame_farther_from_its_keyframe_than_the_seek_gap_is_read(videos: Path) -> None:
    # Keyframes every 11 frames, a gap of 5: after the seek to frame 11 the wanted frame 20 is 9 frames on. Seeking
    # again there would land on frame 11 forever; the reader decodes forward instead.
    path = videos / "walk" / "a30.mp4"
    sequential = decode_all(path)
    source = VideoFolder(path)
    source.seek_gap_frames = 5
    frames = [0, 20, 21, 75, 149]
    for image, wanted in zip(source.read(0, frames), frames, strict=True):
        np.testing.assert_array_equal(image, sequential[wanted])


def test_read_rejects_out_of_range(videos: Path) -> None:
    source = VideoFolder(videos / "walk" / "a30.mp4")
    with pytest.raises(IndexError, match=r"frame 150 is out of range .* 150 frames"):
        source.read(0, [3, 150])
    with pytest.raises(TypeError, match="integer frame indices"):
        source.read(0, [1.5])


@pytest.mark.parametrize(("name", "low", "high"), [("walk/a30.mp4", 4, 96), ("walk/b15.mkv", 2, 48)])
def test_pairs_are_the_frames_at_their_times(videos: Path, name: str, low: int, high: int) -> None:
    dataset = PairDataset(VideoFolder(videos / name), PairSampling(image_size=HEIGHT, **WHOLE_FRAME))
    offsets = []
    for epoch in range(6):
        dataset.set_epoch(epoch)
        item = dataset[0]
        assert item["frames"].shape == (4, 2, 3, HEIGHT, HEIGHT) and item["frames"].dtype == torch.float32
        codes = (item["frames"] * 255).round().to(torch.uint8).permute(0, 1, 3, 4, 2).numpy()
        for pair, times in zip(codes, item["times"].tolist(), strict=True):
            assert [frame_id(pair[0]), frame_id(pair[1])] == times
        assert torch.equal(item["offsets"], item["times"][:, 1] - item["times"][:, 0])
        offsets += item["offsets"].tolist()
    assert all(low <= k <= high for k in offsets)


@pytest.mark.parametrize(("fps", "frames", "low", "high"), [(30.0, 150, 4, 96), (15.0, 75, 2, 48)])
def test_offsets_cover_the_range(fps: float, frames: int, low: int, high: int) -> None:
    assert offset_range(fps, PairSampling()) == (low, high)
    clips = [np.zeros((frames, 4, 4, 3), np.uint8) for _ in range(3)]
    dataset = PairDataset(ArrayClips(clips, fps=fps), PairSampling(image_size=4))
    offsets, starts = [], []
    for epoch in range(100):
        dataset.set_epoch(epoch)
        for i in range(len(dataset)):
            item = dataset[i]
            offsets += item["offsets"].tolist()
            starts += item["times"][:, 0].tolist()
            assert int(item["times"].max()) < frames
    assert min(offsets) == low and max(offsets) == high  # 1200 draws: every bound is hit (p(miss) < 1e-5)
    assert min(starts) == 0
    counts = np.bincount(offsets)[low:]
    assert counts.min() > 0 and counts.max() < 4 * counts.mean()  # roughly uniform


def test_offset_range_converts_frame_rates() -> None:
    assert offset_range(60.0, PairSampling()) == (8, 192)
    assert offset_range(25.0, PairSampling()) == (3, 80)
    assert offset_range(1.0, PairSampling()) == (1, 3)
    with pytest.raises(ValueError, match="fps must be a positive"):
        offset_range(0.0, PairSampling())


def test_both_frames_share_crop_and_flip() -> None:
    rng = np.random.default_rng(0)
    base = rng.integers(0, 100, size=(60, 80, 3)).astype(np.uint8)
    clip = np.stack([base + i for i in range(150)]).astype(np.uint8)  # frame i = base + i, no overflow
    sampling = PairSampling(image_size=32, crop_scale=(0.2, 1.0))
    dataset = PairDataset(ArrayClips([clip]), sampling, seed=3)
    flips, sizes = set(), set()
    for epoch in range(8):
        dataset.set_epoch(epoch)
        item = dataset[0]
        for j in range(sampling.repeats):
            first, second = item["frames"][j]
            # Same crop and flip: the pair differs by exactly k everywhere (bilinear weights sum to 1), up to rounding.
            delta = (second - first) * 255 - float(item["offsets"][j])
            assert delta.abs().max() <= 1.01
            top, left, h, w = item["boxes"][j].tolist()
            assert top >= 0 and left >= 0 and top + h <= 60 and left + w <= 80
            crop = torch.from_numpy(clip[item["times"][j, 0], top : top + h, left : left + w]).permute(2, 0, 1)
            expected = F.interpolate(crop[None].float(), size=(32, 32), mode="bilinear", antialias=True)[0] / 255
            if item["flips"][j]:
                expected = expected.flip(-1)
            assert (first - expected).abs().max() <= 1.01 / 255
            flips.add(bool(item["flips"][j]))
            sizes.add((h, w))
    assert flips == {True, False} and len(sizes) > 10


def test_same_seed_same_items_other_epoch_other_items(videos: Path) -> None:
    def make(seed: int) -> PairDataset:
        return PairDataset(VideoFolder(videos), PairSampling(image_size=16, repeats=2), seed=seed)

    first, second = make(7), make(7)
    a, b = first[1], second[1]
    assert torch.equal(a["frames"], b["frames"]) and torch.equal(a["times"], b["times"])
    assert torch.equal(a["boxes"], b["boxes"]) and torch.equal(a["flips"], b["flips"])
    first.set_epoch(1)
    assert not torch.equal(first[1]["times"], a["times"])
    assert torch.equal(second.sample(1, 1)["times"], first[1]["times"])
    first.set_epoch(0)
    assert torch.equal(first[1]["frames"], a["frames"])
    assert not torch.equal(make(8)[1]["times"], a["times"])


def test_dataloader_workers_give_the_same_items(videos: Path) -> None:
    dataset = PairDataset(VideoFolder(videos), PairSampling(image_size=16, repeats=2), seed=5)
    dataset.set_epoch(2)
    # PyAV's shared RGB converter, used here before the fork, hangs in forked workers; the dataset must not use it.
    decode_all(videos / "walk" / "a30.mp4")

    def batches(workers: int) -> list[dict]:
        loader = torch.utils.data.DataLoader(dataset, batch_size=2, num_workers=workers, timeout=60 if workers else 0)
        return list(loader)

    serial, parallel = batches(0), batches(2)
    assert len(serial) == len(parallel) == 2
    for x, y in zip(serial, parallel, strict=True):
        assert x.keys() == y.keys()
        for key in x:
            assert torch.equal(x[key], y[key]), key


def test_corrupt_videos_are_skipped_and_counted(videos: Path, tmp_path: Path) -> None:
    good = write_video(tmp_path / "b_good.mp4", 60, 30)
    (tmp_path / "a_random.mp4").write_bytes(np.random.default_rng(0).bytes(4000))
    data = good.read_bytes()
    (tmp_path / "c_truncated.mp4").write_bytes(data[: len(data) // 2])  # its index (moov) is at the end: lost
    # A header that promises 150 frames over data that stops half-way.
    data = write_video(tmp_path / "faststart.mp4", 150, 30, movflags="+faststart").read_bytes()
    (tmp_path / "faststart.mp4").write_bytes(data[: len(data) // 2])
    with pytest.raises(ClipReadError, match=r"ends at frame .* truncated"):
        VideoFolder(tmp_path / "faststart.mp4").read(0, [140])
    (tmp_path / "faststart.mp4").unlink()

    dataset = PairDataset(VideoFolder(tmp_path), PairSampling(image_size=8))
    items = [dataset[i] for i in range(len(dataset))]
    assert [item["clip"] for item in items] == [1, 1, 1]  # clips 0 and 2 fall back to the next usable one
    assert set(dataset.skipped) == {str(tmp_path / "a_random.mp4"), str(tmp_path / "c_truncated.mp4")}
    assert all("cannot open" in why for why in dataset.skipped.values())
    with pytest.raises(ValueError, match=r"2 of 3 clips unusable.*a_random\.mp4"):
        dataset.check()
    lenient = PairDataset(VideoFolder(tmp_path), PairSampling(image_size=8), max_bad_fraction=0.7)
    assert len(lenient.check()) == 2

    good.unlink()
    broken = PairDataset(VideoFolder(tmp_path), PairSampling(image_size=8))
    with pytest.raises(ValueError, match=r"all 2 clips unusable: cannot open .*a_random\.mp4: InvalidDataError"):
        broken.check()
    with pytest.raises(ValueError, match="all 2 clips unusable"):
        broken[0]


def test_short_clips_are_skipped(tmp_path: Path) -> None:
    source = ArrayClips([np.zeros((4, 8, 8, 3), np.uint8), np.zeros((10, 8, 8, 3), np.uint8)])
    dataset = PairDataset(source, PairSampling(image_size=8))
    assert dataset[0]["clip"] == 1
    assert "too short: 4 frames at 30 fps" in dataset.skipped["ArrayClips[0]"]
    assert dataset.check() == {"ArrayClips[0]": dataset.skipped["ArrayClips[0]"]}
    with pytest.raises(ValueError, match=r"the only clip is unusable: .*too short: 4 frames.*min_offset"):
        PairDataset(ArrayClips([np.zeros((4, 8, 8, 3), np.uint8)]), PairSampling())
    short = write_video(tmp_path / "short.mp4", 6, 15)  # 15 fps: the minimum offset is 2 frames, 6 frames would do
    assert len(PairDataset(VideoFolder(short), PairSampling())) == 1
    with pytest.raises(ValueError, match=r"only clip is unusable: .*short\.mp4: too short: 6 frames at 15 fps"):
        PairDataset(VideoFolder(short), PairSampling(min_offset=12))


def test_list_file(tmp_path: Path) -> None:
    clips = tmp_path / "clips"
    clips.mkdir()
    first, second = write_video(clips / "x.mp4", 40, 30), write_video(clips / "y.mp4", 20, 30)
    (tmp_path / "lists").mkdir()
    listing = tmp_path / "lists" / "train.txt"
    listing.write_text(f"# train split\n../clips/x.mp4\n\n  {second}  \n")
    source = VideoFolder(listing)
    assert len(source) == 2 and Path(source.describe(0)).resolve() == first and Path(source.describe(1)) == second
    assert source.num_frames(0) == 40 and frame_id(source.read(0, [33])[0]) == 33
    listing.write_text(f"{first}\nmissing/one.mp4\n")
    with pytest.raises(ValueError, match=r"names 1 missing file\(s\): .*missing/one\.mp4"):
        VideoFolder(listing)
    listing.write_text("# nothing\n\n")
    with pytest.raises(ValueError, match="names no files"):
        VideoFolder(listing)


def test_frame_arrays(tmp_path: Path) -> None:
    clips = [np.stack([code_frame(i) for i in range(n)]) for n in (40, 30)]
    np.savez(tmp_path / "a.npz", frames=clips[0])
    np.savez_compressed(tmp_path / "b.npz", frames=clips[1], fps=np.float32(15))
    (tmp_path / ".a.npz.host.123.0badf00d.tmp.npz").write_bytes(b"PK\x03\x04 half")  # a killed writer's staging
    source = FrameArrays(tmp_path, fps=10.0)
    assert len(source) == 2 and [source.num_frames(i) for i in range(2)] == [40, 30]  # the hidden file is no clip
    assert [source.fps(i) for i in range(2)] == [10.0, 15.0]
    np.testing.assert_array_equal(source.read(1, [29, 0, 0]), clips[1][[29, 0, 0]])
    np.savez(tmp_path / "other.npz", obs=clips[0])
    assert FrameArrays([tmp_path / "other.npz"], key="obs").num_frames(0) == 40
    dataset = PairDataset(FrameArrays(tmp_path / "a.npz", fps=30.0), PairSampling(image_size=HEIGHT, **WHOLE_FRAME))
    codes = (dataset[0]["frames"][0, 1] * 255).round().to(torch.uint8).permute(1, 2, 0).numpy()
    assert frame_id(codes) == int(dataset[0]["times"][0, 1])

    (tmp_path / "c.npz").write_bytes(b"not a zip")  # unreadable: skipped later, not an error now
    source = FrameArrays(sorted(tmp_path.glob("[abc].npz")))
    with pytest.raises(ClipReadError, match="cannot open"):
        source.num_frames(2)
    assert len(PairDataset(source, PairSampling(image_size=8)).check()) == 1


@pytest.mark.parametrize(
    ("array", "error", "match"),
    [
        (np.zeros((5, 8, 8, 3), np.float32), TypeError, "dtype float32; frames must be uint8"),
        (np.zeros((5, 3, 8, 8), np.uint8), ValueError, "channels-first"),
        (np.zeros((8, 8, 3), np.uint8), ValueError, r"shape \(8, 8, 3\)"),
    ],
)
def test_bad_arrays(tmp_path: Path, array: np.ndarray, error: type, match: str) -> None:
    with pytest.raises(error, match=match):
        ArrayClips([array])
    np.savez(tmp_path / "bad.npz", frames=array)
    with pytest.raises(error, match=match):
        FrameArrays(tmp_path / "bad.npz")


def test_array_clips() -> None:
    clips = [np.stack([code_frame(i) for i in range(n)]) for n in (20, 12)]
    source = ArrayClips(clips, fps=[30.0, 10.0])
    assert len(source) == 2 and source.fps(1) == 10.0 and source.num_frames(1) == 12
    np.testing.assert_array_equal(source.read(0, [19, 2]), clips[0][[19, 2]])
    with pytest.raises(TypeError, match=r"got one array .*use \[clips\]"):
        ArrayClips(clips[0])
    with pytest.raises(TypeError, match=r"tensor\.numpy\(\)"):
        ArrayClips([torch.zeros(5, 8, 8, 3, dtype=torch.uint8)])
    with pytest.raises(ValueError, match="fps has 1 entries for 2 clips"):
        ArrayClips(clips, fps=[30.0])
    with pytest.raises(ValueError, match="clips is empty"):
        ArrayClips([])
    with pytest.raises(ValueError, match=r"fps\[1\] must be a positive"):
        ArrayClips(clips, fps=[30.0, -1.0])


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"min_offset": 0}, "min_offset must be an integer >= 1"),
        ({"min_offset": 10, "max_offset": 5}, r"max_offset \(5\) is below min_offset \(10\)"),
        ({"repeats": 0}, "repeats must be an integer >= 1"),
        ({"image_size": 0}, "image_size must be an integer >= 1"),
        ({"crop_scale": (0.0, 1.0)}, "crop_scale must satisfy 0 < low <= high <= 1"),
        ({"crop_scale": (0.5, 1.5)}, "crop_scale must satisfy"),
        ({"crop_ratio": (2.0, 1.0)}, "crop_ratio must satisfy"),
        ({"reference_fps": 0}, "reference_fps must be a positive"),
    ],
)
def test_bad_sampling(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        PairSampling(**kwargs)


def test_bad_sources(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"root_or_list '.*nowhere' does not exist; pass a folder of videos"):
        VideoFolder(tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "readme.txt").write_text("x")
    with pytest.raises(ValueError, match=r"folder '.*empty' holds no video files \(looked for .mp4"):
        VideoFolder(tmp_path / "empty")
    with pytest.raises(ValueError, match=r"holds no \.npz files"):
        FrameArrays(tmp_path / "empty")
    with pytest.raises(ValueError, match=r"paths entry .* does not exist"):
        FrameArrays([tmp_path / "missing.npz"])
    np.savez(tmp_path / "x.npz", obs=np.zeros((5, 8, 8, 3), np.uint8))
    with pytest.raises(ValueError, match=r"has no array 'frames' \(it holds \['obs'\]\); pass key="):
        FrameArrays(tmp_path / "x.npz")

    class Empty:
        def __len__(self) -> int:
            return 0

        num_frames = fps = read = describe = None

    with pytest.raises(ValueError, match="holds no clips"):
        PairDataset(Empty(), PairSampling())
    with pytest.raises(TypeError, match="source must be a ClipSource"):
        PairDataset([np.zeros((9, 8, 8, 3), np.uint8)], PairSampling())
    with pytest.raises(TypeError, match="sampling must be a PairSampling"):
        PairDataset(ArrayClips([np.zeros((9, 8, 8, 3), np.uint8)]), {"repeats": 2})
    with pytest.raises(ValueError, match="seed must be a non-negative integer"):
        PairDataset(ArrayClips([np.zeros((9, 8, 8, 3), np.uint8)]), seed=-1)


def test_train_reads_a_kinetics_folder(tmp_path: Path) -> None:
    """Kinetics-400's layout (split/class/youtubeid_start_end.mp4), written with PyAV, through ``train``."""
    from spark_gym.encoders import load_encoder
    from spark_gym.trainer import SparkConfig, SparkLossConfig, train

    root = tmp_path / "kinetics400" / "train"
    for label, clip_id in [("abseiling", "0347ZoDXyP0_000095_000105"), ("zumba", "-3bPcrRRSsE_000010_000020")]:
        (root / label).mkdir(parents=True)
        write_video(root / label / f"{clip_id}.mp4", 110, 30)
        write_video(root / label / f"{clip_id[::-1]}.mp4", 100, 30)
    cfg = SparkConfig(
        encoder="vit-micro-random",
        data=[str(root)],
        out_dir=str(tmp_path / "run"),
        batch_size=8,
        steps=2,
        warmup_steps=1,
        progress=False,
        tensorboard=False,
        sampling=PairSampling(image_size=32, repeats=2),
        loss=SparkLossConfig(visible_ratio=0.25, decoder_width=64, decoder_depth=1, decoder_heads=4),
    )
    result = train(cfg)
    assert len(result.history) == 1 and np.isfinite(result.history[0]["loss"])
    assert load_encoder(result.encoder_dir).provenance["data"] == [str(root)]


@pytest.mark.parametrize("compressed", [False, True])
def test_a_damaged_frame_array_is_named_never_read(tmp_path: Path, compressed: bool) -> None:
    frames = np.stack([code_frame(i) for i in range(6)])
    (np.savez_compressed if compressed else np.savez)(tmp_path / "clip.npz", frames=frames)
    good = (tmp_path / "clip.npz").read_bytes()
    flipped = bytearray(good)
    flipped[len(good) // 2] ^= 0xFF  # inside the frames' data: the zip's CRC-32 catches it
    (tmp_path / "clip.npz").write_bytes(bytes(flipped))
    source = FrameArrays(tmp_path / "clip.npz")
    with pytest.raises(ClipReadError, match=r"cannot (read|open) .*clip\.npz"):  # compressed: the header too
        source.read(0, [0, 5])
    (tmp_path / "clip.npz").write_bytes(good[: len(good) // 2])  # truncated: its header is unreadable
    with pytest.raises(ClipReadError, match=r"cannot open .*clip\.npz"):
        FrameArrays(tmp_path / "clip.npz").num_frames(0)
