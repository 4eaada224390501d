"""Reading a benchmark's frames and label images, and labels on another grid."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from evalkit.errors import EvalkitError


def read_frames(paths: list[Path]) -> np.ndarray:
    """``uint8 [T, H, W, 3]`` RGB frames."""
    from PIL import Image

    out = []
    for p in paths:
        with Image.open(p) as im:
            out.append(np.asarray(im.convert("RGB")))
    shapes = {a.shape for a in out}
    if len(shapes) != 1:
        raise EvalkitError(f"frames of {paths[0].parent} differ in size: {sorted(shapes)}")
    return np.stack(out)


def read_index_png(path: Path) -> np.ndarray:
    """The label indices of a palette (or grey) PNG, ``int64 [H, W]``."""
    from PIL import Image

    with Image.open(path) as im:
        a = np.asarray(im)
    if a.ndim == 3:  # an RGB label image: the class is in the last channel (VIP's converted labels)
        a = a[..., -1]
    return a.astype(np.int64)


def resize_nearest(labels: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """``labels [H, W]`` resized to ``size`` (height, width) by nearest neighbour (PIL's rule)."""
    from PIL import Image

    if tuple(labels.shape) == tuple(size):
        return labels
    im = Image.fromarray(labels.astype(np.int32), mode="I")
    return np.asarray(im.resize((size[1], size[0]), Image.NEAREST)).astype(np.int64)


def one_hot(labels: np.ndarray, n: int) -> torch.Tensor:
    """``float [n, H, W]`` one-hot of ``labels [H, W]`` (values outside ``[0, n)`` are all-zero)."""
    t = torch.from_numpy(labels.astype(np.int64))
    ok = (t >= 0) & (t < n)
    out = F.one_hot(t.clamp(0, n - 1), n).permute(2, 0, 1).float()
    return out * ok[None]
