"""Demonstrations recorded by another harness: R3M's Franka Kitchen demo pickles.

R3M ships its demos as ``<data>/<camera>/<task>.pickle`` (task named ``kitchen_<task>-v3``
there; evalkit's short name is accepted too): a pickled list of paths, each a dict with
``observations`` (``[T, obs_dim]``, the first 9 entries the robot joint positions),
``actions`` (``[T, 9]``), ``images`` (``[T, H, W, 3]`` uint8, already upright) and
``rewards``. They hold images, not simulator states, so frames come from the file instead
of being re-rendered. Embeddings are cached under ``EVALKIT_HOME/embeddings`` keyed by the
backbone's identity, the file's sha256 and the path index.

Unpickling runs code from the file: load only files from a source you trust.
"""

from __future__ import annotations

import logging
import pickle
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from evalkit.errors import EvalkitError
from evalkit.entries import load_checked, require_finite, save_checked_npy
from evalkit.fileio import file_lock, sha256_file, stable_hash
from evalkit.paths import subdir

log = logging.getLogger(__name__)


@dataclass
class ExternalEpisode:
    """One external demonstration: its frames, proprioception and actions, and what some files add.

    Attributes:
        frames: ``uint8 [T, H, W, 3]``.
        proprio: ``float32 [T, P]``.
        actions: ``[T, A]``.
        index: Its position in the file.
        goal_frame: The episode's goal image ``uint8 [H, W, 3]`` (goal-conditioned tasks: TriFinger
            move_cube's last demo frame), else ``None``.
        init_state_dict: The simulator's start state as the file stores it (mj_envs'
            ``init_state_dict``: Adroit), else ``None``.
        rewards: The per-step rewards the file stores, else ``None``.
    """

    frames: np.ndarray
    proprio: np.ndarray
    actions: np.ndarray
    index: int
    goal_frame: np.ndarray | None = None
    init_state_dict: dict[str, np.ndarray] | None = None
    rewards: np.ndarray | None = None


@dataclass
class ExternalDemoSet:
    """The demonstrations of one task read from an external file.

    Attributes:
        source: Format name (``r3m``).
        path: The file.
        sha256: Its sha256 (what caches and records name).
        episodes: The paths, in file order.
        paths_in_file: Paths the file holds (``head`` keeps the first ``n``).
    """

    source: str
    path: Path
    sha256: str
    episodes: list[ExternalEpisode] = field(default_factory=list)
    paths_in_file: int = 0

    def head(self, n: int) -> "ExternalDemoSet":
        """The first ``n`` paths."""
        if n > len(self.episodes):
            raise EvalkitError(f"{self.path}: {len(self.episodes)} demos in the file, {n} asked for")
        return ExternalDemoSet(self.source, self.path, self.sha256, self.episodes[:n], self.paths_in_file)

    def summary(self) -> dict[str, Any]:
        """What a run record says about its demos."""
        return {
            "n": len(self.episodes),
            "source": self.source,
            "file": str(self.path),
            "sha256": self.sha256,
            "paths_in_file": self.paths_in_file,
            "steps": int(sum(len(e.actions) for e in self.episodes)),
        }



def read_cortexbench_paths(path: Path, keys: Sequence[str]) -> list[dict[str, Any]]:
    """A CortexBench demo pickle (Adroit, DMC): a non-empty list of path dicts, each holding ``keys``.

    The format is a pickle (unpickling can run code: only read files from where you got the
    benchmark's data); everything else is checked here, naming the file and the path.

    Raises:
        EvalkitError: not a list of dicts, or a path without one of ``keys``.
    """
    with open(path, "rb") as f:
        paths = pickle.load(f)  # noqa: S301 - CortexBench's format is a pickle; see the docstring
    if not isinstance(paths, (list, tuple)) or not paths:
        raise EvalkitError(f"{path}: expected a non-empty list of paths, got {type(paths).__name__}")
    for i, p in enumerate(paths):
        if not isinstance(p, dict):
            raise EvalkitError(f"{path}: path {i} is a {type(p).__name__}, expected a dict")
        missing = [k for k in keys if k not in p]
        if missing:
            raise EvalkitError(f"{path}: path {i} lacks {', '.join(missing)}")
    return list(paths)


def demo_file(root: Path, names: Sequence[str], what: str) -> Path:
    """``root`` itself if it is a file, else the first ``<root>/<name>.pickle`` that exists.

    Raises:
        EvalkitError: none exists; the message names the files looked for.
    """
    root = Path(root).expanduser()
    if root.is_file():
        return root
    for name in names:
        path = root / f"{name}.pickle"
        if path.exists():
            return path
    raise EvalkitError(f"no {what} under {root} (expected {' or '.join(f'{n}.pickle' for n in names)})")


def r3m_pickle_path(root: Path, task: str, camera: str) -> Path:
    """``<root>/<camera>/<task>.pickle``, trying evalkit's and R3M's task names."""
    folder = Path(root).expanduser() / camera
    for name in (task, f"kitchen_{task}-v3"):
        path = folder / f"{name}.pickle"
        if path.exists():
            return path
    raise EvalkitError(f"no R3M demo file for task {task!r}, camera {camera!r} under {folder} "
                       f"(expected {task}.pickle or kitchen_{task}-v3.pickle)")


def load_r3m_demos(root: Path, task: str, camera: str, proprio_dim: int = 9) -> ExternalDemoSet:
    """Read R3M's demo pickle of ``task`` seen from ``camera``.

    Args:
        root: The R3M data folder (holding one folder per camera).
        task: evalkit task name (``knob1_on``) or R3M's (``kitchen_knob1_on-v3``).
        camera: Camera folder name, e.g. ``left_cap2``.
        proprio_dim: Leading observation entries used as proprioception.

    Raises:
        EvalkitError: missing file, wrong layout, or inconsistent lengths.
    """
    path = r3m_pickle_path(root, task, camera)
    with open(path, "rb") as f:
        paths = pickle.load(f)  # noqa: S301 - R3M's format is a pickle; see the module note
    if not isinstance(paths, (list, tuple)) or not paths:
        raise EvalkitError(f"{path}: expected a non-empty list of paths, got {type(paths).__name__}")
    episodes = []
    for i, p in enumerate(paths):
        missing = [k for k in ("observations", "actions", "images") if k not in p]
        if missing:
            raise EvalkitError(f"{path}: path {i} lacks {', '.join(missing)}")
        obs = np.asarray(p["observations"], dtype=np.float32)
        actions = np.asarray(p["actions"], dtype=np.float32)
        images = np.asarray(p["images"])
        if images.ndim != 4 or images.shape[-1] != 3:
            raise EvalkitError(f"{path}: path {i} images have shape {images.shape}, expected [T, H, W, 3]")
        if not (len(obs) == len(actions) == len(images)):
            raise EvalkitError(f"{path}: path {i} has {len(obs)} observations, {len(actions)} actions, "
                               f"{len(images)} images")
        if obs.ndim != 2 or obs.shape[1] < proprio_dim:
            raise EvalkitError(f"{path}: path {i} observations have shape {obs.shape}, need >= {proprio_dim} columns")
        if images.dtype != np.uint8:
            images = np.clip(images, 0, 255).astype(np.uint8)
        episodes.append(ExternalEpisode(np.ascontiguousarray(images), obs[:, :proprio_dim].copy(), actions, i))
    sha = sha256_file(path)
    log.info("read %d R3M demo paths from %s (sha256 %s)", len(episodes), path, sha[:12])
    return ExternalDemoSet("r3m", path, sha, episodes, len(episodes))


def external_embeddings(backbone: Any, demos: ExternalDemoSet, stats: Any | None = None) -> list[np.ndarray]:
    """Per-path embeddings of external demo frames, cached by backbone identity and file sha256.

    Args:
        backbone: The frozen backbone.
        demos: The demos.
        stats: A :class:`evalkit.cache.CacheStats` to count hits and computed entries in.
    """
    from evalkit.cache import embed_frames

    ident = backbone.identity()
    folder = subdir("embeddings", f"{ident['name']}-{ident['weights_sha256'][:12]}", "external", demos.source)
    out = []
    for ep in demos.episodes:
        key = stable_hash({"backbone": ident, "file_sha256": demos.sha256, "index": ep.index})
        path = folder / f"{key}.npy"
        found = load_checked(path)  # verified; a bad entry is moved aside and computed again
        if found is not None:
            out.append(found)
            if stats is not None:
                stats.hits += 1
            continue
        with file_lock(path):
            emb = load_checked(path)
            if emb is None:
                emb = embed_frames(backbone, ep.frames)
                require_finite(emb, f"embeddings of external demo {demos.source} episode {ep.index} by backbone "
                                    f"{backbone.name} (weights {backbone.weights.source})")
                save_checked_npy(path, emb)
                if stats is not None:
                    stats.computed += 1
                    stats.frames_embedded += len(ep.frames)
        out.append(emb)
    return out
