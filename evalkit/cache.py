"""The on-disk embedding cache for demonstration frames.

An entry holds the embeddings of one demo episode, ``float32 [T, D]``, and is keyed by
everything that determines them: the backbone's identity (weights sha256, architecture,
preprocessing, precision, pooling), the render settings, the suite's simulator tag, task,
camera, and the episode's fingerprint. Seeds and later runs reuse entries; entries are
computed under a per-entry lock and written atomically, so parallel workers are safe. Each
entry is verified on read against its checksum sidecar (:mod:`evalkit.entries`): a bad one
is moved aside and computed again; non-finite embeddings are an error naming the weights.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch
from tqdm.auto import tqdm

from evalkit.backbones.base import Backbone
from evalkit.demos import Episode
from evalkit.envs.base import Suite
from evalkit.entries import load_checked, require_finite, save_checked_npy
from evalkit.fileio import atomic_write_json, file_lock, stable_hash
from evalkit.paths import inside, subdir
from evalkit.render import RenderSettings

log = logging.getLogger(__name__)


@dataclass
class CacheStats:
    """How many entries a run found and how many it computed."""

    hits: int = 0
    computed: int = 0
    frames_embedded: int = 0


class EmbeddingCache:
    """Demo-frame embeddings on disk under ``EVALKIT_HOME/embeddings``."""

    def __init__(self, root: Path | None = None, progress: bool = False):
        self.root = root or subdir("embeddings")
        self.stats = CacheStats()
        self.progress = progress

    def key_data(self, backbone: Backbone, suite: Suite, task: str, camera: str, render: RenderSettings,
                 episode: Episode) -> dict:
        """Everything the entry depends on."""
        return {"backbone": backbone.identity(), "render": render.quality(), "tag": suite.benchmark_tag(),
                "suite": suite.name, "task": task, "camera": camera, "episode": episode.fingerprint()}

    def path(self, key_data: dict) -> Path:
        """File of the entry with ``key_data``."""
        bb = key_data["backbone"]
        folder = f"{bb['name']}-{bb['weights_sha256'][:12]}"
        return inside(self.root, folder, key_data["suite"], key_data["task"], f"{stable_hash(key_data)}.npy",
                      what="embedding cache entry")

    def get_or_compute(self, backbone: Backbone, suite: Suite, task: str, camera: str, render: RenderSettings,
                       episode: Episode, frames: Callable[[], np.ndarray]) -> np.ndarray:
        """The episode's embeddings; ``frames()`` is called only on a miss."""
        key = self.key_data(backbone, suite, task, camera, render, episode)
        path = self.path(key)
        found = load_checked(path)  # verified against its checksum; a bad entry is moved aside
        if found is not None:
            self.stats.hits += 1
            return found
        with file_lock(path):
            found = load_checked(path)
            if found is not None:
                self.stats.hits += 1
                return found
            imgs = np.asarray(frames())
            emb = embed_frames(backbone, imgs, progress=self.progress)
            require_finite(emb, f"embeddings of {suite.name}/{task} [{camera}] demo seed {episode.seed} by backbone "
                                f"{backbone.name} (weights {backbone.weights.source})")
            save_checked_npy(path, emb)
            meta = path.with_suffix(".json")
            if not meta.exists():
                atomic_write_json(meta, key)
        self.stats.computed += 1
        self.stats.frames_embedded += len(imgs)
        return emb


def embed_frames(backbone: Backbone, frames: np.ndarray, progress: bool = False) -> np.ndarray:
    """Embed ``uint8 [T, H, W, 3]`` frames -> ``float32 [T, D]``.

    Frames go to ``backbone.embed`` in chunks of its batch size (what it does itself), so a
    progress bar can follow them; the result does not depend on the chunking.
    """
    x = torch.from_numpy(np.ascontiguousarray(frames)).permute(0, 3, 1, 2)
    step = max(1, int(getattr(backbone, "batch_size", 0) or len(x) or 1))
    if not progress or len(x) <= step:
        return backbone.embed(x).numpy().astype(np.float32)
    outs = []
    with tqdm(total=len(x), desc="embed demo frames", unit="frame", leave=False) as bar:
        for i in range(0, len(x), step):
            outs.append(backbone.embed(x[i : i + step]).numpy().astype(np.float32))
            bar.update(len(outs[-1]))
    return np.concatenate(outs)
