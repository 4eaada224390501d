"""Position embeddings at another grid than a ViT's own: resampling, and patch tokens at any size.

Used when a checkpoint is loaded at another resolution than it was trained at
(:func:`evalkit.backbones.zoo.adapt_pos_embed`), and for dense features at a benchmark's own
resolution (:func:`vit_patch_tokens`, label propagation).

The layout is timm's ``VisionTransformer`` (``no_embed_class=False``): the tokens are the prefix
(the CLS token, then ``reg_tokens`` register tokens) and the patches, and ``pos_embed`` has one
row per token, so resampling keeps the first :func:`pos_embed_prefix` rows and resamples the rest.
A checkpoint whose registers carry no position (``evalkit pretrain``'s ToBo with
``num_bottleneck`` > 1) gets zero rows for them (:func:`insert_register_rows`): the same sums.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from evalkit.errors import CheckpointError, EvalkitError


def pos_embed_prefix(net: torch.nn.Module) -> int:
    """Rows of ``net.pos_embed`` before the patch grid: the prefix tokens (CLS and registers), or
    none for a ``no_embed_class`` ViT (its prefix tokens take no position)."""
    return 0 if getattr(net, "no_embed_class", False) else int(getattr(net, "num_prefix_tokens", 1))


def insert_register_rows(pos: torch.Tensor, registers: int) -> torch.Tensor:
    """``[1, 1 + N, D]`` (a CLS row, then the patches') -> ``[1, 1 + registers + N, D]`` with zero rows
    for ``registers`` tokens after the CLS: a timm ViT with ``reg_tokens=registers`` then adds to every
    token exactly what an encoder with position-free registers adds (``x + 0 == x``)."""
    zeros = pos.new_zeros(pos.shape[0], registers, pos.shape[2])
    return torch.cat([pos[:, :1], zeros, pos[:, 1:]], dim=1)


def interpolate_pos_embed(pos: torch.Tensor, old: int, new: tuple[int, int], prefix: int, mode: str) -> torch.Tensor:
    """Resample a ``[1, prefix + old*old, D]`` position embedding to a ``new`` grid.

    ``bicubic``: to the target size, as MAE's ``interpolate_pos_embed`` does. ``dinov2``:
    DINOv2's own forward-time rule (bicubic, no antialias, scale factor ``(new + 0.1) / old``).
    """
    head, grid = pos[:, :prefix], pos[:, prefix:]
    dim = grid.shape[-1]
    grid = grid.reshape(1, old, old, dim).permute(0, 3, 1, 2).float()
    if mode == "dinov2":
        scale = ((new[0] + 0.1) / old, (new[1] + 0.1) / old)
        grid = F.interpolate(grid, scale_factor=scale, mode="bicubic", antialias=False)
        if tuple(grid.shape[-2:]) != tuple(new):
            raise CheckpointError(f"DINOv2 interpolation gave {tuple(grid.shape[-2:])}, expected {new}")
    else:
        grid = F.interpolate(grid, size=new, mode="bicubic", align_corners=False)
    grid = grid.permute(0, 2, 3, 1).reshape(1, new[0] * new[1], dim).to(pos.dtype)
    return torch.cat([head, grid], dim=1)


def vit_patch_tokens(net: torch.nn.Module, x: torch.Tensor, mode: str = "bicubic") -> torch.Tensor:
    """A timm ViT's patch tokens after the final norm, ``[B, H/p, W/p, D]``, for input ``[B, 3, H, W]`` of
    any size that is a multiple of the patch size; the prefix tokens (CLS, registers) are left out.

    At another grid than the network's own, the position embedding is resampled to that grid by
    :func:`interpolate_pos_embed` (``mode``: the backbone's rule, as when a checkpoint is loaded at
    another resolution) for this forward pass only; the network is left as it was.
    """
    pe = net.patch_embed
    ph, pw = pe.patch_size
    if x.shape[-2] % ph or x.shape[-1] % pw:
        raise EvalkitError(f"input {x.shape[-2]}x{x.shape[-1]} is not a multiple of the patch size {ph}x{pw}")
    grid, own = (x.shape[-2] // ph, x.shape[-1] // pw), tuple(pe.grid_size)
    prefix = net.num_prefix_tokens
    if grid == own:
        tokens = net.forward_features(x)
    else:
        if own[0] != own[1]:
            raise EvalkitError(f"cannot resample a {own[0]}x{own[1]} position embedding (square grids only)")
        pos = interpolate_pos_embed(net.pos_embed, own[0], grid, pos_embed_prefix(net), mode)
        saved = (net.pos_embed, pe.img_size, pe.grid_size, pe.num_patches)
        try:
            net.pos_embed = torch.nn.Parameter(pos, requires_grad=False)
            pe.img_size, pe.grid_size, pe.num_patches = tuple(x.shape[-2:]), grid, grid[0] * grid[1]
            tokens = net.forward_features(x)
        finally:
            net.pos_embed = saved[0]
            pe.img_size, pe.grid_size, pe.num_patches = saved[1:]
    return tokens[:, prefix:].reshape(x.shape[0], grid[0], grid[1], -1)
