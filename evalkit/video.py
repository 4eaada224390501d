"""Rollout videos: mp4 files of chosen episodes of the best and the final evaluation.

Off by default (``video.enabled=false``), and then free: the evaluator keeps no frame.
When on, the evaluator keeps the frames it already renders for the backbone (the policy's
own view, at the render size) for the first ``video.episodes`` episodes of every
evaluation; :class:`VideoKeeper` holds those of the best evaluation so far and of the
latest one, and writes them when the run ends, as

``<results_dir>/videos/<cell id>/<best|final>_<unit><n>_ep<j>_seed<s>_success<0|1>.mp4``

(``success`` is the suite's primary metric of that episode, rounded for a 0/1 metric and
given with two decimals otherwise). Needs ``pip install 'evalkit[video]'`` (imageio with
its ffmpeg plugin, or PyAV).
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from evalkit.errors import EvalkitError

log = logging.getLogger(__name__)


def write_mp4(path: str | os.PathLike, frames: np.ndarray, fps: int = 20) -> Path:
    """Write ``uint8 [T, H, W, 3]`` frames as an H.264 mp4 (through a temporary file + rename).

    Raises:
        EvalkitError: when neither imageio's ffmpeg plugin nor PyAV is installed.
    """
    try:
        import imageio.v3 as iio
    except ImportError as exc:
        raise EvalkitError("video.enabled=true needs imageio: pip install 'evalkit[video]'") from exc
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    frames = np.ascontiguousarray(frames, dtype=np.uint8)
    h, w = frames.shape[1:3]
    if h % 2 or w % 2:  # yuv420p needs even sides
        frames = np.ascontiguousarray(np.pad(frames, ((0, 0), (0, h % 2), (0, w % 2), (0, 0)), mode="edge"))
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp.mp4")
    errors = []
    for plugin, kwargs in (("pyav", {"codec": "libx264", "fps": fps}), ("FFMPEG", {"codec": "libx264", "fps": fps})):
        try:
            iio.imwrite(tmp, frames, plugin=plugin, **kwargs)
            os.replace(tmp, path)
            return path
        except Exception as exc:  # plugin missing or failing: try the next one
            errors.append(f"{plugin}: {exc}")
            tmp.unlink(missing_ok=True)
    raise EvalkitError("could not write an mp4 (pip install 'evalkit[video]'): " + "; ".join(errors))


def _metric_tag(value: float) -> str:
    if float(value).is_integer():
        return str(int(value))
    return f"{value:.2f}"


@dataclass
class VideoKeeper:
    """Keeps the recorded episodes of the best and the latest evaluation, writes them at the end.

    Args:
        folder: Where the files go.
        metric: The metric that picks the best evaluation and names the files.
        unit: The training unit (``epoch`` or ``step``) for file names.
        fps: Frames per second.
    """

    folder: Path
    metric: str
    unit: str = "epoch"
    fps: int = 20
    best: tuple[float, int, list[dict[str, Any]]] | None = None
    latest: tuple[float, int, list[dict[str, Any]]] | None = None
    written: list[Path] = field(default_factory=list)

    def add(self, at: int, result: dict[str, Any], frames: dict[int, np.ndarray]) -> None:
        """Take the recorded frames (episode index -> ``[T, H, W, 3]``) of the evaluation at unit ``at``."""
        eps = [{**result["episodes"][j], "index": j, "frames": f} for j, f in sorted(frames.items())]
        entry = (float(result[self.metric]), at, eps)
        self.latest = entry
        if self.best is None or entry[0] > self.best[0]:  # the first evaluation reaching the maximum
            self.best = entry

    def write(self) -> list[Path]:
        """Write the best and the final evaluation's videos; returns the files."""
        for label, entry in (("best", self.best), ("final", self.latest)):
            if entry is None:
                continue
            _, at, eps = entry
            for ep in eps:
                name = (f"{label}_{self.unit}{at}_ep{ep['index']}_seed{ep['seed']}_"
                        f"{self.metric}{_metric_tag(ep[self.metric])}.mp4")
                self.written.append(write_mp4(self.folder / name, ep["frames"], self.fps))
        self.best = self.latest = None
        if self.written:
            log.info("wrote %d rollout video(s) under %s", len(self.written), self.folder)
        return self.written
