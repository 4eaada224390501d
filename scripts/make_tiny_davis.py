"""Write tiny label-propagation folders in the official layouts, for smoke runs and tests.

``python scripts/make_tiny_davis.py <out> [--dataset davis|vip|jhmdb] [--videos 2] [--frames 4]
[--height 64] [--width 96]`` writes a folder that ``python -m evalkit propagate dataset=<dataset>
data_root=<out>`` reads: a textured background and coloured squares that move by a known number
of pixels per frame, with their masks (DAVIS: palette PNGs with object ids, VIP: category ids) or
joints (JHMDB: ``joint_positions.mat`` with ``pos_img``, 1-based). The content is made here, from a
seed; it is not real data.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from PIL import Image

DAVIS_PALETTE = [0, 0, 0, 128, 0, 0, 0, 128, 0, 128, 128, 0, 0, 0, 128]
"""The first colours of the PASCAL VOC palette the DAVIS annotations use (background, objects 1-4)."""


def scene(frames: int, height: int, width: int, n_objects: int, seed: int) -> tuple[np.ndarray, np.ndarray,
                                                                                     np.ndarray]:
    """``uint8 [T, H, W, 3]`` frames, ``uint8 [T, H, W]`` object ids (0: background) and ``[T, n, 2]``
    the objects' top-left corners (x, y): squares of a quarter of the height moving by fixed steps."""
    rng = np.random.default_rng(seed)
    bg = rng.integers(40, 200, (height // 8 + 1, width // 8 + 1, 3)).repeat(8, 0).repeat(8, 1)[:height, :width]
    side = max(4, height // 4)
    starts = [(int(rng.integers(0, width // 3)), int(rng.integers(0, height - side))) for _ in range(n_objects)]
    steps = [(int(rng.integers(1, 4)), int(rng.integers(-1, 2))) for _ in range(n_objects)]
    colours = rng.integers(0, 256, (n_objects, 3))
    imgs = np.zeros((frames, height, width, 3), np.uint8)
    ids = np.zeros((frames, height, width), np.uint8)
    corners = np.zeros((frames, n_objects, 2), np.int64)
    for t in range(frames):
        img = bg.copy()
        lab = np.zeros((height, width), np.uint8)
        for k in range(n_objects):
            x = int(np.clip(starts[k][0] + steps[k][0] * t, 0, width - side))
            y = int(np.clip(starts[k][1] + steps[k][1] * t, 0, height - side))
            stripes = (np.arange(side)[:, None] // 2 % 2) * 60
            img[y : y + side, x : x + side] = np.clip(colours[k] + stripes[..., None], 0, 255)
            lab[y : y + side, x : x + side] = k + 1
            corners[t, k] = (x, y)
        imgs[t], ids[t] = img, lab
    return imgs, ids, corners


def write_davis(out: Path, videos: int, frames: int, height: int, width: int) -> None:
    """DAVIS-2017: ``JPEGImages/480p/<seq>/%05d.jpg``, ``Annotations/480p/<seq>/%05d.png`` (palette), ``ImageSets/2017/val.txt``."""
    names = [f"tiny-{i}" for i in range(videos)]
    for i, name in enumerate(names):
        imgs, ids, _ = scene(frames, height, width, 2, seed=i)
        (out / "JPEGImages" / "480p" / name).mkdir(parents=True, exist_ok=True)
        (out / "Annotations" / "480p" / name).mkdir(parents=True, exist_ok=True)
        for t in range(frames):
            Image.fromarray(imgs[t]).save(out / "JPEGImages" / "480p" / name / f"{t:05d}.jpg", quality=95)
            im = Image.fromarray(ids[t], mode="P")
            im.putpalette(DAVIS_PALETTE)
            im.save(out / "Annotations" / "480p" / name / f"{t:05d}.png")
    (out / "ImageSets" / "2017").mkdir(parents=True, exist_ok=True)
    (out / "ImageSets" / "2017" / "val.txt").write_text("".join(f"{n}\n" for n in names))


def write_vip(out: Path, videos: int, frames: int, height: int, width: int) -> None:
    """VIP: ``Images/<video>/<n>.jpg``, ``Annotations/Category_ids/<video>/<n>.png``, ``lists/val_videos.txt``."""
    names = [f"videos{i + 1}" for i in range(videos)]
    for i, name in enumerate(names):
        imgs, ids, _ = scene(frames, height, width, 2, seed=10 + i)
        cats = np.where(ids == 1, 4, np.where(ids == 2, 13, 0)).astype(np.uint8)  # upper-clothes, face
        (out / "Images" / name).mkdir(parents=True, exist_ok=True)
        (out / "Annotations" / "Category_ids" / name).mkdir(parents=True, exist_ok=True)
        for t in range(frames):
            Image.fromarray(imgs[t]).save(out / "Images" / name / f"{t + 1:012d}.jpg", quality=95)
            Image.fromarray(cats[t]).save(out / "Annotations" / "Category_ids" / name / f"{t + 1:012d}.png")
    (out / "lists").mkdir(parents=True, exist_ok=True)
    (out / "lists" / "val_videos.txt").write_text("".join(f"{n}\n" for n in names))


def write_jhmdb(out: Path, videos: int, frames: int, height: int, width: int) -> None:
    """JHMDB: ``Rename_Images/<action>/<video>/%05d.png``, ``joint_positions/<action>/<video>/joint_positions.mat``
    (15 joints on the first object, 1-based), ``splits/<action>_test_split1.txt`` (label 2: test)."""
    from scipy.io import savemat

    action = "wave"
    lines = []
    for i in range(videos):
        name = f"tiny_{action}_{i}"
        imgs, _, corners = scene(frames, height, width, 1, seed=20 + i)
        side = max(4, height // 4)
        offsets = np.stack(np.meshgrid(np.linspace(1, side - 2, 5), np.linspace(1, side - 2, 3)), -1).reshape(-1, 2)
        pos = corners[:, :1, :].astype(np.float64) + offsets[None]  # [T, 15, 2] 0-based (x, y)
        (out / "Rename_Images" / action / name).mkdir(parents=True, exist_ok=True)
        (out / "joint_positions" / action / name).mkdir(parents=True, exist_ok=True)
        for t in range(frames):
            Image.fromarray(imgs[t]).save(out / "Rename_Images" / action / name / f"{t + 1:05d}.png")
        savemat(out / "joint_positions" / action / name / "joint_positions.mat",
                {"pos_img": pos.transpose(2, 1, 0) + 1.0})
        lines.append(f"{name}.avi 2\n")
    (out / "splits").mkdir(parents=True, exist_ok=True)
    (out / "splits" / f"{action}_test_split1.txt").write_text("".join(lines))


WRITERS = {"davis": write_davis, "vip": write_vip, "jhmdb": write_jhmdb}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out", type=Path)
    p.add_argument("--dataset", choices=sorted(WRITERS), default="davis")
    p.add_argument("--videos", type=int, default=2)
    p.add_argument("--frames", type=int, default=4)
    p.add_argument("--height", type=int, default=64)
    p.add_argument("--width", type=int, default=96)
    a = p.parse_args(argv)
    WRITERS[a.dataset](a.out, a.videos, a.frames, a.height, a.width)
    print(f"wrote a tiny {a.dataset} folder ({a.videos} videos x {a.frames} frames, {a.height}x{a.width}) at {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
