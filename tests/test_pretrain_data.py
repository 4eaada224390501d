"""evalkit.pretrain.data: frame-pair sources, the gap sampler, the shared crop and flip, determinism.

Everything runs on tiny data written by the tests: 32x32 H.264 videos written with PyAV (frame
``t`` a flat colour R = 8t, G = 255 - 8t, B = 64, which survives compression within a few
levels), PNG frame folders, and in-memory arrays.
"""

from __future__ import annotations

import logging
import pickle

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader, DistributedSampler

av = pytest.importorskip("av")

from evalkit.errors import EvalkitError  # noqa: E402
from evalkit.pretrain import data, video  # noqa: E402
from evalkit.pretrain.data import (  # noqa: E402
    ArraySource, FrameFolder, FramePairs, PairAugment, PairSampler, VideoFolder, natural_key, parse_source)

STEP = 8  # colour step between consecutive frames: codec error stays under STEP / 2
TOL = 3.5


def frame_colour(t: int) -> np.ndarray:
    return np.array([STEP * t, 255 - STEP * t, 64], dtype=np.float64)


def write_video(path, n: int, fps: int = 30, size: int = 32, gop: int = 6) -> None:
    """An H.264 video (mp4 or mkv by the suffix) whose frame t is the flat colour ``frame_colour(t)``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(path), "w") as container:
        stream = container.add_stream("libx264", rate=fps)
        stream.width = stream.height = size
        stream.pix_fmt = "yuv420p"
        stream.codec_context.gop_size = gop  # several key frames: reads really seek
        for t in range(n):
            img = np.empty((size, size, 3), np.uint8)
            img[:] = frame_colour(t).astype(np.uint8)
            for packet in stream.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)


def assert_frame(img: np.ndarray, t: int) -> None:
    err = np.abs(img.reshape(-1, 3).mean(0) - frame_colour(t)).max()
    assert err < TOL, f"expected frame {t}, colour {img.reshape(-1, 3).mean(0)}"


def clip_by_name(source, suffix: str) -> int:
    return next(i for i in range(len(source)) if source.clip_name(i).endswith(suffix))


@pytest.fixture
def video_root(tmp_path):
    """Kinetics-like ``<class>/<id>.mp4``: 3 good videos (one mkv without a frame count), 3 bad files."""
    root = tmp_path / "videos"
    write_video(root / "walking" / "a.mp4", 30, fps=30)
    write_video(root / "walking" / "one.mp4", 1, fps=30)  # a single frame: no pair
    write_video(root / "running" / "b.mp4", 20, fps=15)
    write_video(root / "running" / "c.mkv", 12, fps=25)  # matroska gives no frame count: decoded once
    (root / "running" / "corrupt.mp4").write_bytes(np.random.default_rng(0).bytes(3000))
    (root / "running" / "empty.mp4").write_bytes(b"")
    (root / "running" / "notes.txt").write_text("not a video")
    with av.open(str(root / "running" / "sound.mp4"), "w") as container:  # audio only: no video stream
        stream = container.add_stream("aac", rate=8000)
        for k in range(3):
            frame = av.AudioFrame.from_ndarray(np.zeros((1, 1024), np.float32), format="fltp", layout="mono")
            frame.sample_rate, frame.pts = 8000, 1024 * k
            for packet in stream.encode(frame):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    return root


def test_video_folder_index_frames_and_skipped(video_root, caplog):
    with caplog.at_level(logging.WARNING, logger="evalkit.pretrain"):
        src = VideoFolder(video_root)
    assert len(src) == 3 and src.skipped_count == 4
    reasons = {p.rsplit("/", 1)[-1]: r for p, r in src.skipped.items()}
    assert sorted(reasons) == ["corrupt.mp4", "empty.mp4", "one.mp4", "sound.mp4"]
    assert "InvalidData" in reasons["corrupt.mp4"] and "InvalidData" in reasons["empty.mp4"]
    assert reasons["one.mp4"] == "fewer than 2 frames (1)" and reasons["sound.mp4"] == "no video stream"
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "skipped 4 unreadable videos" in warnings[0] and "\n" not in warnings[0]
    assert src.describe() == "video folder: 3 clips, 4 skipped"

    a, b, c = (clip_by_name(src, s) for s in ("a.mp4", "b.mp4", "c.mkv"))
    assert (src.clip_length(a), src.fps(a)) == (30, 30.0)
    assert (src.clip_length(b), src.fps(b)) == (20, 15.0)
    assert (src.clip_length(c), src.fps(c)) == (12, 25.0)
    for t in range(30):  # every frame on its own: seeks to the key frame before t
        got = src.frames(a, [t])
        assert got.shape == (1, 32, 32, 3) and got.dtype == np.uint8
        assert_frame(got[0], t)
    got = src.frames(a, [21, 3, 21, 29])  # any order, repeats allowed
    for img, t in zip(got, [21, 3, 21, 29]):
        assert_frame(img, t)
    for t in (0, 7, 11):
        assert_frame(src.frames(c, [t])[0], t)
    with pytest.raises(IndexError):
        src.frames(b, [20])
    src._lengths[b] = 40  # a file shorter than its index says (truncated): a read error, not a silent repeat
    with pytest.raises(data.ClipReadError, match="ends at frame 19"):
        src.frames(b, [35])


def test_video_index_cache(video_root, tmp_path, monkeypatch):
    cache = tmp_path / "cache" / "index.json"
    first = VideoFolder(video_root, index_cache=cache, index_workers=2)
    assert cache.exists()

    def no_probe(path):
        raise AssertionError(f"probed {path} although the cache holds it")

    monkeypatch.setattr(video, "_probe_video", no_probe)
    again = VideoFolder(video_root, index_cache=cache)
    assert [again.clip_name(i) for i in range(len(again))] == [first.clip_name(i) for i in range(len(first))]
    assert [again.clip_length(i) for i in range(len(again))] == [first.clip_length(i) for i in range(len(first))]
    assert again.skipped == first.skipped
    monkeypatch.undo()
    write_video(video_root / "walking" / "a.mp4", 24)  # a changed file is probed again
    changed = VideoFolder(video_root, index_cache=cache)
    assert changed.clip_length(clip_by_name(changed, "a.mp4")) == 24


def test_video_failing_after_indexing_is_counted_and_replaced(tmp_path, caplog):
    root = tmp_path / "v"
    for k in range(3):
        write_video(root / f"v{k}.mp4", 16)
    src, src2 = VideoFolder(root), VideoFolder(root)
    ds = FramePairs(src, input_size=16, repeats=2, seed=1)
    (root / "v1.mp4").write_bytes(b"\0" * 500)  # broken after indexing
    with caplog.at_level(logging.WARNING, logger="evalkit.pretrain"):
        item = ds[1]
    assert item["reference"].shape == (2, 3, 16, 16)
    assert src.skipped_count == 1 and str(root / "v1.mp4") in src.skipped
    assert any("failed while decoding" in r.getMessage() for r in caplog.records)
    expected = [ds[i] for i in range(3)]

    # A fresh source: the failure is met inside DataLoader workers and still counted here.
    assert src2.skipped_count == 0
    ds2 = FramePairs(src2, input_size=16, repeats=2, seed=1)
    batches = list(DataLoader(ds2, batch_size=1, num_workers=2, timeout=60))
    assert src2.skipped_count == 1 and ds2.skipped_count == 1
    for batch, item in zip(batches, expected):  # the replacement clip is the same in every process
        assert torch.equal(batch["reference"][0], item["reference"])
        assert torch.equal(batch["target"][0], item["target"])


def test_frame_folder_natural_order_and_unreadable_image(tmp_path, caplog):
    from PIL import Image

    root = tmp_path / "frames"
    for t in range(1, 13):  # frame_1 .. frame_12: lexical order would put frame_10 second
        img = np.full((8, 10, 3), 10 * t, np.uint8)
        (root / "clip_a").mkdir(parents=True, exist_ok=True)
        Image.fromarray(img).save(root / "clip_a" / f"frame_{t}.png")
    (root / "clip_a" / "frame_13.png").write_bytes(b"")  # unreadable
    (root / "clip_a" / "frame_14.jpg").write_bytes(b"not a jpeg at all")  # unreadable
    (root / "clip_b").mkdir()
    Image.fromarray(np.zeros((8, 10, 3), np.uint8)).save(root / "clip_b" / "0.png")  # one frame: no pair
    for t in range(3):
        (root / "deeper" / "clip_c").mkdir(parents=True, exist_ok=True)
        Image.fromarray(np.full((8, 10, 3), t, np.uint8)).save(root / "deeper" / "clip_c" / f"{t}.jpg")
    with caplog.at_level(logging.WARNING, logger="evalkit.pretrain"):
        src = FrameFolder(root, fps=24)
    assert len(src) == 2 and src.skipped_count == 3
    assert sorted(p.rsplit("/", 1)[-1] for p in src.skipped) == ["clip_b", "frame_13.png", "frame_14.jpg"]
    assert len([r for r in caplog.records if r.levelno == logging.WARNING]) == 1
    a = clip_by_name(src, "clip_a")
    assert src.clip_length(a) == 12 and src.fps(a) == 24.0
    assert [p.rsplit("/", 1)[-1] for p in src.frame_paths(a)][:3] == ["frame_1.png", "frame_2.png", "frame_3.png"]
    got = src.frames(a, [0, 1, 9, 11])
    assert got.shape == (4, 8, 10, 3) and got.dtype == np.uint8
    assert got[:, 0, 0, 0].tolist() == [10, 20, 100, 120]
    assert sorted(["frame_10", "frame_2", "frame_1"], key=natural_key) == ["frame_1", "frame_2", "frame_10"]


def test_pair_sampler_gap_in_range_and_scaled_by_fps():
    rng = np.random.default_rng(0)
    sampler = PairSampler(4, 96)

    def gaps(length, fps, n=3000, s=sampler):
        pairs = np.array([s.sample(length, fps, rng) for _ in range(n)])
        assert (pairs[:, 0] >= 0).all() and (pairs[:, 1] < length).all()
        return pairs[:, 1] - pairs[:, 0]

    g30 = gaps(300, 30)
    assert g30.min() == 4 and g30.max() == 96
    g15 = gaps(300, 15)
    assert g15.min() == 2 and g15.max() == 48
    assert abs(g15.mean() * 2 - g30.mean()) < 3  # halved
    g60 = gaps(300, 60)
    assert g60.min() == 8 and g60.max() == 192
    assert set(gaps(10, 30).tolist()) == set(range(4, 10))  # clipped to the clip
    assert set(gaps(3, 30, n=50).tolist()) == {2}  # shorter than gap_min + 1: the largest gap that fits
    assert set(gaps(2, 30, n=20).tolist()) == {1}
    g1 = gaps(300, 30, s=PairSampler(1, 96))  # ToBo's released randint(1, 96)
    assert g1.min() == 1 and g1.max() == 96
    refs = np.array([sampler.sample(100, 30, rng)[0] for _ in range(3000)])
    assert refs.min() == 0 and refs.max() >= 90  # uniform over the positions that leave room
    with pytest.raises(ValueError):
        PairSampler(5, 4)


def test_crop_and_flip_shared_by_both_frames():
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (40, 56, 3), dtype=np.uint8)
    img[..., 0] = np.linspace(0, 255, 56).astype(np.uint8)[None, :]  # left dark, right bright in red
    src = ArraySource([np.repeat(img[None], 20, axis=0)], fps=30)  # constant in time: target == reference
    flips = []
    for seed in range(12):
        item = FramePairs(src, input_size=24, repeats=2, seed=seed)[0]
        assert item["reference"].shape == (2, 3, 24, 24) and item["reference"].dtype == torch.float32
        assert torch.equal(item["reference"], item["target"])
        red = item["reference"][:, 0]
        flips += (red[:, :, :12].mean((1, 2)) > red[:, :, 12:].mean((1, 2))).tolist()
    assert 0 < sum(flips) < len(flips)  # flipped both ways over seeds

    aug = PairAugment(input_size=16, scale=(0.5, 1.0))
    for _ in range(200):
        box = aug.params(40, 56, rng)
        assert 0 <= box.top and box.top + box.height <= 40 and 0 <= box.left and box.left + box.width <= 56
        assert 0.45 <= box.height * box.width / (40 * 56) <= 1.0
        assert 3 / 4 - 0.1 <= box.width / box.height <= 4 / 3 + 0.1
    exact = PairAugment(input_size=40, scale=(1.0, 1.0), ratio=(1.0, 1.0), flip_p=0.0)
    square = img[:, :40]
    out = exact(square[None], rng)[0]  # the whole frame, no resize, no flip: just normalised
    mean = torch.tensor([0.485, 0.456, 0.406]).view(3, 1, 1)
    std = torch.tensor([0.229, 0.224, 0.225]).view(3, 1, 1)
    assert torch.allclose(out, (torch.from_numpy(square).permute(2, 0, 1) / 255.0 - mean) / std, atol=1e-5)
    flat = PairAugment(input_size=16, interpolation="bilinear")(np.full((2, 30, 30, 3), 200, np.uint8), rng)
    assert torch.allclose(flat[:, 0], torch.full((2, 16, 16), (200 / 255 - 0.485) / 0.229), atol=1e-4)


def test_items_deterministic_across_epochs_workers_and_pickling(tmp_path):
    root = tmp_path / "v"
    for k in range(4):
        write_video(root / f"class{k % 2}" / f"v{k}.mp4", 24, fps=30 if k % 2 else 15)
    src = VideoFolder(root)
    ds = FramePairs(src, input_size=16, repeats=2, gap_min=1, gap_max=8, seed=3)
    again = FramePairs(src, input_size=16, repeats=2, gap_min=1, gap_max=8, seed=3)
    a, b = ds[2], again[2]
    assert torch.equal(a["reference"], b["reference"]) and torch.equal(a["target"], b["target"])
    assert not torch.equal(a["reference"][0], a["reference"][1])  # repeats: other times, other crops
    ds_copy = pickle.loads(pickle.dumps(ds))
    assert torch.equal(ds_copy[2]["target"], a["target"])
    other_seed = FramePairs(src, input_size=16, repeats=2, gap_min=1, gap_max=8, seed=4)
    assert not torch.equal(other_seed[2]["reference"], a["reference"])
    ds.set_epoch(1)
    assert ds.epoch == 1 and not torch.equal(ds[2]["reference"], a["reference"])
    ds.set_epoch(0)

    def run(loader):
        return [(x["reference"], x["target"]) for x in loader]

    serial = run(DataLoader(ds, batch_size=2, num_workers=0))
    parallel = run(DataLoader(ds, batch_size=2, num_workers=2, timeout=60))
    assert len(serial) == 2 and serial[0][0].shape == (2, 2, 3, 16, 16)
    for (r0, t0), (r1, t1) in zip(serial, parallel):
        assert torch.equal(r0, r1) and torch.equal(t0, t1)
    # set_epoch reaches persistent workers (the epoch is in shared memory)
    persistent = DataLoader(ds, batch_size=2, num_workers=2, persistent_workers=True, timeout=60)
    run(persistent)
    ds.set_epoch(1)
    epoch1 = run(persistent)
    serial1 = run(DataLoader(ds, batch_size=2, num_workers=0))
    for (r0, t0), (r1, t1) in zip(serial1, epoch1):
        assert torch.equal(r0, r1) and torch.equal(t0, t1)
    assert not torch.equal(serial1[0][0], serial[0][0])


def test_distributed_sampler_and_epoch_length():
    clips = [np.random.default_rng(k).integers(0, 256, (12, 20, 20, 3), dtype=np.uint8) for k in range(3)]
    ds = FramePairs(ArraySource(clips), input_size=8, repeats=1, seed=0, epoch_length=7)
    assert len(ds) == 7
    shards = []
    for rank in range(2):
        sampler = DistributedSampler(ds, num_replicas=2, rank=rank, shuffle=True, seed=0)
        sampler.set_epoch(0)
        idx = list(sampler)
        shards.append(set(idx))
        loader = DataLoader(ds, batch_size=1, sampler=sampler)
        for i, batch in zip(idx, loader):
            assert torch.equal(batch["reference"][0], ds[i]["reference"])
    assert shards[0] | shards[1] == set(range(7))
    # items walk through seeded permutations of the clips, continuing across epochs
    visits = [ds.clip_index(i, epoch) for epoch in range(3) for i in range(7)]
    assert [visits[k:k + 3].count(c) for k in range(0, 21, 3) for c in range(3)] == [1] * 21
    whole = FramePairs(ArraySource(clips), input_size=8, repeats=1)
    assert len(whole) == 3 and [whole.clip_index(i) for i in range(3)] == [0, 1, 2]


def test_array_source_checks():
    good = np.zeros((5, 8, 8, 3), np.uint8)
    src = ArraySource([good, good[:1], good], fps=[30, 30, 10])
    assert len(src) == 2 and src.skipped == {"clip 1": "fewer than 2 frames (1)"} and src.skipped_count == 1
    assert src.fps(1) == 10.0 and src.clip_name(1) == "clip 2"
    with pytest.raises(ValueError, match="uint8"):
        ArraySource([good.astype(np.float32)])
    with pytest.raises(EvalkitError):
        ArraySource([good[:1]])


def test_parse_source_detects_and_refuses(tmp_path, video_root):
    from PIL import Image

    assert isinstance(parse_source(str(video_root)), VideoFolder)
    frames = tmp_path / "frames"
    (frames / "clip").mkdir(parents=True)
    for t in range(3):
        Image.fromarray(np.zeros((4, 4, 3), np.uint8)).save(frames / "clip" / f"{t}.png")
    got = parse_source(str(frames), fps=10)
    assert isinstance(got, FrameFolder) and got.fps(0) == 10.0

    missing = tmp_path / "nowhere"
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "readme.txt").write_text("no data")
    broken = tmp_path / "broken"
    (broken / "cls").mkdir(parents=True)
    (broken / "cls" / "x.mp4").write_bytes(b"garbage" * 50)
    (broken / "cls" / "y.webm").write_bytes(b"")
    for folder, words in ((missing, "does not exist"), (empty, "neither videos"), (broken, "unreadable")):
        with pytest.raises(EvalkitError) as info:
            parse_source(str(folder))
        msg = str(info.value)
        assert str(folder) in msg and words in msg and "\n" not in msg, msg
