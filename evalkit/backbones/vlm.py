"""Vision(-language) foundation models of the paper's table: DINOv2 ViT-S/14, CLIP ViT-B/16, SigLIP ViT-B/16.

- **DINOv2** (facebookresearch/dinov2): ``dinov2_vits14_pretrain.pth`` is a bare state dict
  in timm's key names (``blocks.{i}.ls1.gamma`` layer scale), position embedding for a
  37x37 grid (518 px), plus ``mask_token`` (dropped). At 224 px the position embedding is
  resampled with DINOv2's own rule (bicubic, no antialias, scale ``(16 + 0.1) / 37``).
  Resize 256 (bicubic), CenterCrop 224, ImageNet normalisation; CLS after the final norm.
- **CLIP** ViT-B/16 (OpenAI): the state dict in OpenAI's key layout, as open_clip ships it
  (``open_clip_model.safetensors`` / ``open_clip_pytorch_model.bin``): ``visual.conv1``,
  ``visual.class_embedding``, ``visual.positional_embedding``, ``visual.ln_pre``,
  ``visual.transformer.resblocks.{i}.{ln_1,attn.in_proj_*,attn.out_proj,ln_2,mlp.c_fc,mlp.c_proj}``,
  ``visual.ln_post``, ``visual.proj``; the text tower is dropped. (OpenAI's own ``ViT-B-16.pt``
  is a TorchScript archive, which weights-only loading cannot read.) QuickGELU, LayerNorm
  eps 1e-5. Default embedding: ``ln_post`` of the CLS token (768-d, as eai-vc uses CLIP);
  ``pool=proj`` gives CLIP's 512-d image embedding. Resize 224 (bicubic), CenterCrop 224,
  CLIP mean/std.
- **SigLIP** ViT-B/16 at 224 (``google/siglip-base-patch16-224``): the Hugging Face
  transformers layout (``vision_model.embeddings.*``, ``vision_model.encoder.layers.{i}.*``
  with separate q/k/v, ``vision_model.post_layernorm``, ``vision_model.head.*`` attention
  pooling); a state dict already in timm's names (``timm/vit_base_patch16_siglip_224``,
  open_clip's ``visual.trunk.*``) is read too. No CLS token: the default embedding is
  SigLIP's attention-pooling head (``pool=map``); ``pool=mean`` averages the normed tokens.
  tanh-GELU, LayerNorm eps 1e-6; resize to 224x224 (bicubic, no crop), mean/std 0.5.
"""

from __future__ import annotations

import re
from typing import Any

import torch

from evalkit.backbones.base import Preprocessing, timm_init_kwargs
from evalkit.backbones.sources import PublishedWeights
from evalkit.backbones.zoo import (
    CLIP_MEAN,
    CLIP_STD,
    StateDict,
    ZooSpec,
    ZooViT,
    clean,
    imagenet_preprocessing,
    register_spec,
    take_entry,
)
from evalkit.errors import CheckpointError

# ---- DINOv2 -------------------------------------------------------------------------------


def build_dinov2_s14(input_size: int) -> torch.nn.Module:
    """timm's ``vit_small_patch14_dinov2`` (layer scale 1e-5 init) at ``input_size``."""
    import timm

    return timm.create_model("vit_small_patch14_dinov2", pretrained=False, num_classes=0, img_size=input_size,
                             **timm_init_kwargs())


def dinov2_filter(ckpt: Any, options: dict[str, Any]) -> tuple[StateDict, list[str]]:
    """Bare DINOv2 backbone state dict (or a ``teacher``/``model`` entry); ``mask_token`` dropped."""
    sd, entry = take_entry(ckpt, ("teacher", "model"), "DINOv2")
    notes = [f"encoder from the '{entry}' entry"] if entry else []
    sd, more = clean(sd, ("module.", "backbone."), ("mask_token", "dino_head.", "ibot_head.", "head."))
    return sd, notes + more


# ---- CLIP ---------------------------------------------------------------------------------


def build_clip_b16(input_size: int) -> torch.nn.Module:
    """timm's QuickGELU CLIP ViT-B/16 image tower, with CLIP's bias-free 768->512 projection as ``head``."""
    import timm

    net = timm.create_model("vit_base_patch16_clip_quickgelu_224", pretrained=False, num_classes=512,
                            img_size=input_size, **timm_init_kwargs())
    net.head = torch.nn.Linear(768, 512, bias=False)
    return net


_CLIP_BLOCK = {
    "ln_1": "norm1", "attn.in_proj_weight": "attn.qkv.weight", "attn.in_proj_bias": "attn.qkv.bias",
    "attn.out_proj": "attn.proj", "ln_2": "norm2", "mlp.c_fc": "mlp.fc1", "mlp.c_proj": "mlp.fc2",
}


def clip_key(key: str) -> str | None:
    """OpenAI/open_clip ``visual.*`` name -> timm name (None for names it does not know)."""
    k = key[len("visual."):]
    simple = {"conv1.weight": "patch_embed.proj.weight", "class_embedding": "cls_token",
              "positional_embedding": "pos_embed", "proj": "head.weight"}
    if k in simple:
        return simple[k]
    for a, b in (("ln_pre.", "norm_pre."), ("ln_post.", "norm.")):
        if k.startswith(a):
            return b + k[len(a):]
    m = re.fullmatch(r"transformer\.resblocks\.(\d+)\.(.+)", k)
    if m:
        i, rest = m.groups()
        for a, b in _CLIP_BLOCK.items():
            if rest == a or rest.startswith(a + "."):
                return f"blocks.{i}.{b}{rest[len(a):]}"
    return None


def clip_filter(ckpt: Any, options: dict[str, Any]) -> tuple[StateDict, list[str]]:
    """OpenAI-layout CLIP state dict -> timm image tower; the text tower is dropped."""
    sd, entry = take_entry(ckpt, ("state_dict", "model"), "CLIP (OpenAI layout)")
    sd, notes = clean(sd, ("module.",), ())
    if not any(k.startswith("visual.") for k in sd):
        raise CheckpointError("not a CLIP checkpoint in OpenAI/open_clip layout: no 'visual.*' keys "
                              f"(found {sorted(sd)[:8]})")
    out: StateDict = {}
    dropped = []
    for k, v in sd.items():
        if not k.startswith("visual."):
            dropped.append(k)
            continue
        new = clip_key(k)
        if new is None:
            out[k] = v  # unknown visual key: the strict load names it
        elif new == "cls_token":
            out[new] = v.reshape(1, 1, -1)
        elif new == "pos_embed":
            out[new] = v.unsqueeze(0)
        elif new == "head.weight":
            out[new] = v.t()
        else:
            out[new] = v
    notes.append(f"mapped visual.* from OpenAI CLIP names to timm names; dropped {len(dropped)} text-tower keys")
    return out, notes


# ---- SigLIP -------------------------------------------------------------------------------


def build_siglip_b16(input_size: int) -> torch.nn.Module:
    """timm's SigLIP ViT-B/16 (no CLS, attention-pool head) with tanh-GELU, as SigLIP itself."""
    import timm

    return timm.create_model("vit_base_patch16_siglip_224", pretrained=False, num_classes=0, img_size=input_size,
                             act_layer="gelu_tanh", **timm_init_kwargs())


_SIGLIP_LAYER = {"layer_norm1": "norm1", "layer_norm2": "norm2", "mlp.fc1": "mlp.fc1", "mlp.fc2": "mlp.fc2",
                 "self_attn.out_proj": "attn.proj"}
_SIGLIP_HEAD = {"probe": "attn_pool.latent", "attention.out_proj": "attn_pool.proj", "layernorm": "attn_pool.norm",
                "mlp.fc1": "attn_pool.mlp.fc1", "mlp.fc2": "attn_pool.mlp.fc2"}


def siglip_filter(ckpt: Any, options: dict[str, Any]) -> tuple[StateDict, list[str]]:
    """Hugging Face SigLIP (``vision_model.*``) or timm-named SigLIP -> timm image tower."""
    sd, _ = take_entry(ckpt, ("state_dict", "model"), "SigLIP")
    if not any(k.startswith("vision_model.") for k in sd):
        sd, notes = clean(sd, ("visual.trunk.",), ("text.", "text_model.", "logit_scale", "logit_bias", "visual.head."))
        return sd, notes
    out: StateDict = {}
    qkv: dict[tuple[str, str], dict[str, torch.Tensor]] = {}
    dropped = 0
    for k, v in sd.items():
        if not k.startswith("vision_model."):
            dropped += 1
            continue
        k2 = k[len("vision_model."):]
        if k2.startswith("embeddings.patch_embedding."):
            out["patch_embed.proj." + k2.rsplit(".", 1)[1]] = v
        elif k2 == "embeddings.position_embedding.weight":
            out["pos_embed"] = v.unsqueeze(0)
        elif k2.startswith("post_layernorm."):
            out["norm." + k2.rsplit(".", 1)[1]] = v
        elif m := re.fullmatch(r"encoder\.layers\.(\d+)\.self_attn\.([qkv])_proj\.(weight|bias)", k2):
            i, which, wb = m.groups()
            qkv.setdefault((i, wb), {})[which] = v
        elif m := re.fullmatch(r"encoder\.layers\.(\d+)\.(.+)\.(weight|bias)", k2):
            i, mod, wb = m.groups()
            out[f"blocks.{i}.{_SIGLIP_LAYER[mod]}.{wb}" if mod in _SIGLIP_LAYER else k] = v
        elif k2.startswith("head.attention.in_proj_"):
            wb = "weight" if k2.endswith("weight") else "bias"
            d = v.shape[0] // 3
            out[f"attn_pool.q.{wb}"], out[f"attn_pool.kv.{wb}"] = v[:d], v[d:]
        elif k2.startswith("head."):
            rest = k2[len("head."):]
            for a, b in _SIGLIP_HEAD.items():
                if rest == a or rest.startswith(a + "."):
                    out[b + rest[len(a):]] = v
                    break
            else:
                out[k] = v
        else:
            out[k] = v  # unknown vision key: the strict load names it
    for (i, wb), parts in qkv.items():
        if set(parts) != {"q", "k", "v"}:
            raise CheckpointError(f"SigLIP layer {i}: {wb} of q/k/v incomplete (found {sorted(parts)})")
        out[f"blocks.{i}.attn.qkv.{wb}"] = torch.cat([parts["q"], parts["k"], parts["v"]], dim=0)
    return out, [f"mapped vision_model.* from Hugging Face SigLIP names to timm names (q/k/v fused); "
                 f"dropped {dropped} text-tower keys"]


_CLIP_URI = ("hf://timm/vit_base_patch16_clip_224.openai@977e3dd0ec55ab8da155f2fbeb6b5f54948b6e3d/"
             "open_clip_model.safetensors")
_CLIP_SHA = "4b8699299b1e8997753c64b052ba32031449d5d853f55a039148560ee02b820f"


def _register() -> None:
    register_spec(ZooSpec(
        name="dinov2", method="DINOv2", arch="vit_small_patch14_dinov2", build=build_dinov2_s14, wrap=ZooViT,
        preprocessing=imagenet_preprocessing(interpolation="bicubic"), checkpoint_filter=dinov2_filter,
        layout="a bare backbone state dict (dinov2_vits14_pretrain.pth)", native_size=518, patch_size=14,
        pos_interpolation="dinov2",
        published=PublishedWeights("https://dl.fbaipublicfiles.com/dinov2/dinov2_vits14/dinov2_vits14_pretrain.pth",
                                   homepage="https://github.com/facebookresearch/dinov2"),
        homepage="https://github.com/facebookresearch/dinov2",
    ), "DINOv2 ViT-S/14 (pos_embed resampled from 518 to the input size)")
    register_spec(ZooSpec(
        name="clip", method="CLIP", arch="vit_base_patch16_clip_quickgelu_224", build=build_clip_b16, wrap=ZooViT,
        preprocessing=Preprocessing(input_size=224, resize=224, mean=CLIP_MEAN, std=CLIP_STD, interpolation="bicubic"),
        checkpoint_filter=clip_filter, layout="an OpenAI-layout CLIP state dict (visual.*; open_clip files)",
        pools=("cls", "mean", "proj"),
        published=PublishedWeights(_CLIP_URI, sha256=_CLIP_SHA, homepage="https://github.com/openai/CLIP"),
        homepage="https://github.com/mlfoundations/open_clip",
    ), "CLIP ViT-B/16 OpenAI image tower (ln_post CLS; pool=proj for the 512-d embedding)")
    register_spec(ZooSpec(
        name="siglip", method="SigLIP", arch="vit_base_patch16_siglip_224", build=build_siglip_b16, wrap=ZooViT,
        preprocessing=Preprocessing(input_size=224, resize=None, crop="none", mean=(0.5, 0.5, 0.5),
                                    std=(0.5, 0.5, 0.5), interpolation="bicubic"),
        checkpoint_filter=siglip_filter, layout="a Hugging Face SigLIP state dict (vision_model.*) or timm names",
        pools=("map", "mean"),
        published=PublishedWeights("hf://google/siglip-base-patch16-224/model.safetensors",
                                   homepage="https://huggingface.co/google/siglip-base-patch16-224"),
        homepage="https://github.com/google-research/big_vision",
    ), "SigLIP ViT-B/16 224 image tower (attention-pool head; pool=mean)")


_register()
