"""The label-propagation benchmarks, each read from its official folder layout.

One class per benchmark behind one interface (:class:`PropagationDataset`): the layout check (a
missing or misplaced folder is a one-line :class:`DatasetLayoutError` naming it), the videos of
a split, the frame geometry the network sees, the first frame's labels on the patch grid, and the
scores of a propagated video. Nothing outside this module branches on a dataset's name.

- **DAVIS-2017** (https://davischallenge.org/davis2017/code.html, "TrainVal - Images and
  Annotations (480p)"): ``JPEGImages/480p/<seq>/*.jpg``, ``Annotations/480p/<seq>/*.png`` (palette
  PNGs, 0 background, 1..n objects, 255 void), ``ImageSets/2017/<split>.txt``.
- **VIP** (Video Instance-level Parsing, https://github.com/HCPLab-SYSU/ATEN, the ``VIP_Fine``
  folder): ``Images/<video>/*.jpg``, ``Annotations/Category_ids/<video>/*.png`` (0 background and
  the 19 part classes), ``lists/<split>_videos.txt``.
- **JHMDB** (http://jhmdb.is.tue.mpg.de/): ``Rename_Images/<action>/<video>/*.png``,
  ``joint_positions/<action>/<video>/joint_positions.mat`` (``pos_img``: ``[2, 15, T]``, 1-based
  pixels), ``splits/<action>_test_split<k>.txt`` (``<video>.avi 1|2``; 2 = test).
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch
import torch.nn.functional as F

from evalkit.errors import EvalkitError, UnknownNameError
from evalkit.propagate import metrics
from evalkit.propagate.frames import one_hot, read_index_png, resize_nearest
from evalkit.propagate.keypoints import heat_maps, keypoints_from_maps
from evalkit.propagate.knn import to_label_map


class DatasetLayoutError(EvalkitError, FileNotFoundError):
    """A dataset folder that is missing or not in its official layout; the message names what is missing."""


@dataclass(frozen=True)
class FrameGeometry:
    """The size the network sees a frame at.

    Attributes:
        rule: ``short``: the shorter side becomes ``size[0]`` and the longer one is floored to a
            multiple of ``multiple`` (DINO's and RSP's ``read_frame``); ``long``: the same with the
            longer side (CropMAE's loaders for one size); ``exact``: ``size`` is ``(height, width)``.
        size: One side, or ``(height, width)`` for ``exact``.
        multiple: See ``rule``.
    """

    rule: str = "short"
    size: tuple[int, ...] = (480,)
    multiple: int = 64

    def check(self) -> "FrameGeometry":
        from evalkit.errors import ValueRangeError

        if self.rule not in ("short", "long", "exact"):
            raise UnknownNameError("frame.rule", self.rule, ("short", "long", "exact"))
        if len(self.size) != (2 if self.rule == "exact" else 1) or any(int(s) < 1 for s in self.size):
            raise ValueRangeError("frame.size", list(self.size), "[side] (rule short|long) or [height, width] "
                                  "(rule exact) of positive integers")
        if self.multiple < 1:
            raise ValueRangeError("frame.multiple", self.multiple, "an integer >= 1")
        return self

    def input_size(self, height: int, width: int) -> tuple[int, int]:
        """``(H, W)`` of a ``height x width`` frame."""
        if self.rule == "exact":
            return int(self.size[0]), int(self.size[1])
        s, m = int(self.size[0]), self.multiple
        short_is_h = height <= width
        fixed_is_h = short_is_h if self.rule == "short" else not short_is_h
        if fixed_is_h:
            return s, max(m, int((s * width / height) // m * m))
        return max(m, int((s * height / width) // m * m)), s

    def as_dict(self) -> dict[str, Any]:
        return {"rule": self.rule, "size": list(self.size), "multiple": self.multiple}


@dataclass
class Video:
    """One video: its frames, in order, and its annotations."""

    name: str
    frames: list[Path]
    annotations: list[Path | None] = field(default_factory=list)  # per frame (masks), None where absent
    keypoints: np.ndarray | None = None  # [2, J, T] 0-based pixels (JHMDB)


class PropagationDataset(abc.ABC):
    """A label-propagation benchmark read from its official layout (see the module docstring)."""

    name: ClassVar[str]
    title: ClassVar[str]
    homepage: ClassVar[str]
    layout: ClassVar[str]
    metrics: ClassVar[tuple[str, ...]]
    primary: ClassVar[str]
    geometry: ClassVar[FrameGeometry]
    default_split: ClassVar[str] = "val"
    norm_mask: ClassVar[bool] = False

    def __init__(self, root: str | Path, split: str | None = None):
        self.root = Path(root).expanduser()
        self.split = str(split or self.default_split)
        self._check_root()

    # ---- the layout ---------------------------------------------------------------------------

    def _missing(self, what: str) -> DatasetLayoutError:
        return DatasetLayoutError(f"{self.title} at {self.root}: {what} (expected {self.layout}; "
                                  f"get it from {self.homepage}; docs/label-propagation.md)")

    def _need(self, *parts: str, kind: str = "folder") -> Path:
        p = self.root.joinpath(*parts)
        if not (p.is_dir() if kind == "folder" else p.is_file()):
            raise self._missing(f"no {kind} {'/'.join(parts)}")
        return p

    def _check_root(self) -> None:
        if not self.root.is_dir():
            raise self._missing("the folder does not exist")

    @abc.abstractmethod
    def videos(self) -> list[Video]:
        """The videos of the split, each checked for frames and first-frame labels."""

    # ---- labels and scores --------------------------------------------------------------------

    @abc.abstractmethod
    def first_labels(self, video: Video, frame_size: tuple[int, int], input_size: tuple[int, int],
                     grid: tuple[int, int]) -> torch.Tensor:
        """``float [C, h, w]``: the first frame's labels on the patch grid."""

    @abc.abstractmethod
    def score(self, video: Video, soft: torch.Tensor, frame_size: tuple[int, int],
              input_size: tuple[int, int]) -> dict[str, Any]:
        """What :meth:`summarise` needs of one video, from its soft labels ``[T, C, h, w]``."""

    @abc.abstractmethod
    def summarise(self, scores: list[dict[str, Any]]) -> dict[str, float]:
        """The dataset's metrics (percent) over the videos' :meth:`score` results."""


DATASETS: dict[str, type[PropagationDataset]] = {}
"""``dataset=<name>``: the registered benchmarks."""


def register_dataset(cls: type[PropagationDataset]) -> type[PropagationDataset]:
    """Class decorator: ``dataset=<cls.name>`` builds ``cls``."""
    DATASETS[cls.name] = cls
    return cls


def make_dataset(name: str, root: str | Path, split: str | None = None) -> PropagationDataset:
    """The benchmark ``name`` at ``root``, its layout checked.

    Raises:
        UnknownNameError: an unknown name; DatasetLayoutError: a missing or wrongly laid-out folder.
    """
    if name not in DATASETS:
        raise UnknownNameError("dataset", name, sorted(DATASETS))
    return DATASETS[name](root, split)


def _read_list(path: Path) -> list[str]:
    return [ln.strip() for ln in path.read_text().splitlines() if ln.strip() and not ln.startswith("#")]


def _mask_videos(ds: PropagationDataset, names: list[str], frame_dir: Path, label_dir: Path, frame_ext: str,
                 what: str) -> list[Video]:
    """Videos whose frames are ``<frame_dir>/<name>/*<ext>`` and masks ``<label_dir>/<name>/<stem>.png``."""
    out = []
    for name in names:
        folder = frame_dir / name
        frames = sorted(folder.glob(f"*{frame_ext}"))
        if not frames:
            raise ds._missing(f"no {frame_ext} frames in {folder.relative_to(ds.root)} ({what} lists {name})")
        labels = [label_dir / name / f"{f.stem}.png" for f in frames]
        if not labels[0].is_file():
            raise ds._missing(f"no first-frame annotation {labels[0].relative_to(ds.root)}")
        out.append(Video(name, frames, [p if p.is_file() else None for p in labels]))
    return out


@register_dataset
class DavisDataset(PropagationDataset):
    """DAVIS-2017 semi-supervised video object segmentation: J and F as the official evaluation."""

    name = "davis"
    title = "DAVIS-2017"
    homepage = "https://davischallenge.org/davis2017/code.html"
    layout = "JPEGImages/480p/<seq>/*.jpg, Annotations/480p/<seq>/*.png, ImageSets/2017/<split>.txt"
    metrics = ("jf_mean", "j_mean", "f_mean")
    primary = "jf_mean"
    geometry = FrameGeometry("short", (480,), 64)  # DINO / RSP read_frame: 480 x floor64(854) = 480x832
    norm_mask = True  # DINO's norm_mask before the argmax

    def videos(self) -> list[Video]:
        listing = self._need("ImageSets", "2017", f"{self.split}.txt", kind="file")
        frames, labels = self._need("JPEGImages", "480p"), self._need("Annotations", "480p")
        names = _read_list(listing)
        if not names:
            raise self._missing(f"ImageSets/2017/{self.split}.txt lists no sequence")
        return _mask_videos(self, names, frames, labels, ".jpg", f"ImageSets/2017/{self.split}.txt")

    @staticmethod
    def _gt(path: Path) -> np.ndarray:
        lab = read_index_png(path)
        lab[lab == 255] = 0  # void pixels count as background in the semi-supervised evaluation
        return lab

    def first_labels(self, video, frame_size, input_size, grid):
        lab = self._gt(video.annotations[0])
        small = resize_nearest(lab, grid)  # DINO read_seg: the annotation resized to the grid, nearest
        return one_hot(small, int(lab.max()) + 1)

    def score(self, video, soft, frame_size, input_size):
        first = self._gt(video.annotations[0])
        n_obj = int(first.max())
        idx = [t for t in range(1, len(video.frames) - 1) if video.annotations[t] is not None]  # first, last out
        gt = np.stack([self._gt(video.annotations[t]) for t in idx]) if idx else np.zeros((0, *frame_size), int)
        pred = np.stack([to_label_map(soft[t], input_size, frame_size, self.norm_mask).numpy() for t in idx]) \
            if idx else np.zeros_like(gt)
        js, fs = metrics.davis_object_scores(gt, pred, n_obj)
        return {"video": video.name, "objects": n_obj, "frames": len(idx), "j": js, "f": fs}

    def summarise(self, scores):
        js = [v for s in scores for v in s["j"]]
        fs = [v for s in scores for v in s["f"]]
        return metrics.davis_summary(js, fs)


VIP_CLASSES = ("background", "hat", "hair", "sun-glasses", "upper-clothes", "dress", "coat", "socks", "pants",
               "gloves", "scarf", "skirt", "torso-skin", "face", "right-arm", "left-arm", "right-leg", "left-leg",
               "right-shoe", "left-shoe")
"""VIP's 20 category ids in order (CropMAE ``eval_vip.py``)."""


@register_dataset
class VipDataset(PropagationDataset):
    """VIP video part segmentation: mIoU over the 20 categories (19 parts and background)."""

    name = "vip"
    title = "VIP"
    homepage = "https://github.com/HCPLab-SYSU/ATEN (VIP_Fine)"
    layout = "Images/<video>/*.jpg, Annotations/Category_ids/<video>/*.png, lists/<split>_videos.txt"
    metrics = ("miou",)
    primary = "miou"
    geometry = FrameGeometry("long", (880,), 64)  # CropMAE util.py --vip_crop_size [880], vos.py's one-size rule

    def videos(self) -> list[Video]:
        listing = self._need("lists", f"{self.split}_videos.txt", kind="file")
        frames, labels = self._need("Images"), self._need("Annotations", "Category_ids")
        names = [n.split()[0].rstrip("/").split("/")[-1] for n in _read_list(listing)]
        if not names:
            raise self._missing(f"lists/{self.split}_videos.txt lists no video")
        return _mask_videos(self, names, frames, labels, ".jpg", f"lists/{self.split}_videos.txt")

    def first_labels(self, video, frame_size, input_size, grid):
        lab = read_index_png(video.annotations[0])
        onehot = one_hot(lab, len(VIP_CLASSES))  # CropMAE vos.py: one-hot, then bilinear to the grid
        return F.interpolate(onehot[None], size=grid, mode="bilinear", align_corners=False)[0]

    def score(self, video, soft, frame_size, input_size):
        n = len(VIP_CLASSES)
        hist = np.zeros((n, n), np.int64)
        frames = 0
        for t, ann in enumerate(video.annotations):  # every annotated frame, the first included (eval_vip.py)
            if ann is None:
                continue
            gt = read_index_png(ann)
            pred = to_label_map(soft[t], input_size, tuple(gt.shape), self.norm_mask).numpy()
            hist += metrics.confusion(gt, pred, n)
            frames += 1
        return {"video": video.name, "frames": frames, "hist": hist.tolist()}

    def summarise(self, scores):
        hist = np.sum([np.asarray(s["hist"], np.int64) for s in scores], axis=0)
        return {"miou": metrics.mean_iou(hist)}


@register_dataset
class JhmdbDataset(PropagationDataset):
    """JHMDB pose tracking: the 15 joints propagated as heat maps; PCK@0.1 and @0.2 of the person's size."""

    name = "jhmdb"
    title = "JHMDB"
    homepage = "http://jhmdb.is.tue.mpg.de/"
    layout = ("Rename_Images/<action>/<video>/*.png, joint_positions/<action>/<video>/joint_positions.mat, "
              "splits/<action>_test_split<k>.txt")
    metrics = ("pck@0.1", "pck@0.2")
    primary = "pck@0.1"
    geometry = FrameGeometry("exact", (320, 320), 64)  # CropMAE util.py --jhmdb_crop_size [320, 320]
    default_split = "1"

    def videos(self) -> list[Video]:
        from scipy.io import loadmat

        frames_dir, joints_dir = self._need("Rename_Images"), self._need("joint_positions")
        splits = sorted(self._need("splits").glob(f"*_test_split{self.split}.txt"))
        if not splits:
            raise self._missing(f"no splits/<action>_test_split{self.split}.txt")
        out = []
        for sp in splits:
            action = sp.name[: -len(f"_test_split{self.split}.txt")]
            for line in _read_list(sp):
                parts = line.split()
                if len(parts) < 2 or parts[1] != "2":  # 1: train, 2: test
                    continue
                name = Path(parts[0]).stem
                frames = sorted((frames_dir / action / name).glob("*.png"))
                if not frames:
                    raise self._missing(f"no .png frames in Rename_Images/{action}/{name} ({sp.name} lists it)")
                mat = joints_dir / action / name / "joint_positions.mat"
                if not mat.is_file():
                    raise self._missing(f"no joint_positions/{action}/{name}/joint_positions.mat")
                pos = np.asarray(loadmat(str(mat))["pos_img"], np.float64) - 1.0  # 1-based (MATLAB) -> 0-based
                if pos.ndim != 3 or pos.shape[0] != 2:
                    raise EvalkitError(f"{mat}: pos_img has shape {pos.shape}, expected [2, joints, frames]")
                t = min(len(frames), pos.shape[2])
                out.append(Video(f"{action}/{name}", frames[:t], keypoints=pos[:, :, :t]))
        if not out:
            raise self._missing(f"splits/*_test_split{self.split}.txt list no test video (label 2)")
        return out

    @staticmethod
    def _to_grid(points: np.ndarray, frame_size: tuple[int, int], grid: tuple[int, int]) -> np.ndarray:
        scale = np.array([grid[1] / frame_size[1], grid[0] / frame_size[0]])[:, None]
        return points * scale

    def first_labels(self, video, frame_size, input_size, grid):
        return heat_maps(self._to_grid(video.keypoints[:, :, 0], frame_size, grid), grid)

    def score(self, video, soft, frame_size, input_size):
        grid = tuple(soft.shape[-2:])
        t_len = soft.shape[0]
        pred = np.zeros_like(video.keypoints)
        valid = np.ones(video.keypoints.shape[1:], bool)
        for t in range(t_len):
            xy, ok = keypoints_from_maps(soft[t, 1:])
            pred[:, :, t] = xy * np.array([frame_size[1] / grid[1], frame_size[0] / grid[0]])[:, None]
            valid[:, t] = ok
        return {"video": video.name, "frames": t_len - 1,
                "distances": metrics.normalised_distances(video.keypoints, pred, valid)}

    def summarise(self, scores):
        n_joints = max(len(s["distances"]) for s in scores)
        per_joint = [[d for s in scores if j < len(s["distances"]) for d in s["distances"][j]]
                     for j in range(n_joints)]
        return metrics.pck(per_joint, (0.1, 0.2))


def dataset_names() -> list[str]:
    return sorted(DATASETS)

