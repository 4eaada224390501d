"""Vision Transformers built with timm: the random control rows, MAE-format ViTs, a tiny test ViT.

The embedding is the CLS token after the final norm (``norm(x)[:, 0]``) unless
``pool="mean"`` is given (mean of the patch tokens after the norm).
"""

from __future__ import annotations

import logging
from typing import Any

import torch

from evalkit.backbones.base import Backbone, Preprocessing, WeightsInfo, tensor_sha256, timm_init_kwargs
from evalkit.backbones.checkpoint import load_strict, mae_filter, read_checkpoint
from evalkit.backbones.registry import register_backbone
from evalkit.backbones.sources import resolve_weights
from evalkit.errors import EvalkitError

log = logging.getLogger(__name__)

RANDOM_SEED = 0
POOLS = ("cls", "mean")
_PREPROC_FIELDS = set(Preprocessing.__dataclass_fields__)

# name -> (timm architecture, constructor kwargs)
VIT_ARCHS: dict[str, tuple[str, dict[str, Any]]] = {
    "s16": ("vit_small_patch16_224", {}),
    "b16": ("vit_base_patch16_224", {}),
    "l16": ("vit_large_patch16_224", {}),
    "tiny_test": (
        "vit_tiny_test",
        {"img_size": 32, "patch_size": 16, "embed_dim": 32, "depth": 1, "num_heads": 2, "mlp_ratio": 2.0},
    ),
}


class TimmViT(Backbone):
    """A timm ``VisionTransformer`` whose embedding is the normed CLS token (or mean pool)."""

    def __init__(self, net: torch.nn.Module, pool: str = "cls", **kwargs: Any):
        if pool not in POOLS:
            raise EvalkitError(f"unknown pool '{pool}'; choose one of: {', '.join(POOLS)}")
        super().__init__(embed_dim=net.embed_dim, **kwargs)
        self.net = net
        self.pool = pool

    def forward_features(self, x: torch.Tensor) -> torch.Tensor:
        tokens = self.net.forward_features(x)  # [B, 1 + N, D], after the final norm
        if self.pool == "cls":
            return tokens[:, 0]
        return tokens[:, self.net.num_prefix_tokens :].mean(dim=1)

    def forward_patches(self, x: torch.Tensor) -> torch.Tensor:
        from evalkit.backbones.pos_embed import vit_patch_tokens

        return vit_patch_tokens(self.net, x)  # MAE's bicubic position-embedding resampling


def build_vit(arch_key: str, img_size: int | None = None) -> torch.nn.Module:
    """A headless timm ViT (no classifier, LayerNorm eps 1e-6, qkv bias) for ``arch_key``."""
    arch, kwargs = VIT_ARCHS[arch_key]
    kwargs = dict(kwargs)
    if img_size is not None:
        kwargs["img_size"] = img_size
    if arch_key == "tiny_test":
        from timm.models.vision_transformer import VisionTransformer

        return VisionTransformer(num_classes=0, global_pool="token", **kwargs, **timm_init_kwargs())
    import timm  # here, not at the top: listing the backbones (every command's name check) needs no timm

    return timm.create_model(arch, pretrained=False, num_classes=0, global_pool="token", **kwargs,
                             **timm_init_kwargs())


def _split_overrides(overrides: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    pre = {k: v for k, v in overrides.items() if k in _PREPROC_FIELDS}
    rest = {k: v for k, v in overrides.items() if k not in _PREPROC_FIELDS}
    unknown = set(rest) - {"pool", "precision", "batch_size"}
    if unknown:
        raise EvalkitError(f"unknown backbone option(s) {sorted(unknown)}; known: pool, precision, batch_size, "
                           + ", ".join(sorted(_PREPROC_FIELDS)))
    return pre, rest


def make_vit_backbone(
    name: str,
    arch_key: str,
    weights: str | None,
    default_preprocessing: Preprocessing,
    checkpoint_filter=mae_filter,
    **overrides: Any,
) -> TimmViT:
    """Build a ViT backbone: random from the fixed seed when ``weights`` is None, else loaded strictly."""
    pre, rest = _split_overrides(overrides)
    preprocessing = Preprocessing(**{**default_preprocessing.as_dict(), **pre})
    if isinstance(preprocessing.mean, list) or isinstance(preprocessing.std, list):
        preprocessing = Preprocessing(**{**preprocessing.as_dict(), "mean": tuple(preprocessing.mean),
                                         "std": tuple(preprocessing.std)})
    # The file first (a local path, https URL or hf://<repo>/<file>): a missing one is refused before
    # the network is built.
    resolved = None if weights is None or weights == "random" else resolve_weights(str(weights))
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(RANDOM_SEED)
        net = build_vit(arch_key, img_size=preprocessing.input_size)
    if resolved is None:
        info = WeightsInfo(source=f"random(seed={RANDOM_SEED})", sha256=tensor_sha256(net.state_dict()))
    else:
        sd = checkpoint_filter(read_checkpoint(resolved.path))
        load_strict(net, sd, source=str(resolved.path))
        info = WeightsInfo(source=resolved.source, sha256=resolved.sha256)
    return TimmViT(
        net,
        name=name,
        arch=VIT_ARCHS[arch_key][0],
        preprocessing=preprocessing,
        weights=info,
        **rest,
    )


def _register_family(size: str) -> None:
    arch = VIT_ARCHS[size][0]

    @register_backbone(f"random_vit_{size}", arch=arch,
                       description=f"{arch}, randomly initialised from seed {RANDOM_SEED} (control row)")
    def _random(weights: str | None = None, **overrides: Any) -> Backbone:
        if weights not in (None, "random"):
            raise EvalkitError(f"random_vit_{size} takes no weights; use backbone=vit_{size} with a file")
        return make_vit_backbone(f"random_vit_{size}", size, None, Preprocessing(), **overrides)

    @register_backbone(f"vit_{size}", arch=arch,
                       description=f"{arch} from an MAE-format file ({{'model': state_dict}}); needs weights")
    def _mae(weights: str | None = None, **overrides: Any) -> Backbone:
        if weights is None:
            raise EvalkitError(
                f"backbone vit_{size} needs weights: backbone.weights=<path, https URL or hf://<repo>/<file> "
                f"of an MAE-format .pth>; backbone.weights=random (or backbone=random_vit_{size}) runs a "
                f"randomly initialised network"
            )
        return make_vit_backbone(f"vit_{size}", size, weights, Preprocessing(), **overrides)


for _size in ("s16", "b16", "l16"):
    _register_family(_size)


@register_backbone("tiny_test", arch="vit_tiny_test",
                   description="2-head, 1-block ViT at 32x32 for tests (random, or an MAE-format file)")
def tiny_test(weights: str | None = None, **overrides: Any) -> Backbone:
    """A very small ViT for fast tests: 32x32 input, patch 16, width 32, one block."""
    return make_vit_backbone("tiny_test", "tiny_test", weights, Preprocessing(input_size=32, resize=32), **overrides)
