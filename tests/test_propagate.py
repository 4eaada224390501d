"""Video label propagation: the k-NN rule, the metrics on hand-made cases, and oracle videos.

- The propagation equals a direct, per-patch transcription of DINO's rule (exp(cos / T) over the
  window, the top-k over every context frame, normalised), whatever the chunking.
- J, F, mIoU and PCK on masks and keypoints whose values are worked out by hand.
- A synthetic video whose objects move by known shifts, with an oracle feature (one-hot codes that
  move with the objects): J = F = 100 on DAVIS, PCK = 100 on JHMDB; random features score lower.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from PIL import Image

from evalkit.propagate import metrics
from evalkit.propagate.datasets import JhmdbDataset, Video, make_dataset
from evalkit.propagate.keypoints import heat_maps, keypoints_from_maps
from evalkit.propagate.knn import context_frames, propagate, to_label_map, window_mask
from evalkit.propagate.settings import GRID, KnnSettings, grid_settings, preset
from evalkit.errors import ValueRangeError


# ---- the propagation rule ---------------------------------------------------------------------------


def naive_propagation(feats: torch.Tensor, first: torch.Tensor, grid, s: KnnSettings) -> torch.Tensor:
    """DINO's label_propagation written out per target patch (float64)."""
    f = torch.nn.functional.normalize(feats.double(), dim=-1)
    t_len, n, _ = f.shape
    h, w = grid
    out = [first.double()]
    for t in range(1, t_len):
        ctx = [0] + list(range(max(1, t - s.queue), t))
        pred = torch.zeros_like(first, dtype=torch.float64)
        for i in range(n):
            yi, xi = divmod(i, w)
            cand = []
            for c in ctx:
                for j in range(n):
                    yj, xj = divmod(j, w)
                    if s.radius and (abs(yi - yj) > s.radius or abs(xi - xj) > s.radius):
                        continue
                    cand.append((float(torch.exp(f[t, i] @ f[c, j] / s.temperature)), c, j))
            cand.sort(key=lambda v: -v[0])
            top = cand[: s.topk]
            total = sum(v for v, _, _ in top)
            for v, c, j in top:
                pred[:, i] += v / total * out[c][:, j]
        out.append(pred)
    return torch.stack(out)


@pytest.mark.parametrize("s", [KnnSettings(2, 1, 3, 0.1), KnnSettings(1, 0, 5, 0.7), KnnSettings(5, 2, 1, 0.5)])
def test_propagation_matches_the_rule_written_out(s):
    g = torch.Generator().manual_seed(0)
    grid = (3, 4)
    feats = torch.randn(5, 12, 6, generator=g)
    first = torch.softmax(torch.randn(3, 12, generator=g), 0)
    want = naive_propagation(feats, first, grid, s)
    got = propagate(feats, first, grid, s)
    assert torch.allclose(got.double(), want, atol=1e-5)
    tiny = propagate(feats, first, grid, s, budget_mib=1e-6)  # one target row per block
    assert torch.allclose(tiny, got, atol=1e-6)


def test_context_and_window():
    assert context_frames(1, 7) == [0]
    assert context_frames(3, 7) == [0, 1, 2]
    assert context_frames(10, 3) == [0, 7, 8, 9]
    m = window_mask((3, 5), 1)
    assert m.shape == (15, 15) and m[0].sum() == 4 and m[7].sum() == 9  # a corner, the centre
    assert window_mask((3, 5), 0) is None


def test_settings_presets_and_grid():
    assert preset("dino", "davis") == KnnSettings(7, 12, 5, 0.1)
    assert preset("rsp", "davis") == KnnSettings(30, 30, 7, 0.1)
    assert preset("cropmae", "vip") == KnnSettings(20, 20, 10, 0.7)
    assert len(grid_settings()) == np.prod([len(v) for v in GRID.values()]) == 54
    assert len(grid_settings({"queue": [1], "topk": [1, 2]})) == 1 * 3 * 2 * 2
    with pytest.raises(ValueRangeError, match="temperature must be a number > 0"):
        KnnSettings(temperature=0).check()
    assert KnnSettings(20, 12, 5, 0.7).tag() == "m20-r12-k5-t0.7"


# ---- metrics on hand-made cases ---------------------------------------------------------------------


def rect(shape, y0, x0, h, w):
    m = np.zeros(shape, bool)
    m[y0 : y0 + h, x0 : x0 + w] = True
    return m


def test_region_iou_by_hand():
    gt, pred = rect((10, 10), 2, 2, 4, 4), rect((10, 10), 2, 3, 4, 4)  # 12 shared of 20
    assert metrics.region_iou(gt, pred) == pytest.approx(0.6)
    assert metrics.region_iou(np.zeros((4, 4)), np.zeros((4, 4))) == 1.0
    assert metrics.region_iou(gt, np.zeros_like(gt)) == 0.0


def test_boundary_f_by_hand():
    shape = (100, 100)  # diagonal 141.4: tolerance ceil(0.008 * 141.4) = 2 px
    assert metrics.boundary_tolerance(shape) == 2
    assert metrics.boundary_tolerance((480, 854)) == 8  # DAVIS 480p: ceil(7.84)
    gt = rect(shape, 10, 10, 40, 40)
    assert metrics.boundary_map(gt).sum() == 2 * 40 + 2 * 40  # the last row and column, the pixels before the first
    assert metrics.boundary_f(gt, gt) == 1.0
    assert metrics.boundary_f(gt, rect(shape, 10, 12, 40, 40)) == 1.0  # 2 px off: within the tolerance
    assert metrics.boundary_f(gt, rect(shape, 10, 13, 40, 40)) < 1.0  # 3 px off: the vertical edges miss
    # the object and a far 10x10 blob: recall 1, precision 160 / (160 + 40), F = 2 * 0.8 / 1.8
    pred = gt | rect(shape, 80, 80, 10, 10)
    assert metrics.boundary_f(gt, pred) == pytest.approx(2 * 0.8 / 1.8)
    assert metrics.boundary_f(gt, rect(shape, 70, 70, 20, 20)) == 0.0
    assert metrics.boundary_f(np.zeros(shape), np.zeros(shape)) == 1.0
    assert metrics.boundary_f(gt, np.zeros(shape)) == 0.0


def test_distance_transform_is_the_disk_dilation():
    from scipy import ndimage

    rng = np.random.default_rng(0)
    for r in (1, 2, 5, 8):
        pts = rng.random((40, 60)) < 0.02
        assert (metrics.within(pts, r) == ndimage.binary_dilation(pts, structure=metrics.disk(r))).all(), r


def test_davis_summary_and_object_scores():
    gt = np.zeros((2, 20, 20), int)
    gt[:, 2:8, 2:8] = 1
    gt[:, 10:16, 10:16] = 2
    pred = gt.copy()
    pred[1][pred[1] == 2] = 0  # object 2 lost in the second frame
    js, fs = metrics.davis_object_scores(gt, pred, 2)
    assert js == [1.0, 0.5] and fs == [1.0, 0.5]
    assert metrics.davis_summary(js, fs) == pytest.approx({"jf_mean": 75.0, "j_mean": 75.0, "f_mean": 75.0})


def test_miou_by_hand():
    hist = metrics.confusion(np.array([0, 0, 1, 1, 255]), np.array([0, 1, 1, 1, 0]), 3)  # 255: not annotated
    assert hist.tolist() == [[1, 1, 0], [0, 2, 0], [0, 0, 0]]
    assert metrics.mean_iou(hist) == pytest.approx(100 * (1 / 2 + 2 / 3) / 2)  # class 2 absent: skipped


def test_pck_by_hand():
    gt = np.zeros((2, 3, 2))
    gt[:, :, 1] = [[0, 10, 0], [0, 0, 10]]  # person size 0.6 * sqrt(200) = 8.485
    pred = gt.copy()
    pred[0, 0, 1] += 0.5  # 0.059: within 0.1
    pred[1, 1, 1] += 1.0  # 0.118: within 0.2 only
    pred[0, 2, 1] += 3.0  # 0.354: neither
    d = metrics.normalised_distances(gt, pred)
    assert [len(x) for x in d] == [1, 1, 1]  # the first frame is not scored
    got = metrics.pck(d)
    assert got["pck@0.1"] == pytest.approx(100 / 3) and got["pck@0.2"] == pytest.approx(200 / 3)


def test_heat_maps_give_back_their_points():
    pts = np.array([[3.0, 5.0], [2.0, 3.0]])  # (x, y) of two joints
    maps = heat_maps(pts, (7, 9))
    assert maps.shape == (3, 7, 9) and maps[1, 2, 3] == 1.0 and maps[0, 0, 0] == 1.0 and maps[0, 2, 3] == 0.0
    xy, ok = keypoints_from_maps(maps[1:])
    assert np.allclose(xy, pts) and ok.all()


# ---- oracle videos ----------------------------------------------------------------------------------

H, W, P = 6, 12, 16  # the patch grid and the patch size: frames 96 x 192
BANDS = ((1, 0, 2, 1), (2, 11, 1, -1))  # object id, first column, width, shift per frame (in patches)
T = 5


def band_scene(bands=BANDS) -> tuple[np.ndarray, np.ndarray]:
    """Object ids on the grid ``[T, H, W]`` and oracle features ``[T, H*W, D]``: background cells share one
    code, an object cell has the code of its place on the object, so it moves with the object."""
    ids = np.zeros((T, H, W), np.int64)
    codes = {}
    feats = np.zeros((T, H * W, 1 + sum(H * wd for _, _, wd, _ in bands)), np.float32)
    for t in range(T):
        for obj, x0, wd, step in bands:
            for dx in range(wd):
                ids[t, :, x0 + step * t + dx] = obj
                for y in range(H):
                    key = (obj, y, dx)
                    codes.setdefault(key, 1 + len(codes))
                    feats[t, y * W + x0 + step * t + dx, codes[key]] = 1.0
        feats[t, (ids[t] == 0).reshape(-1), 0] = 1.0
    return ids, feats


def write_davis(root, ids: np.ndarray) -> None:
    seq = root / "JPEGImages" / "480p" / "bands"
    ann = root / "Annotations" / "480p" / "bands"
    seq.mkdir(parents=True)
    ann.mkdir(parents=True)
    for t, lab in enumerate(ids):
        full = lab.repeat(P, 0).repeat(P, 1).astype(np.uint8)
        Image.fromarray(np.stack([full * 80] * 3, -1)).save(seq / f"{t:05d}.jpg")
        im = Image.fromarray(full, mode="P")
        im.putpalette([0, 0, 0, 128, 0, 0, 0, 128, 0])
        im.save(ann / f"{t:05d}.png")
    (root / "ImageSets" / "2017").mkdir(parents=True)
    (root / "ImageSets" / "2017" / "val.txt").write_text("bands\n")


def davis_scores(root, feats: np.ndarray, s: KnnSettings) -> dict[str, float]:
    ds = make_dataset("davis", root)
    (video,) = ds.videos()
    size = (H * P, W * P)
    first = ds.first_labels(video, size, size, (H, W))
    soft = propagate(torch.from_numpy(feats), first.reshape(first.shape[0], -1), (H, W), s)
    return ds.summarise([ds.score(video, soft.reshape(T, -1, H, W), size, size)])


def test_oracle_features_propagate_davis_masks_exactly(tmp_path):
    ids, feats = band_scene()
    write_davis(tmp_path, ids)
    for s in (preset("rsp", "davis"), preset("dino", "davis"), KnnSettings(1, 2, 1, 0.7)):
        got = davis_scores(tmp_path, feats, s)
        assert got == pytest.approx({"jf_mean": 100.0, "j_mean": 100.0, "f_mean": 100.0}), s
    rng = np.random.default_rng(0)
    noise = davis_scores(tmp_path, rng.standard_normal(feats.shape).astype(np.float32), preset("rsp", "davis"))
    assert noise["j_mean"] < 80 and noise["jf_mean"] < 85, noise  # measurably worse than the oracle's 100


def jhmdb_case(feats: np.ndarray) -> dict[str, float]:
    """Joints on the 3-wide band of object 1, in its middle column, at patch centres, moving with it."""
    ds = JhmdbDataset.__new__(JhmdbDataset)  # the scoring needs no folder: keypoints are in the Video
    cols = np.array([0 + 1 + t for t in range(T)])  # the band's middle column (shift +1 per frame)
    rows = np.array([1, 2, 3, 4])
    kp = np.zeros((2, len(rows), T))
    kp[0] = (cols[None, :] * P).astype(float)
    kp[1] = (rows[:, None] * P).astype(float)
    video = Video("bands", frames=[], keypoints=kp)
    size = (H * P, W * P)
    first = ds.first_labels(video, size, size, (H, W))
    soft = propagate(torch.from_numpy(feats), first.reshape(first.shape[0], -1), (H, W), preset("rsp", "jhmdb"))
    return ds.summarise([ds.score(video, soft.reshape(T, -1, H, W), size, size)])


def test_oracle_features_propagate_jhmdb_joints_exactly():
    _, feats = band_scene(((1, 0, 3, 1), (2, 11, 1, -1)))  # object 1 three patches wide: a joint's 3x3 map on it
    assert jhmdb_case(feats) == pytest.approx({"pck@0.1": 100.0, "pck@0.2": 100.0})
    noise = jhmdb_case(np.random.default_rng(1).standard_normal(feats.shape).astype(np.float32))
    assert noise["pck@0.1"] < 70, noise


def test_label_map_upsampling():
    soft = torch.zeros(2, 2, 3)
    soft[1, :, 1] = 1.0
    soft[0] = 1 - soft[1]
    lab = to_label_map(soft, (32, 48), (64, 96))
    assert lab.shape == (64, 96) and (lab[:, 32:64] == 1).all() and (lab[:, :32] == 0).all()
