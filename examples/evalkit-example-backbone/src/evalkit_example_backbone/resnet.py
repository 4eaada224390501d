"""``example_resnet18``: torchvision's supervised ImageNet-1k ResNet-18 as an evalkit backbone.

Everything evalkit needs to know is declared as data in :data:`SPEC`:

- the architecture: timm's ``resnet18`` without its classifier (same key names as
  torchvision's, so torchvision's released file loads as it is);
- the preprocessing: resize the shorter side to 256 (bilinear), centre-crop 224,
  ImageNet mean/std, as torchvision's ``ResNet18_Weights.IMAGENET1K_V1`` transforms;
- the embedding rule: the 512-d global average of the last feature map (``pool=avg``);
- the checkpoint filter: the file layout this backbone reads, turned into the network's
  keys, followed by evalkit's strict load;
- the published file, downloaded by ``backbone.weights=published``.

The factory is registered with evalkit's :func:`~evalkit.backbones.register_backbone`;
:func:`~evalkit.backbones.make_zoo_backbone` does the rest the way it does for every
built-in backbone (refusal without weights, weights sources, sha256, strict loading).
"""

from __future__ import annotations

from typing import Any

import torch

from evalkit.backbones import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    Backbone,
    Preprocessing,
    PublishedWeights,
    ZooSpec,
    clean,
    make_zoo_backbone,
    register_backbone,
    take_entry,
)

NAME = "example_resnet18"
HOMEPAGE = "https://pytorch.org/vision/stable/models/generated/torchvision.models.resnet18.html"


def build_resnet18(input_size: int) -> torch.nn.Module:
    """timm's ResNet-18 without classifier (``fc`` is an identity): randomly initialised.

    Convolutional, so the input size does not change the network.
    """
    import timm

    return timm.create_model("resnet18", pretrained=False, num_classes=0)


class ResNetEncoder(Backbone):
    """A ResNet whose embedding is the global average of its last feature map.

    Args:
        net: The network from :func:`build_resnet18`.
        pool: The embedding rule; only ``"avg"``.
        options: The spec's extra options (none here).
        **kwargs: :class:`~evalkit.backbones.Backbone`'s arguments (name, arch,
            preprocessing, weights, precision, batch_size).
    """

    def __init__(self, net: torch.nn.Module, pool: str = "avg", options: dict[str, Any] | None = None,
                 **kwargs: Any):
        super().__init__(embed_dim=net.num_features, **kwargs)
        self.net = net
        self.pool = pool

    def forward_features(self, x: torch.Tensor) -> torch.Tensor:
        """Preprocessed ``float [B, 3, 224, 224]`` -> ``[B, 512]``."""
        return self.net.forward_features(x).mean(dim=(2, 3))


def resnet_filter(ckpt: Any, options: dict[str, Any]) -> tuple[dict[str, torch.Tensor], list[str]]:
    """torchvision/timm ResNet-18 file -> the encoder's state dict, with notes of what was done.

    Reads a bare state dict (torchvision's release) or one under ``state_dict``/``model``
    (training scripts), strips ``module.`` (DataParallel/DDP), drops the classifier
    ``fc.*``. Files saved before PyTorch 0.4.1 have no BatchNorm ``num_batches_tracked``
    counters: those are set to 0 and noted (the counter plays no part in an eval-mode
    forward). Everything else is left to the strict load to check.
    """
    sd, entry = take_entry(ckpt, ("state_dict", "model"), "ResNet-18")
    notes = [f"encoder from the '{entry}' entry"] if entry else []
    sd, more = clean(sd, ("module.",), ("fc.",))
    notes += more
    counters = [k[: -len("running_mean")] + "num_batches_tracked" for k in sd if k.endswith(".running_mean")]
    absent = [k for k in counters if k not in sd]
    if absent:
        sd = {**sd, **{k: torch.tensor(0, dtype=torch.long) for k in absent}}
        notes.append(f"set {len(absent)} absent BatchNorm num_batches_tracked counters to 0")
    return sd, notes


SPEC = ZooSpec(
    name=NAME,
    method="ResNet-18 (torchvision, supervised ImageNet-1k)",
    arch="resnet18",
    build=build_resnet18,
    wrap=ResNetEncoder,
    preprocessing=Preprocessing(input_size=224, resize=256, crop="center", mean=IMAGENET_MEAN, std=IMAGENET_STD,
                                interpolation="bilinear"),
    checkpoint_filter=resnet_filter,
    layout="a torchvision/timm ResNet-18 state dict (conv1, bn1, layer1-4, fc), bare or under 'state_dict'/'model'",
    pools=("avg",),
    native_size=None,  # no position embedding: any input size works without interpolation
    # torchvision's file name carries the first 8 hex digits of the file's sha256.
    published=PublishedWeights("https://download.pytorch.org/models/resnet18-f37072fd.pth", sha256="f37072fd",
                               homepage=HOMEPAGE),
    homepage=HOMEPAGE,
)


@register_backbone(NAME, arch=SPEC.arch, spec=SPEC,
                   description="ResNet-18, torchvision ImageNet-1k weights (example plug-in; 512-d average pool)")
def example_resnet18(weights: str | None = None, **overrides: Any) -> Backbone:
    """ResNet-18, torchvision ImageNet-1k weights (example plug-in; 512-d average pool).

    Args:
        weights: A local path, https URL, ``hf://<repo>/<file>``, ``"published"``, or
            ``"random"``; ``None`` uses the published file if it is already downloaded.
        **overrides: ``precision``, ``batch_size``, preprocessing fields.
    """
    return make_zoo_backbone(SPEC, weights, **overrides)
