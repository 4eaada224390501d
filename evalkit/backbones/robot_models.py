"""Robot representation models of the paper's comparison table: R3M, VC-1, MVP.

- **R3M** (facebookresearch/r3m), ResNet-50. Its file is ``{'r3m': state_dict, ...}``
  saved from a ``DataParallel`` model: the visual encoder is ``module.convnet.*`` (a
  torchvision ResNet-50 with ``fc = Identity``); the language parts ``module.lang_enc.*``
  and ``module.lang_rew.*`` are dropped (R3M's own ``remove_language_head``). R3M takes
  unnormalised 0-255 input and normalises inside the model (``/255`` then ImageNet
  mean/std), so its preprocessing here scales by 1 with zero mean and unit std, and the
  network does the rest, as R3M's ``forward`` does. Embedding: the 2048-d pooled feature.
- **VC-1** (facebookresearch/eai-vc), ViT-B/16 (``vc1``) and ViT-L/16 (``vc1_vit_l16``):
  MAE-format ``{'model': ...}``; ``decoder*`` and ``mask_token`` dropped; CLS after the
  final norm; Resize 256 (bicubic), CenterCrop 224, ImageNet normalisation (``vit_transforms``).
- **MVP** (ir413/mvp), ViT-S/16 (``mvp``) and ViT-B/16 (``mvp_vit_b16``): MAE-format;
  MVP's ``vit_s16`` has 12 heads (head dim 32), which the architecture follows.
"""

from __future__ import annotations

from typing import Any

import torch

from evalkit.backbones.base import IMAGENET_MEAN, IMAGENET_STD, Backbone, Preprocessing
from evalkit.backbones.sources import PublishedWeights
from evalkit.backbones.zoo import (VIT_ARCH_IDS, StateDict, ZooSpec, ZooViT, clean, imagenet_preprocessing,
                                   mae_style_filter, register_spec, take_entry, vit_builder)

# ---- R3M ----------------------------------------------------------------------------------


def build_r3m_resnet50(input_size: int = 224) -> torch.nn.Module:
    """torchvision ResNet-50 with ``fc = Identity`` (R3M's ``convnet``)."""
    import torchvision

    net = torchvision.models.resnet50(weights=None)
    net.fc = torch.nn.Identity()
    return net


class R3MResNet(Backbone):
    """R3M's visual encoder: 0-255 input, ``/255``, ImageNet normalisation, ResNet-50, 2048-d."""

    def __init__(self, net: torch.nn.Module, pool: str = "avg", options: dict[str, Any] | None = None, **kwargs: Any):
        super().__init__(embed_dim=2048, **kwargs)
        self.net = net
        self.pool = pool
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    def forward_features(self, x: torch.Tensor) -> torch.Tensor:
        x = (x / 255.0 - self.mean.to(x)) / self.std.to(x)
        return self.net(x)


def r3m_filter(ckpt: Any, options: dict[str, Any]) -> tuple[StateDict, list[str]]:
    """``{'r3m': state_dict}``: keep ``module.convnet.*``, drop the language encoder and reward."""
    sd, entry = take_entry(ckpt, ("r3m",), "R3M")
    notes = [f"encoder from the '{entry}' entry"] if entry else []
    sd, more = clean(sd, ("module.",), ("lang_enc.", "lang_rew."))
    notes += more
    sd, more = clean(sd, ("convnet.",), ())
    return sd, notes + more


R3M_PREPROCESSING = Preprocessing(input_size=224, resize=256, mean=(0.0, 0.0, 0.0), std=(1.0, 1.0, 1.0), scale=1.0)

_VC1_DL = "https://dl.fbaipublicfiles.com/eai-vc"
_MVP_BOX = "https://berkeley.box.com/shared/static"


def _register() -> None:
    register_spec(ZooSpec(
        name="r3m", method="R3M", arch="resnet50", build=build_r3m_resnet50, wrap=R3MResNet,
        preprocessing=R3M_PREPROCESSING, checkpoint_filter=r3m_filter,
        layout="{'r3m': {module.convnet.*, module.lang_enc.*, module.lang_rew.*}} (r3m_50 model.pt)",
        pools=("avg",), native_size=None,
        published=PublishedWeights("https://pytorch.s3.amazonaws.com/models/rl/r3m/r3m_50.pt",
                                   homepage="https://github.com/facebookresearch/r3m"),
        homepage="https://github.com/facebookresearch/r3m",
    ), "R3M ResNet-50 (0-255 input, normalised inside; language head dropped)")
    vc1_pre = imagenet_preprocessing(interpolation="bicubic")
    for size, name, file in (("b16", "vc1", "vc1_vitb.pth"), ("l16", "vc1_vit_l16", "vc1_vitl.pth")):
        register_spec(ZooSpec(
            name=name, method="VC-1", arch=VIT_ARCH_IDS[size], build=vit_builder(size), wrap=ZooViT,
            preprocessing=vc1_pre, checkpoint_filter=mae_style_filter(("mask_token", "decoder*"), "VC-1 (MAE-format)"),
            layout="{'model': state_dict, ...} (MAE format)",
            published=PublishedWeights(f"{_VC1_DL}/{file}", homepage="https://github.com/facebookresearch/eai-vc"),
            homepage="https://github.com/facebookresearch/eai-vc",
        ), f"VC-1 {'ViT-B/16' if size == 'b16' else 'ViT-L/16'} (MAE format)")
    mvp = (
        ("s16", "mvp", dict(num_heads=12), f"{_MVP_BOX}/m93ynem558jo8vltlads5rcmnahgsyzr.pth", "vits-mae-hoi"),
        ("b16", "mvp_vit_b16", {}, f"{_MVP_BOX}/0ckepd2ja3pi570z89ogd899cn387yut.pth", "vitb-mae-egosoup"),
    )
    for size, name, changes, url, tag in mvp:
        arch = VIT_ARCH_IDS[size] + (" (12 heads, MVP)" if changes else "")
        register_spec(ZooSpec(
            name=name, method="MVP", arch=arch, build=vit_builder(size, **changes), wrap=ZooViT,
            preprocessing=imagenet_preprocessing(), checkpoint_filter=mae_style_filter(("mask_token", "decoder_*"), "MVP"),
            layout="{'model': state_dict} (MAE format)",
            published=PublishedWeights(url, homepage="https://github.com/ir413/mvp"),
            homepage="https://github.com/ir413/mvp",
        ), f"MVP {'ViT-S/16' if size == 's16' else 'ViT-B/16'} ({tag})")


_register()
