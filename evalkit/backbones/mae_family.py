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

The ToBo names also read ``evalkit pretrain``'s bottleneck ablation (``pretrain.num_bottleneck=B`` > 1): its
encoder has ``B - 1`` learnable register tokens (``reg_token``, ``[1, B - 1, D]``) after the CLS token
and gives them no position (the CLS takes ``pos_embed[:, :1]``, the patches ``pos_embed[:, 1:]``). The
count comes from the file (``reg_token``'s shape), so the names stay; the network is timm's ViT with
``reg_tokens=B - 1``, whose ``pos_embed`` has a row per prefix token, and the filter inserts a zero row
per register after the CLS row (:func:`~evalkit.backbones.pos_embed.insert_register_rows`): the same
sums, exactly. It is recorded in the weights notes and the identity (``reg_tokens``); interpolation and
patch tokens skip every prefix token (CLS and registers).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from evalkit.backbones.pos_embed import insert_register_rows
from evalkit.backbones.sources import PublishedWeights
from evalkit.backbones.zoo import (
    SIZE_TITLES,
    VIT_ARCH_IDS,
    Filter,
    StateDict,
    ZooSpec,
    ZooViT,
    imagenet_preprocessing,
    mae_style_filter,
    register_spec,
    vit_builder,
)
from evalkit.errors import CheckpointError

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


def register_filter(base: Filter) -> Filter:
    """``base``, then ToBo's register tokens, if the file has them (:func:`with_registers`)."""

    def _filter(ckpt: Any, options: dict[str, Any]) -> tuple[StateDict, list[str]]:
        sd, notes = base(ckpt, options)
        sd, more = with_registers(sd, getattr(ckpt.get("args") if isinstance(ckpt, dict) else None,
                                              "num_bottleneck", None))
        return sd, notes + more

    return _filter


def with_registers(sd: StateDict, bottleneck: Any = None) -> tuple[StateDict, list[str]]:
    """A state dict with ``reg_token`` ``[1, R, D]`` gets R zero rows in ``pos_embed`` after the CLS row.

    ``bottleneck``: the checkpoint's ``args.num_bottleneck`` where it has one (must be R + 1).

    Raises:
        CheckpointError: a ``reg_token`` of another shape, or a count the ``args`` contradict (one line).
    """
    said = bottleneck if isinstance(bottleneck, int) and not isinstance(bottleneck, bool) else None
    reg = sd.get("reg_token")
    if reg is None:
        if said is not None and said > 1:
            raise CheckpointError(f"the checkpoint's args say num_bottleneck={said}, but its encoder has no reg_token")
        return sd, []
    ref = sd.get("cls_token", sd.get("pos_embed"))
    width = int(ref.shape[-1]) if ref is not None and ref.ndim else None
    if reg.ndim != 3 or reg.shape[0] != 1 or reg.shape[1] < 1 or (width is not None and reg.shape[2] != width):
        raise CheckpointError(f"reg_token of shape {tuple(reg.shape)} is not [1, R, {width or 'D'}] "
                              f"(R >= 1 register tokens of the encoder's width)")
    n = int(reg.shape[1])
    if said is not None and said != n + 1:
        raise CheckpointError(f"reg_token holds {n} register token(s), but the checkpoint's args say "
                              f"num_bottleneck={said} ({said - 1} register(s))")
    out = dict(sd)
    if sd.get("pos_embed") is not None and sd["pos_embed"].ndim == 3:
        out["pos_embed"] = insert_register_rows(sd["pos_embed"], n)
    return out, [f"{n} register token(s) (reg_token, num_bottleneck={n + 1}) after the CLS, without position: "
                 f"{n} zero row(s) inserted into pos_embed after its CLS row"]


def register_count(sd: StateDict) -> dict[str, Any]:
    """The timm keywords for the registers of a filtered state dict (:attr:`ZooSpec.arch_from_weights`)."""
    return {"reg_tokens": int(sd["reg_token"].shape[1])} if "reg_token" in sd else {}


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
            base = mae_style_filter(m.drop, f"{m.title} (MAE-format)")
            spec = ZooSpec(
                name=name, method=m.title, arch=VIT_ARCH_IDS[size], build=vit_builder(size), wrap=ZooViT,
                preprocessing=imagenet_preprocessing(**(dict(input_size=TINY_SIZE, resize=146) if tiny else {})),
                checkpoint_filter=register_filter(base) if key == "tobo" else base,
                arch_from_weights=register_count if key == "tobo" else None,
                layout=MAE_LAYOUT, published=m.published.get(size), homepage=m.homepage,
                native_size=TINY_SIZE if tiny else 224,
            )
            extra = f"; {m.note}" if m.note and size in m.published else ""
            register_spec(spec, f"{m.title} {SIZE_TITLES[size]} from its MAE-format training file{extra}")


_register()
