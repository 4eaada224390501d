"""k-nearest-neighbour label propagation on frozen patch features (DINO's video segmentation protocol).

For every frame after the first, each target patch takes the labels of its ``topk`` most similar
source patches (cosine similarity of L2-normalised features), weighted by a softmax of the
similarities over ``temperature``. The sources are the patches of the first frame (its given
labels) and of the ``queue`` preceding frames (their propagated soft labels), restricted to a
square window of ``radius`` patches around the target's position. The top-k is taken over all
context frames together, as in facebookresearch/dino ``eval_video_segmentation.py``
(``label_propagation``); the implementation here is batched over target patches, in chunks that
keep the affinity under a memory bound.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from evalkit.propagate.settings import KnnSettings

DEFAULT_BUDGET_MIB = 256
"""Largest affinity block (target rows x source patches, float32) held at once."""


def window_mask(grid: tuple[int, int], radius: int, device: torch.device | str = "cpu") -> torch.Tensor | None:
    """``bool [N, N]``: source patch ``j`` lies within ``radius`` patches of target ``i`` along both axes
    (``|dy| <= r`` and ``|dx| <= r``); ``None`` when ``radius`` is 0 (no restriction)."""
    if radius <= 0:
        return None
    h, w = grid
    ys, xs = torch.meshgrid(torch.arange(h, device=device), torch.arange(w, device=device), indexing="ij")
    ys, xs = ys.reshape(-1), xs.reshape(-1)
    return ((ys[:, None] - ys[None, :]).abs() <= radius) & ((xs[:, None] - xs[None, :]).abs() <= radius)


def context_frames(t: int, queue: int) -> list[int]:
    """The source frames of target frame ``t``: the first frame, then the ``queue`` frames before ``t``
    (fewer at the start of the video; the first frame is never counted twice)."""
    return [0, *range(max(1, t - queue), t)]


def propagate(features: torch.Tensor, first_labels: torch.Tensor, grid: tuple[int, int], settings: KnnSettings,
              budget_mib: float = DEFAULT_BUDGET_MIB) -> torch.Tensor:
    """Propagate the first frame's labels through a video.

    Args:
        features: ``[T, N, D]`` patch features of the T frames (``N = h * w``, row-major), any float dtype.
        first_labels: ``[C, N]`` labels of the first frame (one-hot or soft: masks, heat maps).
        grid: ``(h, w)``, the patch grid.
        settings: queue, radius, top-k and temperature.
        budget_mib: Memory bound of one affinity block.

    Returns:
        ``float32 [T, C, N]``: the soft labels of every frame (frame 0: ``first_labels``).
    """
    settings.check()
    t_len, n, _ = features.shape
    if n != grid[0] * grid[1] or first_labels.shape[-1] != n:
        raise ValueError(f"features {tuple(features.shape)} / labels {tuple(first_labels.shape)} do not match "
                         f"the grid {grid}")
    feats = F.normalize(features.float(), dim=-1)
    labels = first_labels.float().to(feats.device)
    c = labels.shape[0]
    out = torch.zeros(t_len, c, n, device=feats.device)
    out[0] = labels
    allowed = window_mask(grid, settings.radius, feats.device)
    for t in range(1, t_len):
        ctx = context_frames(t, settings.queue)
        keys = feats[ctx].reshape(-1, feats.shape[-1])  # [S*N, D]
        sources = out[ctx].permute(1, 0, 2).reshape(c, -1)  # [C, S*N]
        k = min(settings.topk, keys.shape[0])
        rows = max(1, int(budget_mib * 2**20 // (4 * keys.shape[0])))
        for q0 in range(0, n, rows):
            q1 = min(n, q0 + rows)
            aff = feats[t, q0:q1] @ keys.T  # [R, S*N] cosine similarities
            if allowed is not None:
                aff = aff.view(q1 - q0, len(ctx), n).masked_fill_(~allowed[q0:q1, None, :], float("-inf"))
                aff = aff.view(q1 - q0, -1)
            vals, idx = aff.topk(k, dim=1)
            weights = torch.softmax(vals / settings.temperature, dim=1)  # [R, k]; a masked one gets 0
            out[t, :, q0:q1] = (sources[:, idx] * weights[None]).sum(-1)
    return out


def to_label_map(soft: torch.Tensor, input_size: tuple[int, int], out_size: tuple[int, int],
                 norm: bool = True) -> torch.Tensor:
    """Hard labels ``long [H0, W0]`` from soft labels ``[C, h, w]`` as DINO writes its masks: bilinear
    upsampling to the network's input size, each channel scaled to [0, 1] (``norm``: DINO's
    ``norm_mask``, channels whose maximum is above 0), argmax, then nearest resizing to the frame's
    own size."""
    up = F.interpolate(soft[None].float().cpu(), size=tuple(input_size), mode="bilinear", align_corners=False)[0]
    if norm:
        low = up.flatten(1).min(1).values[:, None, None]
        high = up.flatten(1).max(1).values[:, None, None]
        scaled = (up - low) / (high - low).clamp_min(1e-12)
        up = torch.where(high > 0, scaled, up)
    lab = torch.from_numpy(up.numpy().argmax(0))  # numpy's reduction over few channels is several times faster
    if tuple(lab.shape) != tuple(out_size):
        lab = F.interpolate(lab[None, None].float(), size=tuple(out_size), mode="nearest")[0, 0].long()
    return lab
