"""Joint-embedding baselines of the paper's tables: DINO, MoCo v3, SimCLR (ViT-S/16, B/16).

File layouts:

- **DINO** (facebookresearch/dino). The released ``dino_deitsmall16_pretrain.pth`` is a
  bare state dict of the teacher backbone (timm key names). A training checkpoint
  (``checkpoint.pth``) is ``{'student', 'teacher', 'optimizer', 'epoch', 'args',
  'dino_loss', 'fp16_scaler'}``; the student is wrapped in DDP (``module.backbone.*``,
  ``module.head.*``), the teacher is not (``backbone.*``, ``head.*``). The teacher is
  taken by default, as DINO's own evaluation does; ``which=student`` selects the student.
  ``head.*`` (the DINO projection head) is dropped.
- **MoCo v3** (facebookresearch/moco-v3). ``{'epoch', 'arch', 'state_dict', 'optimizer'}``
  with ``module.base_encoder.*``, ``module.momentum_encoder.*`` and ``module.predictor.*``;
  only the base encoder is kept, without its projection head (``head.*``). MoCo v3's
  ``vit_small`` has 12 heads (head dim 32), not DeiT's 6: the architecture follows it.
- **SimCLR**. There is no official ViT SimCLR release (SimCLR v1/v2 published TF
  ResNets), so the ViT baselines are trained with third-party code. We read the layout
  these share: a timm ViT encoder state dict, bare or under ``state_dict`` (PyTorch
  Lightning / solo-learn) or ``model`` (MAE-style scripts), with ``module.``,
  ``backbone.`` or ``encoder.`` prefixes; the projection MLP (``projector.*``,
  ``head.*``), online classifier (``classifier.*``) and ``fc.*`` are dropped. Any other
  key is reported by the strict load.
"""

from __future__ import annotations

from typing import Any

from evalkit.backbones.sources import PublishedWeights
from evalkit.backbones.zoo import (SIZE_TITLES, VIT_ARCH_IDS, StateDict, ZooSpec, ZooViT, clean, imagenet_preprocessing,
                                   is_state_dict, register_spec, take_entry, vit_builder)
from evalkit.errors import CheckpointError

DINO_WHICH = ("teacher", "student")
_DINO_DL = "https://dl.fbaipublicfiles.com/dino"
_MOCO_DL = "https://dl.fbaipublicfiles.com/moco-v3"


def dino_filter(ckpt: Any, options: dict[str, Any]) -> tuple[StateDict, list[str]]:
    """DINO release (bare teacher backbone) or training checkpoint (``student``/``teacher``)."""
    which = options.get("which", "teacher")
    notes: list[str] = []
    if isinstance(ckpt, dict) and ("teacher" in ckpt or "student" in ckpt):
        if which not in ckpt or not isinstance(ckpt[which], dict):
            raise CheckpointError(f"DINO training checkpoint has no '{which}' entry; found {sorted(map(str, ckpt))}")
        sd = ckpt[which]
        notes.append(f"took the {which} network of a DINO training checkpoint")
    elif is_state_dict(ckpt):
        if which != "teacher":
            raise CheckpointError("this is a released DINO file (one network, the teacher backbone); "
                                  f"which={which} needs a training checkpoint with 'student' and 'teacher'")
        sd = ckpt
    else:
        found = sorted(map(str, ckpt))[:12] if isinstance(ckpt, dict) else type(ckpt).__name__
        raise CheckpointError(f"not a DINO checkpoint: expected a state dict or 'student'/'teacher' entries, found {found}")
    sd, more = clean(sd, ("module.", "backbone."), ("head.",))
    return sd, notes + more


def mocov3_filter(ckpt: Any, options: dict[str, Any]) -> tuple[StateDict, list[str]]:
    """MoCo v3 ``state_dict``: keep ``module.base_encoder.*`` minus its ``head.*``."""
    sd, entry = take_entry(ckpt, ("state_dict",), "MoCo v3")
    notes = [f"encoder from the '{entry}' entry"] if entry else []
    sd, more = clean(sd, ("module.",), ("momentum_encoder.", "predictor."))
    notes += more
    sd, more = clean(sd, ("base_encoder.",), ("head.",))
    return sd, notes + more


def simclr_filter(ckpt: Any, options: dict[str, Any]) -> tuple[StateDict, list[str]]:
    """A timm ViT encoder, bare or under ``state_dict``/``model``; projector/classifier dropped."""
    sd, entry = take_entry(ckpt, ("state_dict", "model"), "SimCLR (ViT)")
    notes = [f"encoder from the '{entry}' entry"] if entry else []
    sd, more = clean(sd, ("module.", "backbone.", "encoder."), ("projector.", "head.", "classifier.", "fc."))
    return sd, notes + more


def _register() -> None:
    dino_files = {"s16": "dino_deitsmall16_pretrain", "b16": "dino_vitbase16_pretrain"}
    moco_files = {"s16": "vit-s-300ep", "b16": "vit-b-300ep"}
    for size in ("s16", "b16"):
        suffix = "" if size == "s16" else f"_vit_{size}"
        f = dino_files[size]
        register_spec(ZooSpec(
            name=f"dino{suffix}", method="DINO", arch=VIT_ARCH_IDS[size], build=vit_builder(size), wrap=ZooViT,
            preprocessing=imagenet_preprocessing(), checkpoint_filter=dino_filter,
            layout="a bare state dict (release) or {'student','teacher',...} (training checkpoint)",
            published=PublishedWeights(f"{_DINO_DL}/{f}/{f}.pth", homepage="https://github.com/facebookresearch/dino"),
            homepage="https://github.com/facebookresearch/dino", options={"which": ("teacher", DINO_WHICH)},
        ), f"DINO {SIZE_TITLES[size]}: release file or training checkpoint (teacher; which=student)")
        m = moco_files[size]
        heads = 12  # MoCo v3's vit_small and vit_base both use 12 heads
        register_spec(ZooSpec(
            name=f"mocov3{suffix}", method="MoCo v3", arch=f"{VIT_ARCH_IDS[size]} (12 heads, MoCo v3)",
            build=vit_builder(size, num_heads=heads), wrap=ZooViT,
            preprocessing=imagenet_preprocessing(), checkpoint_filter=mocov3_filter,
            layout="{'state_dict': {module.base_encoder.*, module.momentum_encoder.*, module.predictor.*}, ...}",
            published=PublishedWeights(f"{_MOCO_DL}/{m}/{m}.pth.tar", homepage="https://github.com/facebookresearch/moco-v3"),
            homepage="https://github.com/facebookresearch/moco-v3",
        ), f"MoCo v3 {SIZE_TITLES[size]} (base encoder of the released state_dict)")
        register_spec(ZooSpec(
            name=f"simclr{suffix}", method="SimCLR", arch=VIT_ARCH_IDS[size], build=vit_builder(size), wrap=ZooViT,
            preprocessing=imagenet_preprocessing(), checkpoint_filter=simclr_filter,
            layout="a timm ViT state dict, bare or under 'state_dict'/'model', prefixes module./backbone./encoder.",
            homepage="no official ViT release (see docs/adding-a-backbone.md)",
        ), f"SimCLR {SIZE_TITLES[size]} (timm ViT encoder; projector dropped)")


_register()
