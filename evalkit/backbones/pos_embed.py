"""Position embeddings at another grid than a ViT's own: resampling, and patch tokens at any size.

Used when a checkpoint is loaded at another resolution than it was trained at
(:func:`evalkit.backbones.zoo.adapt_pos_embed`), and for dense features at a benchmark's own
resolution (:func:`vit_patch_tokens`, label propagation).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from evalkit.errors import CheckpointError, EvalkitError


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
    any size that is a multiple of the patch size.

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
        pos = interpolate_pos_embed(net.pos_embed, own[0], grid, 0 if getattr(net, "no_embed_class", False)
                                    else prefix, mode)
        saved = (net.pos_embed, pe.img_size, pe.grid_size, pe.num_patches)
        try:
            net.pos_embed = torch.nn.Parameter(pos, requires_grad=False)
            pe.img_size, pe.grid_size, pe.num_patches = tuple(x.shape[-2:]), grid, grid[0] * grid[1]
            tokens = net.forward_features(x)
        finally:
            net.pos_embed = saved[0]
            pe.img_size, pe.grid_size, pe.num_patches = saved[1:]
    return tokens[:, prefix:].reshape(x.shape[0], grid[0], grid[1], -1)
