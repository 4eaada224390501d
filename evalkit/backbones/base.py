"""The backbone contract: a frozen encoder from uint8 frames to embeddings.

A backbone declares what it is (architecture, embedding size, preprocessing as data,
where its weights came from) and embeds batches of frames on tensors, in eval mode,
under ``torch.inference_mode()``.
"""

from __future__ import annotations

import contextlib
import hashlib
from dataclasses import asdict, dataclass, field, replace
from typing import Any, Callable, ClassVar

import torch
import torch.nn.functional as F

from evalkit.backbones.precision import PRECISIONS

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


@dataclass(frozen=True)
class Preprocessing:
    """How a uint8 frame becomes the network's input tensor.

    The default is the protocol of R3M and CortexBench: resize the shorter side to 256,
    centre-crop 224, scale to [0, 1], normalise with ImageNet mean/std.

    Attributes:
        input_size: Side of the square network input.
        resize: Shorter side after resizing, before the crop; ``None`` skips resizing.
        crop: ``"center"`` crops ``input_size`` from the middle; ``"none"`` resizes to
            ``input_size`` directly.
        mean: Per-channel mean subtracted after scaling.
        std: Per-channel std divided after subtracting the mean.
        interpolation: ``"bilinear"`` or ``"bicubic"`` (antialiased when downsampling).
        scale: Multiplier applied to the uint8 values first (1/255, or 1.0 for 0-255 input).
    """

    input_size: int = 224
    resize: int | None = 256
    crop: str = "center"
    mean: tuple[float, float, float] = IMAGENET_MEAN
    std: tuple[float, float, float] = IMAGENET_STD
    interpolation: str = "bilinear"
    scale: float = 1.0 / 255.0

    def as_dict(self) -> dict[str, Any]:
        """Plain-data form, for records and cache keys."""
        return asdict(self)

    def __call__(self, images: torch.Tensor) -> torch.Tensor:
        """Turn ``uint8 [B, 3, H, W]`` into normalised ``float32 [B, 3, S, S]``."""
        if images.dtype != torch.uint8 or images.ndim != 4 or images.shape[1] != 3:
            raise ValueError(f"expected uint8 [B, 3, H, W], got {images.dtype} {tuple(images.shape)}")
        x = images.float()
        h, w = x.shape[-2:]
        if self.crop == "none":
            if (h, w) != (self.input_size, self.input_size):
                x = _resize(x, (self.input_size, self.input_size), self.interpolation)
        else:
            if self.resize is not None and min(h, w) != self.resize:
                s = self.resize / min(h, w)
                x = _resize(x, (round(h * s), round(w * s)), self.interpolation)
            h, w = x.shape[-2:]
            if min(h, w) < self.input_size:
                raise ValueError(f"frame {h}x{w} smaller than the crop {self.input_size}")
            top, left = (h - self.input_size) // 2, (w - self.input_size) // 2
            x = x[..., top : top + self.input_size, left : left + self.input_size]
        return self.normalise(x)

    def resized(self, images: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
        """``uint8 [B, 3, H, W]`` resized to ``size`` (height, width) with this interpolation, no
        crop, then scaled and normalised: ``float32 [B, 3, *size]`` (dense features at any size)."""
        if images.dtype != torch.uint8 or images.ndim != 4 or images.shape[1] != 3:
            raise ValueError(f"expected uint8 [B, 3, H, W], got {images.dtype} {tuple(images.shape)}")
        x = images.float()
        if tuple(x.shape[-2:]) != tuple(size):
            x = _resize(x, tuple(size), self.interpolation)
        return self.normalise(x)

    def normalise(self, x: torch.Tensor) -> torch.Tensor:
        """Float frames in 0-255 -> scaled by :attr:`scale`, minus :attr:`mean`, over :attr:`std`."""
        x = x * self.scale
        mean = torch.tensor(self.mean, dtype=x.dtype).view(1, 3, 1, 1)
        std = torch.tensor(self.std, dtype=x.dtype).view(1, 3, 1, 1)
        return (x - mean) / std


def _resize(x: torch.Tensor, size: tuple[int, int], mode: str) -> torch.Tensor:
    down = size[0] < x.shape[-2] or size[1] < x.shape[-1]
    out = F.interpolate(x, size=size, mode=mode, align_corners=False, antialias=down)
    return out.clamp(0, 255)


@dataclass
class WeightsInfo:
    """Where a backbone's weights came from.

    Attributes:
        source: ``"random(seed=0)"``, a file path, or a URL.
        sha256: sha256 of the weights file, or of the tensors for random weights.
        notes: Anything done on load (prefixes stripped, keys dropped, interpolation).
    """

    source: str
    sha256: str
    notes: list[str] = field(default_factory=list)


class Backbone(torch.nn.Module):
    """A frozen image encoder with declared preprocessing.

    Subclasses implement :meth:`forward_features` on preprocessed float input and return
    ``[B, embed_dim]``.

    Args:
        name: Registered name.
        arch: Architecture id, e.g. ``vit_small_patch16_224``.
        embed_dim: Size of the embedding.
        preprocessing: How frames become input.
        weights: Where the weights came from.
        precision: ``"fp32"`` or ``"bf16"`` (bf16 autocast; recorded, part of cache keys).
        batch_size: Frames per forward pass in :meth:`embed`.
    """

    inputs: ClassVar[str] = "pixels"
    """What the backbone reads: ``pixels`` (rendered frames), or ``state`` (the state oracle,
    :mod:`evalkit.backbones.state`: the environment's observation, nothing rendered)."""

    def __init__(
        self,
        name: str,
        arch: str,
        embed_dim: int,
        preprocessing: Preprocessing,
        weights: WeightsInfo,
        precision: str = "fp32",
        batch_size: int = 64,
    ):
        super().__init__()
        if precision not in PRECISIONS:
            raise ValueError(f"unknown precision '{precision}'; choose one of: {', '.join(PRECISIONS)} "
                             "(precision=auto is resolved by create_backbone)")
        self.name = name
        self.arch = arch
        self.embed_dim = embed_dim
        self.preprocessing = preprocessing
        self.weights = weights
        self.precision = precision
        self.batch_size = batch_size
        # how the precision was chosen: {"requested": "auto", "probe": {...}} (create_backbone), else None
        self.precision_choice: dict[str, Any] | None = None

    def forward_features(self, x: torch.Tensor) -> torch.Tensor:
        """Embed preprocessed input ``float [B, 3, S, S]`` -> ``[B, embed_dim]``."""
        raise NotImplementedError

    @property
    def device(self) -> torch.device:
        """The device the parameters live on."""
        p = next(self.parameters(), None)
        return p.device if p is not None else torch.device("cpu")

    def embed(self, images: torch.Tensor) -> torch.Tensor:
        """Embed ``uint8 [B, 3, H, W]`` frames -> ``float32 [B, embed_dim]`` on the CPU.

        Runs in eval mode under ``torch.inference_mode()``, in chunks of ``batch_size``.
        """
        outs = self._batched(images, self.preprocessing, self.forward_features)
        if not outs:
            return torch.empty(0, self.embed_dim)
        return torch.cat(outs)

    def _batched(self, images: torch.Tensor, prepare: Callable[[torch.Tensor], torch.Tensor],
                 forward: Callable[[torch.Tensor], torch.Tensor]) -> list[torch.Tensor]:
        """``forward(prepare(chunk))`` per chunk of ``batch_size`` frames, in eval mode under
        ``torch.inference_mode()`` (and bf16 autocast for ``precision="bf16"``), each as float32 on the CPU."""
        self.eval()
        outs = []
        dev = self.device
        autocast = (
            torch.autocast(device_type=dev.type, dtype=torch.bfloat16)
            if self.precision == "bf16"
            else contextlib.nullcontext()
        )
        with torch.inference_mode(), autocast:
            for i in range(0, images.shape[0], self.batch_size):
                x = prepare(images[i : i + self.batch_size]).to(dev)
                outs.append(forward(x).float().cpu())
        return outs

    def forward_patches(self, x: torch.Tensor) -> torch.Tensor:
        """Patch tokens of preprocessed input ``float [B, 3, H, W]`` -> ``[B, H/p, W/p, D]``.

        ``H`` and ``W`` are multiples of the patch size and need not be the backbone's own
        input size (ViTs interpolate their position embedding to the grid). Backbones without
        a patch grid do not override this.
        """
        from evalkit.errors import EvalkitError

        raise EvalkitError(f"backbone {self.name} ({self.arch}) has no patch tokens (label propagation needs a "
                           f"ViT backbone)")

    def patch_tokens(self, images: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
        """Patch tokens of ``uint8 [B, 3, H, W]`` frames resized to ``size`` (height, width) -> ``float32
        [B, h, w, D]`` on the CPU, with this backbone's scaling, normalisation and interpolation (no crop).

        Runs in eval mode under ``torch.inference_mode()`` in chunks of ``batch_size``, as :meth:`embed`.
        """
        if images.dtype != torch.uint8 or images.ndim != 4 or images.shape[1] != 3:
            raise ValueError(f"expected uint8 [B, 3, H, W], got {images.dtype} {tuple(images.shape)}")
        return torch.cat(self._batched(images, lambda x: self.preprocessing.resized(x, size), self.forward_patches))

    def identity(self) -> dict[str, Any]:
        """Everything that determines the embeddings; the embedding cache keys on it."""
        return {
            "name": self.name,
            "arch": self.arch,
            "embed_dim": self.embed_dim,
            "weights_sha256": self.weights.sha256,
            # the tensors actually loaded: one file can hold several networks (DINO's teacher and student)
            "tensors_sha256": self.tensors_sha256(),
            "preprocessing": self.preprocessing.as_dict(),
            "precision": self.precision,
            "pool": getattr(self, "pool", None),
        }

    def tensors_sha256(self) -> str:
        """sha256 of the network's tensors (:func:`tensor_sha256`), computed once."""
        cached = self.__dict__.get("_tensors_sha256")
        if cached is None:
            cached = tensor_sha256(self.state_dict())
            self.__dict__["_tensors_sha256"] = cached
        return cached

    def with_preprocessing(self, **changes: Any) -> "Backbone":
        """Change preprocessing fields in place (e.g. ``resize=None``); returns self."""
        self.preprocessing = replace(self.preprocessing, **changes)
        return self


def tensor_sha256(state_dict: dict[str, torch.Tensor]) -> str:
    """sha256 over the names and bytes of a state dict's tensors, in key order.

    Networks built on the ``meta`` device (for listings) have no bytes: ``"meta"``.
    """
    if any(t.is_meta for t in state_dict.values()):
        return "meta"
    h = hashlib.sha256()
    for k in sorted(state_dict):
        t = state_dict[k].detach().cpu().contiguous()
        h.update(k.encode())
        h.update(str(tuple(t.shape)).encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()


def timm_init_kwargs() -> dict[str, str]:
    """Keywords for a timm ViT built here: ``weight_init="skip"`` under ``torch.device("meta")``.

    A network built on the ``meta`` device (to load a checkpoint into, or to count its size) has no
    values, so timm's initialisation would only cost time: its truncated normals run through torch's
    reference decompositions there, ~0.2 s a ViT-L and 8 s for the zoo's listing. Built anywhere else
    (``weights=random``) the network is initialised as timm initialises it.
    """
    return {"weight_init": "skip"} if torch.empty(0).is_meta else {}
