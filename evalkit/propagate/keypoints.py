"""Keypoints as heat maps on the patch grid, and back (JHMDB's pose propagation, as CropMAE's code)."""

from __future__ import annotations

import numpy as np
import torch


JHMDB_SIGMA = 0.5
"""Width of the joints' Gaussian heat maps, in patches (CropMAE ``jhmdb.py``, ``JhmdbSet(sigma=0.5)``)."""
JHMDB_TOPK = 5
"""Grid cells whose weighted mean is a joint's position (CropMAE ``test_utils.process_pose(topk=5)``)."""


def heat_maps(points: np.ndarray, grid: tuple[int, int], sigma: float = JHMDB_SIGMA) -> torch.Tensor:
    """``float [1 + J, h, w]``: a background channel (1 where no joint's map reaches) and, per joint at
    ``points [2, J]`` (x, y in patch units), a Gaussian of peak 1 cut off beyond ``3 * sigma``."""
    h, w = grid
    ys, xs = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64),
                            indexing="ij")
    maps = []
    for x, y in torch.from_numpy(np.asarray(points, np.float64)).T:
        dx, dy = xs - x, ys - y
        g = torch.exp(-(dx * dx + dy * dy) / (2 * sigma * sigma))
        g[(dx.abs() > 3 * sigma) | (dy.abs() > 3 * sigma)] = 0
        maps.append(g)
    joints = torch.stack(maps).float()
    return torch.cat([(joints.sum(0) == 0).float()[None], joints])


def keypoints_from_maps(maps: torch.Tensor, topk: int = JHMDB_TOPK) -> tuple[np.ndarray, np.ndarray]:
    """Per joint map ``[J, h, w]``, the weighted mean ``(x, y)`` of its ``topk`` largest cells, ``[2, J]``
    in patch units, and whether the map is non-zero ``[J]``."""
    j, h, w = maps.shape
    flat = maps.reshape(j, -1).double()
    k = min(topk, flat.shape[1])
    vals, idx = flat.topk(k, dim=1)
    weights = vals / vals.sum(1, keepdim=True).clamp_min(1e-300)
    x = ((idx % w).double() * weights).sum(1)
    y = ((idx // w).double() * weights).sum(1)
    return torch.stack([x, y]).numpy(), (flat.sum(1) > 0).numpy()
