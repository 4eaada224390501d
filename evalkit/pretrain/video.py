"""Videos as a clip source: :class:`VideoFolder`, every video under a folder, decoded with PyAV.

Also here: the PyAV probing done while indexing, the JSON index cache, and the decoding of
frames by index (seeking to a key frame, converting to RGB with a single-threaded converter).
"""

from __future__ import annotations

import json
import logging
import os
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from evalkit.errors import EvalkitError
from evalkit.fileio import atomic_write_json
from evalkit.pretrain.source_base import (
    BASE_FPS, ClipReadError, FrameSource, _has_ext, _norm_exts, _reason, _round_half_up, natural_key)

log = logging.getLogger(__name__)

VIDEO_EXTS = ("mp4", "webm", "mkv", "avi", "mov")
_INDEX_CACHE_VERSION = 1


def _video_files(root: Path, exts: tuple[str, ...]) -> list[str]:
    """Every file under ``root`` with a video extension, in natural order of the relative path."""
    paths = []
    for folder, _dirs, files in os.walk(root):
        paths.extend(os.path.join(folder, f) for f in files if _has_ext(f, exts))
    paths.sort(key=lambda p: natural_key(os.path.relpath(p, root)))
    return paths


class _Unusable(Exception):
    """A video that opens but cannot be used (no video stream, too few frames)."""


def _stream_fps(stream: Any, frames: int) -> float:
    """The frame rate of a PyAV video stream: average rate, else guessed, else base, else frames/duration."""
    for rate in (stream.average_rate, getattr(stream, "guessed_rate", None), stream.base_rate):
        if rate is not None and 0 < float(rate) < 1000:
            return float(rate)
    if stream.duration and stream.time_base and frames > 1:
        return frames / float(stream.duration * stream.time_base)
    return BASE_FPS


def _open_video(path: str) -> Any:
    import av

    return av.open(path, metadata_errors="ignore")


def _probe_video(path: str) -> tuple[int, float]:
    """``(frame count, fps)`` of a video; the count is decoded when the container gives none.

    Raises:
        _Unusable: no video stream, no decodable frame, or fewer than 2 frames.
        Exception: whatever PyAV raises for a corrupt file.
    """
    with _open_video(path) as container:
        if not container.streams.video:
            raise _Unusable("no video stream")
        stream = container.streams.video[0]
        count = int(stream.frames or 0)
        decoded = container.decode(stream)
        if next(decoded, None) is None:  # the first frame must decode, whatever the header says
            raise _Unusable("no decodable frame")
        if count <= 0:  # webm, mkv, some avi: count by decoding once
            count = 1 + sum(1 for _ in decoded)
        fps = _stream_fps(stream, count)
    if count < 2:
        raise _Unusable(f"fewer than 2 frames ({count})")
    return count, fps


class VideoFolder(FrameSource):
    """Every video file under a folder, at any depth (Kinetics-400: ``<class>/<id>.mp4``), read with PyAV.

    Videos are indexed once, when the source is built: the frame count and the frame rate come
    from the video stream (the count is decoded once where the container gives none: webm, mkv),
    and the first frame is decoded to check the file. A video PyAV cannot open, without a video
    stream, or with fewer than 2 frames is skipped and recorded in :attr:`skipped` with the
    reason, and one warning line gives the count. Containers are opened only to read frames
    (one open per :meth:`frames` call, closed after), so the source pickles to DataLoader
    workers and each worker opens its own.

    Frame ``t`` is the ``t``-th frame in presentation order. A read seeks to the key frame before
    the first frame asked for and decodes forward, placing frames by timestamp
    (``round((pts - start) * time_base * fps)``); if the seek lands past the frame asked for, or a
    stream has no timestamps, it decodes from the start and counts. For variable-frame-rate
    files, where timestamps and counting disagree, a missing index gets the nearest earlier frame.

    Args:
        root: The folder.
        exts: Video file extensions (case-insensitive).
        index_cache: A JSON file keeping the index between runs (entries reused while a file's size and
            modification time are unchanged; written atomically, safe to share between ranks);
            ``None`` indexes every time. Indexing Kinetics-400 (240k files) takes a while: use it.
        index_workers: Threads that probe videos in parallel while indexing.

    Raises:
        EvalkitError: ``root`` is not a folder, holds no video file, or every video is unreadable.
    """

    kind = "video folder"

    def __init__(self, root: str | os.PathLike, exts: Sequence[str] = VIDEO_EXTS,
                 index_cache: str | os.PathLike | None = None, index_workers: int = 1):
        super().__init__()
        self.root = Path(root).expanduser()
        if not self.root.is_dir():
            raise EvalkitError(f"video folder {self.root} does not exist or is not a folder")
        exts = _norm_exts(exts)
        paths = _video_files(self.root, exts)
        if not paths:
            raise EvalkitError(f"no video files ({', '.join('.' + e for e in exts)}) under {self.root}")
        log.info("indexing %d videos under %s", len(paths), self.root)
        cache = self._load_cache(index_cache)
        stats = [self._stat(p) for p in paths]

        def probe(k: int) -> dict[str, Any]:
            rel = os.path.relpath(paths[k], self.root)
            hit = cache.get(rel)
            if hit is not None and stats[k] is not None and [hit.get("size"), hit.get("mtime_ns")] == stats[k]:
                return hit
            entry: dict[str, Any] = {"size": stats[k][0] if stats[k] else None,
                                     "mtime_ns": stats[k][1] if stats[k] else None}
            try:
                entry["frames"], entry["fps"] = _probe_video(paths[k])
            except Exception as exc:  # PyAV raises InvalidDataError, EOFError, ValueError, ... for bad files
                entry["reason"] = str(exc) if isinstance(exc, _Unusable) else _reason(exc)
            return entry

        with ThreadPoolExecutor(max(1, int(index_workers))) as pool:
            entries = list(pool.map(probe, range(len(paths))))
        self._paths: list[str] = []
        lengths, rates = [], []
        for path, entry in zip(paths, entries):
            if "reason" in entry:
                self.skipped[path] = entry["reason"]
                continue
            self._paths.append(path)
            lengths.append(int(entry["frames"]))
            rates.append(float(entry["fps"]))
        self._names = list(self._paths)
        self._lengths = np.array(lengths, dtype=np.int64)
        self._fps = np.array(rates, dtype=np.float64)
        if index_cache is not None:
            self._save_cache(index_cache, paths, entries, cache)
        self._finish_index("videos", str(self.root))

    @staticmethod
    def _stat(path: str) -> list[int] | None:
        try:
            st = os.stat(path)
        except OSError:
            return None
        return [st.st_size, st.st_mtime_ns]

    def _load_cache(self, index_cache: str | os.PathLike | None) -> dict[str, dict[str, Any]]:
        if index_cache is None or not os.path.exists(index_cache):
            return {}
        try:
            with open(index_cache) as fh:
                data = json.load(fh)
            if data.get("version") != _INDEX_CACHE_VERSION or data.get("root") != str(self.root.resolve()):
                return {}
            return dict(data["entries"])
        except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
            log.warning("ignoring video index cache %s (%s)", index_cache, _reason(exc))
            return {}

    def _save_cache(self, index_cache: str | os.PathLike, paths: list[str], entries: list[dict[str, Any]],
                    old: dict[str, dict[str, Any]]) -> None:
        new = {os.path.relpath(p, self.root): e for p, e in zip(paths, entries)}
        if new == old:
            return
        try:
            Path(index_cache).parent.mkdir(parents=True, exist_ok=True)
            atomic_write_json(index_cache, {"version": _INDEX_CACHE_VERSION, "root": str(self.root.resolve()),
                                            "entries": new})
        except (OSError, EvalkitError) as exc:  # a cache that cannot be written only costs time
            log.warning("could not write the video index cache %s (%s)", index_cache, _reason(exc))

    def _read(self, i: int, want: list[int]) -> dict[int, np.ndarray]:
        path, fps = self._paths[i], float(self._fps[i])
        try:
            got = _decode_frames(path, want, fps, seek=want[0] > 0)
            if got is None:  # the seek landed past the first frame asked for: decode from the start
                got = _decode_frames(path, want, fps, seek=False)
        except ClipReadError:
            raise
        except Exception as exc:
            raise ClipReadError(_reason(exc)) from exc
        return got


def _decode_frames(path: str, want: list[int], fps: float, seek: bool) -> dict[int, np.ndarray] | None:
    """Decode frames ``want`` (sorted, unique) of a video.

    With ``seek``, seeks to the key frame before ``want[0]`` and places frames by timestamp;
    returns ``None`` when that is not possible (the first decoded frame lies past ``want[0]``, or
    a frame has no timestamp). Without, decodes from the start and places frames by count.
    """
    from av.video.reformatter import VideoReformatter

    # A reformatter of this call, single-threaded: PyAV's default one is cached per thread and, made
    # with slice threads in a process that later forks (a DataLoader), deadlocks the forked worker.
    reformatter = VideoReformatter()

    def rgb(frame: Any) -> np.ndarray:
        return reformatter.reformat(frame, format="rgb24", threads=1).to_ndarray()

    out: dict[int, np.ndarray] = {}
    with _open_video(path) as container:
        stream = container.streams.video[0]
        time_base = stream.time_base
        start = stream.start_time or 0
        if seek:
            if time_base is None:
                return None
            container.seek(start + int((want[0] - 0.5) / fps / time_base), stream=stream, backward=True,
                           any_frame=False)
        k, prev, first, idx = 0, None, True, -1
        for count, frame in enumerate(container.decode(stream)):
            if seek:
                if frame.pts is None:
                    return None
                idx = _round_half_up(float((frame.pts - start) * time_base) * fps)
                if first and idx > want[0]:
                    return None
            else:
                idx = count
            first = False
            while k < len(want) and want[k] < idx:  # no frame carries this index (variable frame rate)
                out[want[k]] = rgb(prev if prev is not None else frame)
                k += 1
            if k < len(want) and want[k] == idx:
                out[want[k]] = rgb(frame)
                k += 1
            if k == len(want):
                return out
            prev = frame
        if prev is None:
            raise ClipReadError("no frame decoded")
        if want[-1] - idx > max(2, want[-1] // 50):  # far short of the indexed length: truncated
            raise ClipReadError(f"the stream ends at frame {idx}, frame {want[-1]} was asked for")
        last = rgb(prev)  # a frame or two short (timestamps rounding): the last frame stands in
        for t in want[k:]:
            out[t] = last
    return out
