"""The MAE-format family: ToBo, MAE, SiamMAE, RSP, CropMAE in ViT-S/16, B/16, L/16.

All five training codebases descend from facebookresearch/mae and save
``{'model': state_dict, 'optimizer', 'epoch', 'scaler', 'args'}`` (``args`` an
``argparse.Namespace``), with the encoder under timm's key names next to the pretraining
decoder. The filter takes ``model``, strips ``module.``, and drops the method's
non-encoder keys (docs/adding-a-backbone.md, "File layouts the built-in zoo reads"): ``mask_token`` and ``decoder_*``
for all, plus ``to_prior*`` / ``to_posterior*`` for RSP's stochastic prior/posterior nets.

Names: ``<method>`` is the paper's default ViT-S/16 at 224; ``<method>_vit_b16`` and
``<method>_vit_l16`` the scalability rows. ``tobo_vit_t16``, ``mae_vit_t16`` and ``siammae_vit_t16``
are the ViT-Ti/16 at 128 px that ``evalkit pretrain pretrain=cpu_tiny`` makes (no released file). Embedding: the CLS token after the final norm
(``pool=mean``: mean of the normed patch tokens).
"""

from __future__ import annotations

from dataclasses import dataclass

from evalkit.backbones.sources import PublishedWeights
from evalkit.backbones.zoo import (
    SIZE_TITLES,
    VIT_ARCH_IDS,
    ZooSpec,
    ZooViT,
    imagenet_preprocessing,
    mae_style_filter,
    register_spec,
    vit_builder,
)

MAE_DROP = ("mask_token", "decoder_*")
MAE_LAYOUT = "{'model': state_dict, 'optimizer', 'epoch', 'scaler', 'args'} (MAE format)"


@dataclass(frozen=True)
class Method:
    """One method of the family: its title, extra non-encoder keys, and releases."""

    title: str
    drop: tuple[str, ...]
    homepage: str
    published: dict[str, PublishedWeights]
    note: str = ""


_MAE_DL = "https://dl.fbaipublicfiles.com/mae/pretrain"
METHODS: dict[str, Method] = {
    "tobo": Method("ToBo", MAE_DROP, "https://huggingface.co/taekyung-k/tobo_vit_small (announced)", {}),
    "mae": Method(
        "MAE", MAE_DROP, "https://github.com/facebookresearch/mae",
        {
            "b16": PublishedWeights(f"{_MAE_DL}/mae_pretrain_vit_base.pth",
                                    homepage="https://github.com/facebookresearch/mae"),
            "l16": PublishedWeights(f"{_MAE_DL}/mae_pretrain_vit_large.pth",
                                    homepage="https://github.com/facebookresearch/mae"),
        },
        note="published file: the ImageNet-1k release; the paper's rows use Kinetics-400 models",
    ),
    "siammae": Method("SiamMAE", MAE_DROP, "https://github.com/alexandre-eymael/CropMAE (SiamMAE reimplementation)", {}),
    "rsp": Method("RSP", (*MAE_DROP, "to_prior*", "to_posterior*"), "https://github.com/huiwon-jang/RSP", {}),
    "cropmae": Method("CropMAE", MAE_DROP, "https://github.com/alexandre-eymael/CropMAE", {}),
}


PRETRAINED_HERE = ("tobo", "mae", "siammae")
"""The methods ``evalkit pretrain`` trains, registered also as the ViT-Ti/16 of ``pretrain=cpu_tiny``."""
TINY_SIZE = 128


def _register() -> None:
    for key, m in METHODS.items():
        for size in ("s16", "b16", "l16", "t16"):
            if size == "t16" and key not in PRETRAINED_HERE:
                continue
            name = key if size == "s16" else f"{key}_vit_{size}"
            tiny = size == "t16"  # 128 px: resize 146 (the 256/224 ratio), centre crop 128
            spec = ZooSpec(
                name=name, method=m.title, arch=VIT_ARCH_IDS[size], build=vit_builder(size), wrap=ZooViT,
                preprocessing=imagenet_preprocessing(**(dict(input_size=TINY_SIZE, resize=146) if tiny else {})),
                checkpoint_filter=mae_style_filter(m.drop, f"{m.title} (MAE-format)"),
                layout=MAE_LAYOUT, published=m.published.get(size), homepage=m.homepage,
                native_size=TINY_SIZE if tiny else 224,
            )
            extra = f"; {m.note}" if m.note and size in m.published else ""
            register_spec(spec, f"{m.title} {SIZE_TITLES[size]} from its MAE-format training file{extra}")


_register()
