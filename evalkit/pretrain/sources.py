"""The clip sources other than videos, and the choice of source for a ``data=`` path.

- :class:`ArraySource`: ``uint8 [T, H, W, 3]`` arrays in memory (such as episodes rendered from
  evalkit's expert demos);
- :class:`FrameFolder`: ``<root>/<video>/<frame>.jpg|png``, frames in natural sort order;
- :func:`parse_source`: the folder source (:class:`~evalkit.pretrain.video.VideoFolder` or
  :class:`FrameFolder`) a ``data=<path>`` string names.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Sequence

import numpy as np

from evalkit.errors import EvalkitError
from evalkit.pretrain.source_base import ClipReadError, FrameSource, _has_ext, _norm_exts, _reason, natural_key
from evalkit.pretrain.video import VIDEO_EXTS, VideoFolder

IMAGE_EXTS = ("jpg", "jpeg", "png")


class ArraySource(FrameSource):
    """Clips held in memory, such as episodes rendered from evalkit's expert demos.

    Args:
        clips: ``uint8 [T, H, W, 3]`` arrays (RGB). A clip with fewer than 2 frames is skipped and
            recorded in :attr:`skipped` as ``clip <position>``; the others keep their order.
        fps: Frame rate of every clip, or one per clip (same length as ``clips``).
        name: Names the source in messages.

    Raises:
        ValueError: an array that is not ``uint8 [T, H, W, 3]``, or a ``fps`` list of the wrong length.
        EvalkitError: no clip has 2 frames.
    """

    kind = "arrays"

    def __init__(self, clips: Sequence[np.ndarray], fps: float | Sequence[float] = 30.0, name: str = "arrays"):
        super().__init__()
        rates = [float(fps)] * len(clips) if np.isscalar(fps) else [float(f) for f in fps]  # type: ignore[union-attr]
        if len(rates) != len(clips):
            raise ValueError(f"ArraySource: {len(rates)} frame rates for {len(clips)} clips")
        self._clips: list[np.ndarray] = []
        keep_fps = []
        for k, (clip, rate) in enumerate(zip(clips, rates)):
            clip = np.asarray(clip)
            if clip.dtype != np.uint8 or clip.ndim != 4 or clip.shape[-1] != 3:
                raise ValueError(f"ArraySource: clip {k} is {clip.dtype} {list(clip.shape)}, "
                                 f"expected uint8 [T, H, W, 3]")
            if not rate > 0:
                raise ValueError(f"ArraySource: clip {k} has frame rate {rate}")
            if len(clip) < 2:
                self.skipped[f"clip {k}"] = f"fewer than 2 frames ({len(clip)})"
                continue
            self._clips.append(clip)
            self._names.append(f"clip {k}")
            keep_fps.append(rate)
        self._lengths = np.array([len(c) for c in self._clips], dtype=np.int64)
        self._fps = np.array(keep_fps, dtype=np.float64)
        self._finish_index("clips", name)

    def _read(self, i: int, want: list[int]) -> dict[int, np.ndarray]:
        clip = self._clips[i]
        return {t: clip[t] for t in want}


class FrameFolder(FrameSource):
    """Clips stored as folders of images: ``<root>/<video>/<frame>.jpg|png``.

    Every folder under ``root`` (at any depth) that directly holds image files is one clip; its
    frames are in natural sort order (``frame_2`` before ``frame_10``). At indexing, each image's
    header is opened (no decoding): an image that cannot be opened is skipped and recorded in
    :attr:`skipped`, the rest of its folder kept (its neighbours then lie one frame closer);
    a folder left with fewer than 2 images is skipped as a whole.

    Args:
        root: The folder.
        fps: Frame rate of the sequences (frame folders carry none).
        exts: Image file extensions.
        check_images: Open each image's header at indexing (cheap, one small read per image);
            ``False`` trusts the file names, and a bad image then fails its clip when read.

    Raises:
        EvalkitError: ``root`` is not a folder, or holds no usable frame folder.
    """

    kind = "frame folder"

    def __init__(self, root: str | os.PathLike, fps: float = 30.0, exts: Sequence[str] = IMAGE_EXTS,
                 check_images: bool = True):
        super().__init__()
        self.root = Path(root).expanduser()
        if not self.root.is_dir():
            raise EvalkitError(f"frame folder {self.root} does not exist or is not a folder")
        if not fps > 0:
            raise ValueError(f"FrameFolder: fps must be positive, got {fps}")
        exts = _norm_exts(exts)
        self._frames: list[list[str]] = []
        for folder, names in _image_folders(self.root, exts):
            paths = [os.path.join(folder, n) for n in sorted(names, key=natural_key)]
            if check_images:
                paths = [p for p in paths if self._image_ok(p)]
            if len(paths) < 2:
                self.skipped[folder] = f"fewer than 2 readable images ({len(paths)})"
                continue
            self._frames.append(paths)
            self._names.append(folder)
        self._lengths = np.array([len(p) for p in self._frames], dtype=np.int64)
        self._fps = np.full(len(self._frames), float(fps))
        if not self._names and not self.skipped:
            raise EvalkitError(f"no frame folders (images {', '.join('.' + e for e in exts)} in subfolders) "
                               f"under {self.root}")
        self._finish_index("images/folders", str(self.root))

    def _image_ok(self, path: str) -> bool:
        from PIL import Image

        try:
            with Image.open(path) as im:
                im.size  # noqa: B018 - the header is parsed on open
            return True
        except Exception as exc:  # PIL raises many types for bad files
            self.skipped[path] = _reason(exc)
            return False

    def frame_paths(self, i: int) -> list[str]:
        """The image files of clip ``i``, in frame order."""
        return list(self._frames[i])

    def _read(self, i: int, want: list[int]) -> dict[int, np.ndarray]:
        from PIL import Image

        out = {}
        for t in want:
            path = self._frames[i][t]
            try:
                with Image.open(path) as im:
                    out[t] = np.asarray(im.convert("RGB"))
            except Exception as exc:
                raise ClipReadError(f"{path}: {_reason(exc)}") from exc
        shapes = {a.shape for a in out.values()}
        if len(shapes) > 1:
            raise ClipReadError(f"{self._names[i]}: frames of different sizes {sorted(shapes)}")
        return out


def _image_folders(root: Path, exts: tuple[str, ...]) -> list[tuple[str, list[str]]]:
    """``(folder, image names)`` for every folder under ``root`` holding images, in natural order."""
    found = []
    for folder, dirs, files in os.walk(root):
        dirs.sort(key=natural_key)
        names = [f for f in files if _has_ext(f, exts)]
        if names:
            found.append((folder, names))
    found.sort(key=lambda item: natural_key(os.path.relpath(item[0], root)))
    return found


def parse_source(spec: str, fps: float = 30.0, exts: Sequence[str] = VIDEO_EXTS,
                 index_cache: str | os.PathLike | None = None, index_workers: int = 1) -> FrameSource:
    """The source a ``data=<path>`` string names: a folder of videos or a folder of frame folders.

    The folder is searched at any depth: if it holds any file with a video extension it is a
    :class:`VideoFolder`, else if some subfolder holds images it is a :class:`FrameFolder`.
    ``data=suite:<suite>[:<task>]`` is not handled here: the caller renders the suite's demo
    frames and builds an :class:`ArraySource`.

    Args:
        spec: The path (``~`` expanded).
        fps: Frame rate of frame folders (videos carry their own).
        exts: Video file extensions.
        index_cache: Passed to :class:`VideoFolder`.
        index_workers: Passed to :class:`VideoFolder`.

    Raises:
        EvalkitError: a one-line message naming the folder, when it does not exist, holds neither
            videos nor frame folders, or every video in it is unreadable.
    """
    root = Path(spec).expanduser()
    if not root.exists():
        raise EvalkitError(f"data={spec}: the folder {root} does not exist")
    if not root.is_dir():
        raise EvalkitError(f"data={spec}: {root} is not a folder (give a folder of videos or of frame folders)")
    exts = _norm_exts(exts)
    has_videos = has_frames = False
    for _folder, _dirs, files in os.walk(root):
        if any(_has_ext(f, exts) for f in files):
            has_videos = True
            break
        has_frames = has_frames or any(_has_ext(f, IMAGE_EXTS) for f in files)
    try:
        if has_videos:
            return VideoFolder(root, exts=exts, index_cache=index_cache, index_workers=index_workers)
        if has_frames:
            return FrameFolder(root, fps=fps)
    except EvalkitError as exc:
        raise EvalkitError(f"data={spec}: {exc}") from exc
    raise EvalkitError(f"data={spec}: the folder {root} holds neither videos ({', '.join('.' + e for e in exts)}) "
                       f"nor folders of frames ({', '.join('.' + e for e in IMAGE_EXTS)})")
