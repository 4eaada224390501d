"""The base of the clip sources: :class:`FrameSource` and what the sources share.

:class:`FrameSource` holds a source's clip names, lengths and frame rates, reads frames by index
through its subclass, and counts what is left out: files rejected while indexing and clips failed
later, in a mask shared with DataLoader workers. Also here: :class:`ClipReadError`,
:func:`natural_key`, file-extension matching and the reference frame rate ``BASE_FPS``.
"""

from __future__ import annotations

import abc
import logging
import math
import re
from typing import Any, Iterable, Sequence

import numpy as np
import torch

from evalkit.errors import EvalkitError

log = logging.getLogger(__name__)

BASE_FPS = 30.0  # the frame rate pair gaps are given at; a video stream without a rate is taken to run at it


class ClipReadError(EvalkitError):
    """The frames of one clip could not be read (a file that became unreadable after indexing)."""


def natural_key(name: str) -> list[Any]:
    """Sort key that orders embedded numbers by value: ``frame_2`` before ``frame_10``.

    Args:
        name: A file or folder name (or a relative path).

    Returns:
        A list alternating lower-cased text and integers, comparable between any two names.
    """
    return [int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", name)]


def _reason(exc: BaseException) -> str:
    """One line naming an exception: ``Type: message`` with whitespace collapsed."""
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _round_half_up(x: float) -> int:
    """``x`` rounded to the nearest integer, halves up (``round`` would round them to even)."""
    return int(math.floor(x + 0.5))


def _norm_exts(exts: Iterable[str]) -> tuple[str, ...]:
    return tuple(e.lower().lstrip(".") for e in exts)


def _has_ext(name: str, exts: tuple[str, ...]) -> bool:
    return name.rsplit(".", 1)[-1].lower() in exts if "." in name else False


def _shared_mask(n: int) -> torch.Tensor:
    """A ``uint8 [n]`` zero tensor in shared memory: writes in DataLoader workers reach the main process."""
    mask = torch.zeros(n, dtype=torch.uint8)
    try:
        mask.share_memory_()
    except (RuntimeError, OSError) as exc:  # no shared memory: failures then stay per process
        log.debug("shared memory unavailable (%s): clip failures are counted per process", exc)
    return mask


class FrameSource(abc.ABC):
    """What a source of clips provides; subclasses fill ``_names``, ``_lengths``, ``_fps``, ``skipped``.

    Corrupt input never stops a run and is never silent. What a subclass rejects while indexing
    is recorded in ``skipped`` (``{path: reason}``) and :meth:`_finish_index` logs one warning
    line giving the count. A clip that fails later, while its frames are decoded, is marked
    failed (:meth:`mark_failed`) in a mask shared with the DataLoader's worker processes, logged,
    and read no more; :attr:`skipped_count` counts both kinds, in the main process as in the workers.

    Attributes:
        skipped: ``{path or clip name: reason}`` for everything left out: whatever indexing
            rejected, and the clips that failed later in *this* process (a clip that fails in a
            DataLoader worker is recorded in that worker's copy; :attr:`skipped_count` sees it
            everywhere).
    """

    kind = "source"

    def __init__(self) -> None:
        self.skipped: dict[str, str] = {}
        self._names: list[str] = []
        self._lengths = np.zeros(0, dtype=np.int64)
        self._fps = np.zeros(0, dtype=np.float64)
        self._index_skipped = 0
        self._failed = torch.zeros(0, dtype=torch.uint8)

    def _finish_index(self, what: str, where: str) -> None:
        """Set up the failure mask, log the skipped count, refuse a source without a usable clip."""
        self._index_skipped = len(self.skipped)
        self._failed = _shared_mask(len(self._names))
        if self.skipped:
            first, reason = next(iter(self.skipped.items()))
            log.warning("%s: skipped %d unreadable %s (first: %s: %s); %d clips left, see .skipped",
                        where, len(self.skipped), what, first, reason, len(self._names))
        if not self._names:
            if self.skipped:
                first, reason = next(iter(self.skipped.items()))
                raise EvalkitError(f"no usable clip in {where}: all {len(self.skipped)} {what} are unreadable "
                                   f"(first: {first}: {reason})")
            raise EvalkitError(f"no usable clip in {where}")

    def __len__(self) -> int:
        """The number of clips."""
        return len(self._names)

    def clip_name(self, i: int) -> str:
        """The path (or name) of clip ``i``, for messages."""
        return self._names[i]

    def clip_length(self, i: int) -> int:
        """The number of frames of clip ``i``."""
        return int(self._lengths[i])

    def fps(self, i: int) -> float:
        """The frame rate of clip ``i``."""
        return float(self._fps[i])

    def frames(self, i: int, indices: Sequence[int]) -> np.ndarray:
        """Frames ``indices`` of clip ``i`` as ``uint8 [len(indices), H, W, 3]`` RGB, in the order asked.

        Raises:
            IndexError: an index outside ``[0, clip_length(i))``.
            ClipReadError: the clip cannot be read now.
        """
        want = [int(t) for t in indices]
        n = self.clip_length(i)
        if not want:
            raise ValueError("frames() needs at least one index")
        bad = [t for t in want if not 0 <= t < n]
        if bad:
            raise IndexError(f"frame {bad[0]} of clip {i} ({self.clip_name(i)}) out of range [0, {n})")
        got = self._read(i, sorted(set(want)))
        return np.stack([got[t] for t in want])

    @abc.abstractmethod
    def _read(self, i: int, want: list[int]) -> dict[int, np.ndarray]:
        """Frames ``want`` (sorted, distinct) of clip ``i``: ``{index: uint8 [H, W, 3]}``; each source reads its own."""

    # ---- failures found after indexing

    def is_failed(self, i: int) -> bool:
        """Whether clip ``i`` failed while being read (in this process or in a worker sharing the mask)."""
        return bool(self._failed[i]) if len(self._failed) else False

    def mark_failed(self, i: int, reason: str) -> None:
        """Record that clip ``i`` failed while being read: counted, logged, and not read again."""
        if self.is_failed(i):
            return
        if len(self._failed):
            self._failed[i] = 1
        self.skipped[self.clip_name(i)] = reason
        log.warning("%s: clip %s failed while decoding (%s); another clip is used, %d skipped in all",
                    self.kind, self.clip_name(i), reason, self.skipped_count)

    @property
    def failed_count(self) -> int:
        """Clips that failed after indexing (shared with DataLoader workers)."""
        return int(self._failed.sum()) if len(self._failed) else 0

    @property
    def skipped_count(self) -> int:
        """Everything left out: rejected at indexing plus clips failed later (in any worker)."""
        return self._index_skipped + self.failed_count

    def describe(self) -> str:
        """One line for the training log: kind, clip count, skipped count."""
        return f"{self.kind}: {len(self)} clips, {self.skipped_count} skipped"
