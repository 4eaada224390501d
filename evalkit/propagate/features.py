"""Patch features of a video, extracted once and cached on disk under ``EVALKIT_HOME/propagation``.

An entry holds one video's patch tokens, ``float16 [T, h, w, D]``, keyed (as the demo-embedding
cache, :mod:`evalkit.cache`) by everything that determines them: the backbone's identity (weights
and tensors sha256, preprocessing, precision), the network input size and the sha256 of every
frame file. It is written atomically with a checksum sidecar under a per-entry lock, and checked
on read (a bad entry is moved aside and computed again). float16 halves the disk (DAVIS-val with
ViT-S/16 at 480x832: about 2.4 GB); propagation normalises the features in float32.
"""

from __future__ import annotations

import hashlib
import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from evalkit.entries import load_checked, require_finite, save_checked_npy
from evalkit.fileio import atomic_write_json, file_lock, stable_hash
from evalkit.paths import inside, subdir
from evalkit.propagate.datasets import Video
from evalkit.propagate.frames import read_frames

log = logging.getLogger(__name__)

CACHE_DTYPE = np.float16


@dataclass
class FeatureStats:
    """What a run found in the cache and what it extracted, with the time the extraction took."""

    hits: int = 0
    computed: int = 0
    frames_extracted: int = 0
    seconds: float = 0.0

    @property
    def frames_per_s(self) -> float | None:
        return round(self.frames_extracted / self.seconds, 3) if self.seconds > 0 else None


def frames_sha256(paths: list[Path]) -> str:
    """sha256 over the names and bytes of a video's frame files, in order."""
    h = hashlib.sha256()
    for p in paths:
        h.update(p.name.encode())
        h.update(p.read_bytes())
    return h.hexdigest()


class FeatureCache:
    """Per-video patch features on disk (see the module docstring)."""

    def __init__(self, root: Path | None = None):
        self.root = root or subdir("propagation", "features")
        self.stats = FeatureStats()

    def path(self, key: dict) -> Path:
        bb = key["backbone"]
        return inside(self.root, f"{bb['name']}-{bb['weights_sha256'][:12]}", key["dataset"],
                      f"{key['video'].replace('/', '__')}-{stable_hash(key)}.npy", what="feature cache entry")

    def get_or_compute(self, backbone: torch.nn.Module, dataset: str, video: Video,
                       input_size: tuple[int, int]) -> tuple[np.ndarray, tuple[int, int]]:
        """The video's patch features ``[T, h, w, D]`` and its frame size ``(H0, W0)``."""
        frames_hash = frames_sha256(video.frames)
        key = {"backbone": backbone.identity(), "dataset": dataset, "video": video.name,
               "frames_sha256": frames_hash, "input_size": list(input_size), "dtype": np.dtype(CACHE_DTYPE).name}
        path = self.path(key)
        meta_path = path.with_suffix(".json")
        found = load_checked(path)
        if found is not None and meta_path.is_file():
            self.stats.hits += 1
            return found, _frame_size(meta_path)
        with file_lock(path):
            found = load_checked(path)
            if found is not None and meta_path.is_file():
                self.stats.hits += 1
                return found, _frame_size(meta_path)
            frames = read_frames(video.frames)
            t0 = time.perf_counter()
            x = torch.from_numpy(frames).permute(0, 3, 1, 2)
            feats = backbone.patch_tokens(x, input_size).numpy()
            seconds = time.perf_counter() - t0
            require_finite(feats, f"patch features of {dataset}/{video.name} by {backbone.name} "
                                  f"(weights {backbone.weights.source})")
            feats = feats.astype(CACHE_DTYPE)
            save_checked_npy(path, feats)
            atomic_write_json(meta_path, {**key, "frame_size": list(frames.shape[1:3]),
                                          "shape": list(feats.shape), "seconds": round(seconds, 3)})
        self.stats.computed += 1
        self.stats.frames_extracted += len(frames)
        self.stats.seconds += seconds
        log.info("features %s/%s: %d frames in %.1f s (%.2f frames/s)", dataset, video.name, len(frames), seconds,
                 len(frames) / max(seconds, 1e-9))
        return feats, tuple(frames.shape[1:3])


def _frame_size(meta_path: Path) -> tuple[int, int]:
    import json

    h, w = json.loads(meta_path.read_text())["frame_size"]
    return int(h), int(w)
