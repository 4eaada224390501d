"""One masked-autoencoder implementation for MAE, SiamMAE and ToBo.

The encoder is the zoo's own timm ``VisionTransformer`` (its ``patch_embed``, ``cls_token``,
``pos_embed``, ``blocks`` and ``norm`` are attributes of :class:`MaskedPretrainer` itself), so a
checkpoint's ``model`` entry holds the encoder under exactly the key names the zoo's strict
MAE-format filter reads (``reg_token`` too, with ``num_bottleneck`` > 1: the ToBo filter's), beside
``mask_token`` and ``decoder_*``, which that filter drops.

The decoder is one stack of self-attention blocks (MAE's: ``decoder_embed``, a fixed 2-D
sine-cosine ``decoder_pos_embed``, ``decoder_blocks``, ``decoder_norm``, ``decoder_pred``) that
reads a *context* followed by the target frame's tokens (its visible tokens and a mask token at
every masked position, back in patch order) and predicts the pixels of the masked patches:

- ``mae``: one frame, masked at ``mask_ratio`` (0.75); the context is its own CLS token;
- ``siammae``: the reference frame encoded whole is the context (all its tokens); the target
  frame is masked at 0.95. SiamMAE's paper uses cross-attention decoder blocks; here the same
  self-attention decoder reads [reference tokens, target tokens] (named in the checkpoint);
- ``tobo``: the reference frame is encoded whole and only its CLS token, the bottleneck, is the
  context: the decoder sees exactly ``1 + visible + masked`` tokens; the target frame is masked at
  0.9. The SiamMAE path (context: all reference tokens) is an auxiliary loss with weight
  ``aux_weight``, through the same decoder blocks, as the released code shares them.

The ToBo paper's ablation axes (its "Further Analysis" section, Table "Ablation studies Token
Bottleneck pre-training") are fields here and in :class:`~evalkit.pretrain.train.PretrainConfig`:

- ``num_bottleneck`` (1, 2, 4, 8 in the paper): the paper names no mechanism for more than one
  bottleneck token; here the extra ``num_bottleneck - 1`` are learnable register tokens (timm's
  name ``reg_token``, ``[1, B - 1, D]``, no position embedding) that follow the CLS token in every
  encoder pass, and the reference frame's CLS and register outputs together are the bottleneck:
  the decoder sees ``B + visible + masked`` tokens. The zoo's ToBo backbones load such a checkpoint
  (``backbone.weights=``) as timm's ViT with ``reg_tokens=B - 1``, a zero ``pos_embed`` row per
  register (:mod:`evalkit.backbones.mae_family`), and embed exactly as :meth:`MaskedPretrainer.encode`;
- ``reference_frames`` (the paper: 4 "randomly sampled source frames"): the frames before the
  target (spacing: :class:`~evalkit.pretrain.data.PairSampler`). ``reference_encoding=joint``
  (default) encodes their patches as one sequence behind one CLS (and the registers), the layout
  of the released code's ``forward_encoder_asym(..., src=True)``, so the bottleneck stays
  ``num_bottleneck`` tokens; ``separate`` encodes each frame alone and hands the decoder every
  frame's bottleneck (``F * B`` tokens). Frames share the spatial position embedding (no temporal
  one, as the released code). Either way the state dict is the default one;
- the frame gap and "no temporal difference" are data settings (``gap_min``, ``gap_max``,
  ``temporal_difference``), the masking ratio ``mask_ratio``, the auxiliary loss ``aux_weight``.

Losses: ``mse`` on per-patch normalised pixels over the masked patches (the released code's,
``norm_pix_loss``), or ``cosine`` (1 - cosine similarity per masked patch: the ToBo paper's words).
Masking noise comes from a generator per sample seeded by (seed, step, the sample's global
index), so a batch split over ranks masks every sample as one process would.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

METHODS = ("mae", "siammae", "tobo")
LOSSES = ("mse", "cosine")
REFERENCE_ENCODINGS = ("joint", "separate")


@dataclass
class ModelConfig:
    """The network and the objective.

    Attributes:
        method: ``mae`` | ``siammae`` | ``tobo``.
        size: Encoder size: ``t16`` (ViT-Ti/16), ``s16``, ``b16`` (``test``: 2 blocks of 64, for tests).
        input_size: Image side in pixels.
        mask_ratio: Masked fraction of the target frame (None: the method's default).
        decoder_dim, decoder_depth, decoder_heads: The decoder (the released ToBo code: 512, 8, 16).
        loss: ``mse`` (per-patch normalised pixels) or ``cosine``.
        aux_weight: ToBo's auxiliary SiamMAE loss weight (0: off).
        num_bottleneck: ToBo's bottleneck tokens: the CLS and ``num_bottleneck - 1`` registers.
        reference_frames: Reference frames before the target (ToBo and SiamMAE).
        reference_encoding: ``joint`` (one sequence, one bottleneck) or ``separate`` (one per frame).
    """

    method: str = "tobo"
    size: str = "s16"
    input_size: int = 224
    mask_ratio: float | None = None
    decoder_dim: int = 512
    decoder_depth: int = 8
    decoder_heads: int = 16
    loss: str = "mse"
    aux_weight: float = 1.0
    num_bottleneck: int = 1
    reference_frames: int = 1
    reference_encoding: str = "joint"

    @property
    def target_mask_ratio(self) -> float:
        if self.mask_ratio is not None:
            return float(self.mask_ratio)
        return {"mae": 0.75, "siammae": 0.95, "tobo": 0.9}[self.method]


ENCODERS = {
    "test": dict(patch_size=16, embed_dim=64, depth=2, num_heads=2),  # for fast tests only
    "t16": dict(patch_size=16, embed_dim=192, depth=12, num_heads=3),
    "s16": dict(patch_size=16, embed_dim=384, depth=12, num_heads=6),
    "b16": dict(patch_size=16, embed_dim=768, depth=12, num_heads=12),
}


def check_ablations(cfg: Any) -> None:
    """Refuse, in one line, an ablation setting that does not apply to ``cfg.method``.

    ``cfg`` is a :class:`ModelConfig` or anything with its fields (``temporal_difference`` too,
    if present: the data setting of :class:`~evalkit.pretrain.train.PretrainConfig`).

    Raises:
        UsageError: naming the key and what it needs.
    """
    from evalkit.errors import UsageError

    if cfg.method not in METHODS:
        raise UsageError(f"unknown method {cfg.method!r}; choose one of {METHODS}")
    if cfg.loss not in LOSSES:
        raise UsageError(f"unknown loss {cfg.loss!r}; choose one of {LOSSES}")
    if cfg.reference_encoding not in REFERENCE_ENCODINGS:
        raise UsageError(f"unknown reference_encoding {cfg.reference_encoding!r}; choose one of {REFERENCE_ENCODINGS}")
    if int(cfg.num_bottleneck) < 1 or int(cfg.reference_frames) < 1:
        raise UsageError(f"num_bottleneck and reference_frames must be at least 1, got {cfg.num_bottleneck} "
                         f"and {cfg.reference_frames}")
    if cfg.num_bottleneck > 1 and cfg.method != "tobo":
        raise UsageError(f"num_bottleneck={cfg.num_bottleneck} is a ToBo ablation; method={cfg.method} takes 1")
    uses_reference = cfg.method != "mae"
    if cfg.reference_frames > 1 and not uses_reference:
        raise UsageError(f"reference_frames={cfg.reference_frames}: method=mae reads no reference frame")
    if not getattr(cfg, "temporal_difference", True):
        if not uses_reference:
            raise UsageError("temporal_difference=false: method=mae reads no reference frame")
        if cfg.reference_frames > 1:
            raise UsageError(f"temporal_difference=false makes the target its own reference; it takes "
                             f"reference_frames=1, got {cfg.reference_frames}")


def sincos_pos_embed(dim: int, grid: int, cls: bool = True) -> torch.Tensor:
    """MAE's fixed 2-D sine-cosine position embedding ``[1, (1 +) grid^2, dim]`` (zeros for the CLS)."""
    def one_axis(d: int, pos: np.ndarray) -> np.ndarray:
        omega = 1.0 / 10000 ** (np.arange(d // 2, dtype=np.float64) / (d / 2.0))
        out = np.einsum("m,d->md", pos.reshape(-1), omega)
        return np.concatenate([np.sin(out), np.cos(out)], axis=1)

    gh, gw = np.meshgrid(np.arange(grid, dtype=np.float64), np.arange(grid, dtype=np.float64), indexing="xy")
    emb = np.concatenate([one_axis(dim // 2, gw), one_axis(dim // 2, gh)], axis=1)  # as MAE: w then h
    if cls:
        emb = np.concatenate([np.zeros((1, dim)), emb], axis=0)
    return torch.from_numpy(emb).float().unsqueeze(0)


def patchify(imgs: torch.Tensor, p: int) -> torch.Tensor:
    """``[B, 3, H, W]`` -> ``[B, N, p*p*3]`` (MAE's order)."""
    b, c, h, w = imgs.shape
    x = imgs.reshape(b, c, h // p, p, w // p, p)
    return torch.einsum("nchpwq->nhwpqc", x).reshape(b, (h // p) * (w // p), p * p * c)


def mask_noise(n_tokens: int, seed: int, step: int, indices: torch.Tensor) -> torch.Tensor:
    """Uniform noise ``[B, N]`` whose row ``i`` depends only on (seed, step, ``indices[i]``)."""
    rows = []
    for i in indices.tolist():
        g = torch.Generator().manual_seed((int(seed) * 1_000_003 + int(step)) * 1_000_033 + int(i))
        rows.append(torch.rand(n_tokens, generator=g))
    return torch.stack(rows)


class MaskedPretrainer(nn.Module):
    """The encoder (timm names at the top level), the shared decoder, and the three objectives."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        from timm.models.vision_transformer import Block, VisionTransformer

        check_ablations(cfg)
        self.cfg = cfg
        kw = ENCODERS[cfg.size]
        vit = VisionTransformer(img_size=cfg.input_size, num_classes=0, global_pool="token", qkv_bias=True, **kw)
        self.patch_embed, self.cls_token, self.pos_embed = vit.patch_embed, vit.cls_token, vit.pos_embed
        self.blocks, self.norm = vit.blocks, vit.norm
        self.num_prefix = int(cfg.num_bottleneck)  # the CLS token and the registers
        self.reg_token = (nn.Parameter(torch.zeros(1, self.num_prefix - 1, kw["embed_dim"]))
                          if self.num_prefix > 1 else None)
        self.patch = kw["patch_size"]
        self.grid = cfg.input_size // self.patch
        n, d, dd = self.grid * self.grid, kw["embed_dim"], cfg.decoder_dim
        self.num_patches = n
        self.decoder_embed = nn.Linear(d, dd)
        self.mask_token = nn.Parameter(torch.zeros(1, 1, dd))
        self.decoder_pos_embed = nn.Parameter(sincos_pos_embed(dd, self.grid), requires_grad=False)
        self.decoder_blocks = nn.ModuleList(Block(dd, cfg.decoder_heads, mlp_ratio=4.0, qkv_bias=True)
                                            for _ in range(cfg.decoder_depth))
        self.decoder_norm = nn.LayerNorm(dd)
        self.decoder_pred = nn.Linear(dd, self.patch * self.patch * 3)
        self._init_weights()

    def _init_weights(self) -> None:
        """MAE's initialisation: fixed sin-cos encoder positions, xavier linears, normal tokens."""
        with torch.no_grad():
            self.pos_embed.copy_(sincos_pos_embed(self.pos_embed.shape[-1], self.grid))
            self.pos_embed.requires_grad_(False)
        w = self.patch_embed.proj.weight
        nn.init.xavier_uniform_(w.view(w.shape[0], -1))
        nn.init.normal_(self.cls_token, std=0.02)
        nn.init.normal_(self.mask_token, std=0.02)
        if self.reg_token is not None:
            nn.init.normal_(self.reg_token, std=0.02)
        for m in self.modules():
            if isinstance(m, nn.Linear):
                nn.init.xavier_uniform_(m.weight)
                if m.bias is not None:
                    nn.init.zeros_(m.bias)
            elif isinstance(m, nn.LayerNorm):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)

    # --- encoder ---------------------------------------------------------------------------

    def encode(self, imgs: torch.Tensor, keep: torch.Tensor | None = None) -> torch.Tensor:
        """Normed tokens ``[B, P + K, D]`` of ``imgs``: the CLS token and the registers (``P =
        num_bottleneck``), then the patches ``keep`` (``[B, K]`` patch indices; None: all of them).
        ``imgs`` ``[B, F, 3, S, S]`` encodes the F frames' patches as one sequence, in frame order."""
        frames = imgs.shape[1] if imgs.dim() == 5 else 0
        x = self.patch_embed(imgs.flatten(0, 1) if frames else imgs) + self.pos_embed[:, 1:]
        if keep is not None:
            x = torch.gather(x, 1, keep.unsqueeze(-1).expand(-1, -1, x.shape[-1]))
        if frames:
            x = x.reshape(imgs.shape[0], -1, x.shape[-1])
        cls = (self.cls_token + self.pos_embed[:, :1]).expand(x.shape[0], -1, -1)
        prefix = [cls] if self.reg_token is None else [cls, self.reg_token.expand(x.shape[0], -1, -1)]
        return self.norm(self.blocks(torch.cat([*prefix, x], dim=1)))

    def encode_reference(self, reference: torch.Tensor) -> tuple[torch.Tensor, int]:
        """The reference frame(s) encoded whole: (tokens ``[B, C, D]``, the bottleneck first, then the
        patches of every frame in frame and patch order; the number of bottleneck tokens).

        ``reference`` is ``[B, 3, S, S]`` or ``[B, F, 3, S, S]``; with ``reference_encoding=separate``
        the F frames are encoded one by one and their bottlenecks are stacked (``F * P`` tokens)."""
        p = self.num_prefix
        if reference.dim() == 5 and self.cfg.reference_encoding == "separate":
            b, f = reference.shape[:2]
            out = self.encode(reference.flatten(0, 1))  # [B * F, P + N, D]
            summary = out[:, :p].reshape(b, f * p, -1)
            return torch.cat([summary, out[:, p:].reshape(b, f * self.num_patches, -1)], dim=1), f * p
        return self.encode(reference), p

    def split(self, noise: torch.Tensor, ratio: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(visible patch indices ``[B, K]``, restore order ``[B, N]``, mask ``[B, N]``: 1 = masked)."""
        n = noise.shape[1]
        keep_n = max(1, int(round(n * (1 - ratio))))
        shuffle = torch.argsort(noise, dim=1)
        restore = torch.argsort(shuffle, dim=1)
        mask = torch.ones_like(noise)
        mask[:, :keep_n] = 0
        return shuffle[:, :keep_n], restore, torch.gather(mask, 1, restore)

    # --- decoder ---------------------------------------------------------------------------

    def decoder_tokens(self, context: torch.Tensor, visible: torch.Tensor, restore: torch.Tensor,
                       n_summary: int = 1) -> torch.Tensor:
        """The decoder's input: ``context`` ``[B, C, D]`` (encoder tokens: ``n_summary`` bottleneck
        tokens (CLS, registers), then the patches of whole frames in patch order), then the target's
        visible patch tokens ``[B, K, D]`` and mask tokens, in patch order; all embedded to the
        decoder width with their positions (a bottleneck token takes the CLS slot's)."""
        ctx = self.decoder_embed(context)
        pos = self.decoder_pos_embed
        frames, rest = divmod(ctx.shape[1] - n_summary, self.num_patches)
        if rest or frames < 0:
            raise ValueError(f"context of {ctx.shape[1]} tokens is not {n_summary} + whole frames "
                             f"of {self.num_patches}")
        ctx_pos = torch.cat([pos[:, :1].expand(-1, n_summary, -1), pos[:, 1:].repeat(1, frames, 1)], dim=1)
        ctx = ctx + ctx_pos
        vis = self.decoder_embed(visible)
        b, k, dd = vis.shape
        masks = self.mask_token.expand(b, self.num_patches - k, -1)
        tgt = torch.cat([vis, masks], dim=1)
        tgt = torch.gather(tgt, 1, restore.unsqueeze(-1).expand(-1, -1, dd)) + pos[:, 1:]
        return torch.cat([ctx, tgt], dim=1)

    def decode(self, tokens: torch.Tensor) -> torch.Tensor:
        """Pixel predictions ``[B, N, p*p*3]`` of the target positions (the last N tokens)."""
        for blk in self.decoder_blocks:
            tokens = blk(tokens)
        return self.decoder_pred(self.decoder_norm(tokens))[:, -self.num_patches:]

    def loss_on(self, pred: torch.Tensor, target_imgs: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """The objective over the masked patches (mean over them)."""
        target = patchify(target_imgs, self.patch)
        if self.cfg.loss == "mse":
            mean, var = target.mean(-1, keepdim=True), target.var(-1, keepdim=True)
            target = (target - mean) / (var + 1e-6) ** 0.5
            per = ((pred - target) ** 2).mean(-1)
        else:
            per = 1 - F.cosine_similarity(pred, target - target.mean(-1, keepdim=True), dim=-1)
        return (per * mask).sum() / mask.sum().clamp_min(1)

    # --- objectives ------------------------------------------------------------------------

    def forward(self, reference: torch.Tensor, target: torch.Tensor, noise: torch.Tensor) -> dict[str, torch.Tensor]:
        """Losses of one batch of frame pairs ``[B, 3, S, S]`` (MAE uses ``target`` only; with
        ``reference_frames`` F > 1, ``reference`` is ``[B, F, 3, S, S]``); ``noise`` ``[B, N]``
        orders the target's patches for masking (:func:`mask_noise`)."""
        keep, restore, mask = self.split(noise, self.cfg.target_mask_ratio)
        tgt = self.encode(target, keep)  # [B, P + K, D]
        visible = tgt[:, self.num_prefix:]
        if self.cfg.method == "mae":
            loss = self.loss_on(self.decode(self.decoder_tokens(tgt[:, :1], visible, restore)), target, mask)
            return {"loss": loss, "main": loss.detach()}
        self._check_reference(reference)
        ref, n_sum = self.encode_reference(reference)  # the whole reference frame(s)
        if self.cfg.method == "siammae":
            loss = self.loss_on(self.decode(self.decoder_tokens(ref, visible, restore, n_sum)), target, mask)
            return {"loss": loss, "main": loss.detach()}
        main = self.loss_on(self.decode(self.decoder_tokens(ref[:, :n_sum], visible, restore, n_sum)), target, mask)
        out = {"main": main.detach()}
        if self.cfg.aux_weight:
            aux = self.loss_on(self.decode(self.decoder_tokens(ref, visible, restore, n_sum)), target, mask)
            out["aux"] = aux.detach()
            main = main + self.cfg.aux_weight * aux
        out["loss"] = main
        return out

    def _check_reference(self, reference: torch.Tensor) -> None:
        """``reference`` holds ``reference_frames`` frames: ``[B, 3, S, S]`` for 1, ``[B, F, 3, S, S]`` else."""
        f = self.cfg.reference_frames
        got = reference.shape[1] if reference.dim() == 5 else 1
        if got != f:
            raise ValueError(f"reference of shape {tuple(reference.shape)} holds {got} frame(s); "
                             f"reference_frames={f}")

    def encoder_state_dict(self) -> dict[str, Any]:
        """The encoder's tensors alone (what the zoo keeps of a checkpoint)."""
        return {k: v for k, v in self.state_dict().items() if not (k == "mask_token" or k.startswith("decoder_"))}
