"""Frame pairs for ToBo, MAE and SiamMAE pretraining: the pair sampler, the shared augmentation, the Dataset.

- :class:`PairSampler`: the gap between the two frames is uniform in ``[gap_min, gap_max]`` frames
  at 30 fps (ToBo: [4, 96]; its released code draws from [1, 96]), converted to the clip's own
  rate and clipped to its length; the ToBo ablations "multiple source frames" (``reference_frames``
  evenly spaced frames before the target) and "no temporal difference" (the target is its own
  reference) are its options;
- :class:`PairAugment` (with :class:`CropBox`): one RandomResizedCrop box and one horizontal flip
  shared by both frames of a pair, then ImageNet mean/std normalisation;
- :class:`FramePairs`: the ``torch.utils.data.Dataset`` the training loop reads: ``repeats`` pairs
  of one clip per item ("repeated sampling", which amortises the decoding), every draw seeded by
  ``(seed, epoch, index)`` so a resumed run sees the samples the interrupted one would have seen.

The sources of clips live in :mod:`evalkit.pretrain.source_base` (the base),
:mod:`evalkit.pretrain.sources` (:class:`ArraySource`, :class:`FrameFolder`, :func:`parse_source`)
and :mod:`evalkit.pretrain.video` (:class:`VideoFolder`); their public names are re-exported here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch
import torch.nn.functional as F
from torch.utils.data import Dataset

from evalkit.backbones.base import IMAGENET_MEAN, IMAGENET_STD
from evalkit.errors import EvalkitError
from evalkit.pretrain.source_base import BASE_FPS, ClipReadError, FrameSource, _round_half_up, natural_key
from evalkit.pretrain.sources import IMAGE_EXTS, ArraySource, FrameFolder, parse_source
from evalkit.pretrain.video import VIDEO_EXTS, VideoFolder

__all__ = [
    "ArraySource", "BASE_FPS", "ClipReadError", "CropBox", "FrameFolder", "FramePairs", "FrameSource",
    "IMAGE_EXTS", "PairAugment", "PairSampler", "VIDEO_EXTS", "VideoFolder", "natural_key", "parse_source",
]


# --------------------------------------------------------------------------------------- sampling


@dataclass(frozen=True)
class PairSampler:
    """Draws (reference, target) frame indices of one clip, the target a random gap later.

    The gap is uniform over ``[gap_min, gap_max]`` given in frames at ``base_fps`` (30), converted
    to the clip's rate: ``round(gap * fps / 30)``, at least 1, and at most ``length - 1``. A clip
    shorter than ``gap_min + 1`` (converted) frames uses the largest gap that fits. The reference
    is then uniform over the ``length - gap`` positions that leave room for it.

    :meth:`sample_frames` also draws the paper's ablations. With ``reference_frames`` F > 1 ("we
    randomly sample four source frames"; the paper gives no spacing) the F references and the
    target are evenly spaced, ``t, t + s, ..., t + F s``, as the released code's
    ``util/kinetics_mfmae.py`` spaces its frames: the span ``F s`` from the first reference to the
    target is the gap above, so the stride ``s`` is uniform over ``[ceil(lo / F), hi // F]`` (at
    least 1); F = 1 is exactly :meth:`sample`. With ``temporal_difference=False`` ("the same frame
    for both source and target scenes") the target is its own reference, uniform over the clip.

    Attributes:
        gap_min: Smallest gap at 30 fps (ToBo's paper: 4; its released code: 1).
        gap_max: Largest gap at 30 fps (96; the paper's ablation: 48, 96, 144).
        base_fps: The frame rate the gaps are given at.
        reference_frames: References before the target (the paper's multi-frame ablation: 4).
        temporal_difference: False: the target frame is also the reference (gaps unused).
    """

    gap_min: int = 4
    gap_max: int = 96
    base_fps: float = BASE_FPS
    reference_frames: int = 1
    temporal_difference: bool = True

    def __post_init__(self) -> None:
        if not 1 <= self.gap_min <= self.gap_max:
            raise ValueError(f"need 1 <= gap_min <= gap_max, got gap_min={self.gap_min}, gap_max={self.gap_max}")
        if self.reference_frames < 1:
            raise ValueError(f"reference_frames must be at least 1, got {self.reference_frames}")
        if not self.temporal_difference and self.reference_frames > 1:
            raise ValueError("temporal_difference=False makes the target its own reference; "
                             "it takes reference_frames=1")

    def gap_range(self, length: int, fps: float) -> tuple[int, int]:
        """The smallest and largest gap (in the clip's frames) for a clip of ``length`` frames at ``fps``."""
        if length < 2:
            raise ValueError(f"a clip needs at least 2 frames for a pair, got {length}")
        lo = max(1, _round_half_up(self.gap_min * fps / self.base_fps))
        hi = max(lo, _round_half_up(self.gap_max * fps / self.base_fps))
        hi = min(hi, length - 1)
        return min(lo, hi), hi

    def sample(self, length: int, fps: float, rng: np.random.Generator) -> tuple[int, int]:
        """``(reference, target)`` indices, ``target - reference`` the gap."""
        lo, hi = self.gap_range(length, fps)
        gap = int(rng.integers(lo, hi + 1))
        ref = int(rng.integers(0, length - gap))
        return ref, ref + gap

    def sample_frames(self, length: int, fps: float, rng: np.random.Generator) -> list[int]:
        """The ``reference_frames`` reference indices, then the target's (see the class docstring).

        Raises:
            ClipReadError: the clip has fewer than ``reference_frames + 1`` frames (skipped, counted).
        """
        f = self.reference_frames
        if not self.temporal_difference:
            t = int(rng.integers(0, length))
            return [t, t]
        if f == 1:
            return list(self.sample(length, fps, rng))
        if length < f + 1:
            raise ClipReadError(f"{length} frames, fewer than reference_frames + 1 = {f + 1}")
        lo, hi = self.gap_range(length, fps)
        s_hi = max(1, hi // f)
        s_lo = min(max(1, -(-lo // f)), s_hi)
        stride = int(rng.integers(s_lo, s_hi + 1))
        first = int(rng.integers(0, length - f * stride))
        return [first + j * stride for j in range(f + 1)]


class CropBox(NamedTuple):
    """One RandomResizedCrop box (pixels of the source frame) and whether to flip."""

    top: int
    left: int
    height: int
    width: int
    flip: bool


@dataclass(frozen=True)
class PairAugment:
    """The augmentation shared by the frames of a pair: one RandomResizedCrop box, one flip.

    The box is drawn as ``torchvision.transforms.RandomResizedCrop.get_params`` draws it (ten
    tries of an area fraction uniform in ``scale`` and a log-uniform aspect ratio in ``ratio``,
    else the largest central crop within ``ratio``), from a numpy ``Generator``; the crop is
    resized to ``input_size`` square with antialiased ``interpolation`` (bicubic by default,
    MAE's and ToBo's ``interpolation=3``; values clamped to [0, 255]), flipped horizontally with
    probability ``flip_p``, scaled to [0, 1] and normalised with ImageNet mean/std.

    Attributes:
        input_size: Side of the output.
        scale: Range of the crop's area as a fraction of the frame's.
        ratio: Range of the crop's width / height.
        flip_p: Probability of the horizontal flip.
        interpolation: ``"bicubic"`` or ``"bilinear"``.
        mean: Per-channel mean (after scaling to [0, 1]).
        std: Per-channel standard deviation.
    """

    input_size: int = 224
    scale: tuple[float, float] = (0.5, 1.0)
    ratio: tuple[float, float] = (3 / 4, 4 / 3)
    flip_p: float = 0.5
    interpolation: str = "bicubic"
    mean: tuple[float, float, float] = IMAGENET_MEAN
    std: tuple[float, float, float] = IMAGENET_STD

    def __post_init__(self) -> None:
        if self.interpolation not in ("bicubic", "bilinear"):
            raise ValueError(f"interpolation must be 'bicubic' or 'bilinear', got {self.interpolation!r}")
        if not 0 < self.scale[0] <= self.scale[1] <= 1:
            raise ValueError(f"scale must satisfy 0 < min <= max <= 1, got {self.scale}")
        if not 0 < self.ratio[0] <= self.ratio[1]:
            raise ValueError(f"ratio must satisfy 0 < min <= max, got {self.ratio}")
        if self.input_size < 1:
            raise ValueError(f"input_size must be positive, got {self.input_size}")

    def params(self, height: int, width: int, rng: np.random.Generator) -> CropBox:
        """Draw a crop box for a ``height x width`` frame, and the flip."""
        area = height * width
        log_ratio = (math.log(self.ratio[0]), math.log(self.ratio[1]))
        box = None
        for _ in range(10):
            target_area = area * rng.uniform(self.scale[0], self.scale[1])
            aspect = math.exp(rng.uniform(log_ratio[0], log_ratio[1]))
            w = int(round(math.sqrt(target_area * aspect)))
            h = int(round(math.sqrt(target_area / aspect)))
            if 0 < w <= width and 0 < h <= height:
                top = int(rng.integers(0, height - h + 1))
                left = int(rng.integers(0, width - w + 1))
                box = (top, left, h, w)
                break
        if box is None:  # torchvision's fallback: the central crop closest to the frame within ratio
            in_ratio = width / height
            if in_ratio < self.ratio[0]:
                w, h = width, int(round(width / self.ratio[0]))
            elif in_ratio > self.ratio[1]:
                h, w = height, int(round(height * self.ratio[1]))
            else:
                w, h = width, height
            box = ((height - h) // 2, (width - w) // 2, h, w)
        flip = bool(rng.random() < self.flip_p)
        return CropBox(*box, flip)

    def apply(self, frames: np.ndarray, box: CropBox) -> torch.Tensor:
        """Crop, resize, flip and normalise ``uint8 [N, H, W, 3]`` frames into ``float32 [N, 3, S, S]``."""
        crop = frames[:, box.top:box.top + box.height, box.left:box.left + box.width]
        x = torch.from_numpy(np.ascontiguousarray(crop)).permute(0, 3, 1, 2).float()
        size = (self.input_size, self.input_size)
        if tuple(x.shape[-2:]) != size:
            x = F.interpolate(x, size=size, mode=self.interpolation, align_corners=False, antialias=True)
            x = x.clamp_(0.0, 255.0)
        if box.flip:
            x = x.flip(-1)
        mean = torch.tensor(self.mean, dtype=torch.float32).view(1, 3, 1, 1) * 255.0
        std = torch.tensor(self.std, dtype=torch.float32).view(1, 3, 1, 1) * 255.0
        return ((x - mean) / std).contiguous()

    def __call__(self, frames: np.ndarray, rng: np.random.Generator) -> torch.Tensor:
        """Draw one box and flip for all of ``frames`` (``uint8 [N, H, W, 3]``) and apply it."""
        return self.apply(frames, self.params(frames.shape[1], frames.shape[2], rng))


# --------------------------------------------------------------------------------------- the dataset


class FramePairs(Dataset):
    """``repeats`` (reference, target) pairs of one clip per item, for ToBo, MAE and SiamMAE pretraining.

    Item ``i`` reads clip ``i`` (with ``epoch_length=None``; else the items walk through the clips
    in a fresh seeded permutation for each pass over them, continuing from epoch to epoch), draws
    ``repeats`` pairs of times with :class:`PairSampler`, decodes the frames once, and gives each
    pair its own crop and flip (shared by its two frames) with :class:`PairAugment`. Everything is
    drawn from ``numpy.random.default_rng([seed, epoch, i, attempt])``: the same seed, epoch and
    index give the same tensors in any process, whatever ``num_workers`` or the sampler. A clip that
    fails to decode is counted (:attr:`skipped_count`) and replaced by a clip drawn from the
    generator of the next attempt.

    The dataset pickles (a DataLoader with ``num_workers > 0``, fork or spawn); video containers
    are opened inside the worker that reads them. Shard across ranks with
    ``torch.utils.data.DistributedSampler``. The epoch lives in shared memory, so
    :meth:`set_epoch` reaches ``persistent_workers`` too.

    Args:
        source: The clips.
        input_size: Side of the square output.
        repeats: Pairs per item (repeated sampling).
        gap_min: Smallest gap at 30 fps.
        gap_max: Largest gap at 30 fps.
        scale: RandomResizedCrop area range.
        seed: Seed (a non-negative integer).
        epoch_length: Items per epoch; ``None`` is one item per clip.
        ratio: RandomResizedCrop aspect ratio range.
        interpolation: ``"bicubic"`` or ``"bilinear"``.
        flip_p: Probability of the shared horizontal flip.
        max_attempts: Clips tried for one item before giving up.
        reference_frames: References per pair (:class:`PairSampler`); 1 is a pair.
        temporal_difference: False: each pair's reference is its target frame.

    Each item is ``{"reference": float32 [repeats, 3, S, S], "target": float32 [repeats, 3, S, S]}``
    (``S = input_size``); ``target[k]`` lies a gap after ``reference[k]`` in the same clip. With
    ``reference_frames`` F > 1, ``reference`` is ``[repeats, F, 3, S, S]``, the frames in time
    order, all F + 1 frames of a pair under one crop and flip.
    """

    def __init__(self, source: FrameSource, input_size: int = 224, repeats: int = 2, gap_min: int = 4,
                 gap_max: int = 96, scale: tuple[float, float] = (0.5, 1.0), seed: int = 0,
                 epoch_length: int | None = None, *, ratio: tuple[float, float] = (3 / 4, 4 / 3),
                 interpolation: str = "bicubic", flip_p: float = 0.5, max_attempts: int = 20,
                 reference_frames: int = 1, temporal_difference: bool = True):
        if len(source) == 0:
            raise EvalkitError(f"{source.describe()}: no clip to sample pairs from")
        if repeats < 1:
            raise ValueError(f"repeats must be at least 1, got {repeats}")
        if int(seed) < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed}")
        if epoch_length is not None and epoch_length < 1:
            raise ValueError(f"epoch_length must be positive or None, got {epoch_length}")
        self.source = source
        self.repeats = int(repeats)
        self.seed = int(seed)
        self.epoch_length = None if epoch_length is None else int(epoch_length)
        self.max_attempts = int(max_attempts)
        self.pair_sampler = PairSampler(gap_min, gap_max, reference_frames=int(reference_frames),
                                        temporal_difference=bool(temporal_difference))
        self.augment = PairAugment(input_size, tuple(scale), tuple(ratio), flip_p, interpolation)
        self._epoch = torch.zeros(1, dtype=torch.int64)
        try:
            self._epoch.share_memory_()
        except (RuntimeError, OSError):
            pass
        self._perms: dict[int, np.ndarray] = {}

    def __len__(self) -> int:
        return self.epoch_length if self.epoch_length is not None else len(self.source)

    @property
    def epoch(self) -> int:
        """The epoch the items are drawn for."""
        return int(self._epoch[0])

    def set_epoch(self, epoch: int) -> None:
        """Draw the items of ``epoch`` (a non-negative integer) from now on, in every worker."""
        if int(epoch) < 0:
            raise ValueError(f"epoch must be non-negative, got {epoch}")
        self._epoch[0] = int(epoch)

    @property
    def skipped_count(self) -> int:
        """Clips and files left out: at indexing, and those failed while decoding (in any worker)."""
        return self.source.skipped_count

    def clip_index(self, i: int, epoch: int | None = None) -> int:
        """The clip item ``i`` reads first in ``epoch`` (the current one by default)."""
        if self.epoch_length is None:
            return int(i)
        epoch = self.epoch if epoch is None else int(epoch)
        cycle, pos = divmod(epoch * self.epoch_length + int(i), len(self.source))
        perm = self._perms.get(cycle)
        if perm is None:
            perm = np.random.default_rng([self.seed, cycle, 0xC11]).permutation(len(self.source))
            if len(self._perms) >= 2:
                self._perms.clear()
            self._perms[cycle] = perm
        return int(perm[pos])

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        i = int(i)
        if not 0 <= i < len(self):
            raise IndexError(f"item {i} out of range [0, {len(self)})")
        epoch = self.epoch
        n = len(self.source)
        for attempt in range(self.max_attempts):
            rng = np.random.default_rng([self.seed, epoch, i, attempt])
            clip = self.clip_index(i, epoch) if attempt == 0 else int(rng.integers(n))
            if self.source.is_failed(clip):
                continue
            try:
                return self._pairs(clip, rng)
            except ClipReadError as exc:
                self.source.mark_failed(clip, str(exc))
            if self.source.failed_count >= n:
                break
        raise EvalkitError(f"{self.source.describe()}: item {i} found no readable clip in {self.max_attempts} "
                           f"attempts; see the skipped clips in the log")

    def _pairs(self, clip: int, rng: np.random.Generator) -> dict[str, torch.Tensor]:
        length, fps = self.source.clip_length(clip), self.source.fps(clip)
        times = [self.pair_sampler.sample_frames(length, fps, rng) for _ in range(self.repeats)]
        per = len(times[0])  # the references, then the target
        frames = self.source.frames(clip, [t for ts in times for t in ts])
        out = [self.augment(frames[k * per:(k + 1) * per], rng) for k in range(self.repeats)]
        refs = [o[0] if per == 2 else o[:-1] for o in out]
        return {"reference": torch.stack(refs), "target": torch.stack([o[-1] for o in out])}
