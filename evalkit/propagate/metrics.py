"""The label-propagation metrics: DAVIS J and F, VIP mIoU, JHMDB PCK.

- **J** (region similarity): the IoU of a predicted and an annotated object mask; 1 when both are
  empty (davisvideochallenge/davis2017-evaluation ``davis2017/metrics.py``, ``db_eval_iou``).
- **F** (boundary F-measure): one-pixel boundaries of both masks, each matched within a disk of
  ``ceil(0.008 * image diagonal)`` pixels of the other's, precision and recall of the matches and
  their harmonic mean (``f_measure``, ``bound_th=0.008``; ``_seg2bmap``'s boundary map). Empty
  boundaries on both sides: 1; on one side: 0.
- **mIoU** (VIP): IoU per class from the confusion matrix summed over every evaluated frame, mean
  over the classes that occur (NaN classes skipped), as CropMAE's ``eval_vip.py``.
- **PCK@a** (JHMDB): a joint is correct when its distance to the annotation is at most ``a`` times
  the person's size, ``0.6 * ||max - min||`` of the annotated joints of that frame; PCK per joint,
  then the mean over joints, as CropMAE's ``eval_pck.py``.

All are written here from those definitions (numpy and scipy; no OpenCV or scikit-image).
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
from scipy import ndimage

BOUNDARY_TH = 0.008
"""The boundary tolerance of the official DAVIS evaluation, as a fraction of the image diagonal."""


def region_iou(gt: np.ndarray, pred: np.ndarray) -> float:
    """J of two binary masks ``[H, W]``: intersection over union; 1 when both are empty."""
    gt, pred = gt.astype(bool), pred.astype(bool)
    if gt.shape != pred.shape:
        raise ValueError(f"mask shapes differ: {gt.shape} and {pred.shape}")
    union = np.logical_or(gt, pred).sum()
    return 1.0 if union == 0 else float(np.logical_and(gt, pred).sum() / union)


def boundary_map(mask: np.ndarray) -> np.ndarray:
    """One-pixel boundary of a binary mask: pixels that differ from their right, lower or lower-right
    neighbour (the last row and column compare along the border only; the corner is never set)."""
    seg = mask.astype(bool)
    right = np.zeros_like(seg)
    down = np.zeros_like(seg)
    diag = np.zeros_like(seg)
    right[:, :-1] = seg[:, 1:]
    down[:-1, :] = seg[1:, :]
    diag[:-1, :-1] = seg[1:, 1:]
    b = (seg ^ right) | (seg ^ down) | (seg ^ diag)
    b[-1, :] = seg[-1, :] ^ right[-1, :]
    b[:, -1] = seg[:, -1] ^ down[:, -1]
    b[-1, -1] = False
    return b


def disk(radius: int) -> np.ndarray:
    """The structuring element ``x^2 + y^2 <= radius^2`` of side ``2 * radius + 1``."""
    r = int(radius)
    y, x = np.mgrid[-r : r + 1, -r : r + 1]
    return (x * x + y * y) <= r * r


def within(points: np.ndarray, radius: int) -> np.ndarray:
    """Pixels at Euclidean distance <= ``radius`` from a set pixel of ``points``: the dilation of ``points``
    by :func:`disk` (``radius``), computed with a distance transform."""
    if not points.any():
        return np.zeros_like(points, bool)
    return ndimage.distance_transform_edt(~points) <= radius


def boundary_tolerance(shape: Sequence[int], bound_th: float = BOUNDARY_TH) -> int:
    """The match distance in pixels: ``bound_th`` itself when >= 1, else ``ceil(bound_th * diagonal)``."""
    return int(bound_th) if bound_th >= 1 else int(math.ceil(bound_th * math.hypot(*shape[:2])))


def boundary_f(gt: np.ndarray, pred: np.ndarray, bound_th: float = BOUNDARY_TH) -> float:
    """F of two binary masks ``[H, W]`` (see the module docstring)."""
    if gt.shape != pred.shape:
        raise ValueError(f"mask shapes differ: {gt.shape} and {pred.shape}")
    fg, gb = boundary_map(pred), boundary_map(gt)
    n_fg, n_gt = int(fg.sum()), int(gb.sum())
    if n_fg == 0 and n_gt == 0:
        return 1.0
    if n_fg == 0 or n_gt == 0:
        return 0.0
    r = boundary_tolerance(gt.shape, bound_th)
    ys, xs = np.nonzero(fg | gb)  # only the boundaries' box (plus the tolerance) can match
    y0, y1 = max(ys.min() - r, 0), min(ys.max() + r + 1, fg.shape[0])
    x0, x1 = max(xs.min() - r, 0), min(xs.max() + r + 1, fg.shape[1])
    fg, gb = fg[y0:y1, x0:x1], gb[y0:y1, x0:x1]
    precision = float((fg & within(gb, r)).sum()) / n_fg
    recall = float((gb & within(fg, r)).sum()) / n_gt
    return 0.0 if precision + recall == 0 else 2 * precision * recall / (precision + recall)


def davis_object_scores(gt: np.ndarray, pred: np.ndarray, n_objects: int) -> tuple[list[float], list[float]]:
    """Per object ``1..n_objects``, the mean J and mean F over the frames of ``gt``/``pred``
    (``int [T, H, W]`` label maps, the frames to evaluate already selected)."""
    js, fs = [], []
    for obj in range(1, n_objects + 1):
        j = [region_iou(g == obj, p == obj) for g, p in zip(gt, pred)]
        f = [boundary_f(g == obj, p == obj) for g, p in zip(gt, pred)]
        js.append(float(np.mean(j)) if j else float("nan"))
        fs.append(float(np.mean(f)) if f else float("nan"))
    return js, fs


def davis_summary(j_per_object: Sequence[float], f_per_object: Sequence[float]) -> dict[str, float]:
    """``jf_mean``, ``j_mean``, ``f_mean`` in percent: means over every object of every video
    (``evaluation_method.py``: J&F is the mean of the two)."""
    if not np.isfinite(np.asarray(j_per_object, float)).any():
        return {"jf_mean": float("nan"), "j_mean": float("nan"), "f_mean": float("nan")}
    j, f = float(np.nanmean(j_per_object)), float(np.nanmean(f_per_object))
    return {"jf_mean": 100 * (j + f) / 2, "j_mean": 100 * j, "f_mean": 100 * f}


def confusion(gt: np.ndarray, pred: np.ndarray, n_classes: int) -> np.ndarray:
    """``int64 [n, n]`` counts of (annotated class, predicted class) over pixels annotated in ``[0, n)``."""
    g, p = gt.astype(np.int64).ravel(), pred.astype(np.int64).ravel()
    keep = (g >= 0) & (g < n_classes) & (p >= 0) & (p < n_classes)
    return np.bincount(n_classes * g[keep] + p[keep], minlength=n_classes**2).reshape(n_classes, n_classes)


def mean_iou(hist: np.ndarray) -> float:
    """Mean over classes of ``TP / (GT + predicted - TP)``, in percent; classes absent from both sides
    (0 / 0) are skipped."""
    tp = np.diag(hist).astype(np.float64)
    union = hist.sum(1) + hist.sum(0) - tp
    with np.errstate(invalid="ignore", divide="ignore"):
        iou = tp / union
    return float(100 * np.nanmean(iou))


def person_size(joints: np.ndarray) -> float:
    """``0.6 * ||max - min||`` of the joints ``[2, J]`` (x, y) of one frame: PCK's normaliser."""
    return float(0.6 * np.linalg.norm(joints.max(1) - joints.min(1)))


def normalised_distances(gt: np.ndarray, pred: np.ndarray, valid: np.ndarray | None = None) -> list[list[float]]:
    """Per joint, the distances ``|pred - gt| / person size`` over frames ``1..T-1`` (the first frame is
    given) of ``gt``/``pred`` ``[2, J, T]``; joints with ``valid`` false (``[J, T]``) are left out."""
    _, n_joints, t_len = gt.shape
    valid = np.ones((n_joints, t_len), bool) if valid is None else valid
    out: list[list[float]] = [[] for _ in range(n_joints)]
    for t in range(1, t_len):
        size = person_size(gt[:, valid[:, t], t]) if valid[:, t].any() else 0.0
        for j in range(n_joints):
            if valid[j, t]:
                d = float(np.linalg.norm(pred[:, j, t] - gt[:, j, t]))
                out[j].append(d / size if size > 0 else (0.0 if d == 0 else math.inf))
    return out


def pck(distances: Sequence[Sequence[float]], thresholds: Sequence[float] = (0.1, 0.2)) -> dict[str, float]:
    """``pck@<a>`` in percent: per joint the share of distances ``<= a``, then the mean over joints."""
    out = {}
    for a in thresholds:
        per_joint = [100.0 * float(np.mean(np.asarray(d) <= a)) for d in distances if len(d)]
        out[f"pck@{a:g}"] = float(np.mean(per_joint)) if per_joint else float("nan")
    return out
