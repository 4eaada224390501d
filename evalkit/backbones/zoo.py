"""The backbone zoo's machinery: one declarative spec per backbone, one factory.

A :class:`ZooSpec` says what a backbone is: its architecture (a builder), its
preprocessing, its embedding rule (the pools it offers, the first is the default), the
checkpoint filter that turns the method's official file layout into the network's keys,
the resolution its checkpoints' position embeddings are made for, and the published file,
if any. :func:`make_zoo_backbone` does the rest the same way for every backbone:

1. refuse to run without weights unless ``weights="random"`` (a published file already
   on disk is used; ``weights="published"`` downloads it);
2. resolve the weights (local path, https URL, ``hf://``; :mod:`evalkit.backbones.sources`);
3. read the file weights-only, filter it, build the network (with the settings the spec's
   ``arch_from_weights`` reads from the filtered tensors, e.g. ToBo's register count),
   interpolate the position embedding only when the requested resolution differs from the
   checkpoint's (logged, recorded in the notes), and load strictly (any other
   missing/unexpected key or shape is an error).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace
from typing import Any, Callable, Iterable

import torch

from evalkit.backbones.base import (IMAGENET_MEAN, IMAGENET_STD, Backbone, Preprocessing, WeightsInfo, tensor_sha256,
                                    timm_init_kwargs)
from evalkit.backbones.checkpoint import drop_keys, load_strict, read_checkpoint, strip_prefixes
from evalkit.backbones.pos_embed import interpolate_pos_embed, pos_embed_prefix, vit_patch_tokens
from evalkit.backbones.registry import register_backbone
from evalkit.backbones.sources import PublishedWeights, is_present, local_path, resolve_weights
from evalkit.errors import CheckpointError, EvalkitError

log = logging.getLogger(__name__)

RANDOM_SEED = 0
StateDict = dict[str, torch.Tensor]
# filter(checkpoint, options) -> (encoder state dict in the network's key names, notes)
Filter = Callable[[Any, dict[str, Any]], tuple[StateDict, list[str]]]
_PREPROC_FIELDS = set(Preprocessing.__dataclass_fields__)
_COMMON_OPTIONS = ("pool", "precision", "batch_size")
CLIP_MEAN = (0.48145466, 0.4578275, 0.40821073)
CLIP_STD = (0.26862954, 0.26130258, 0.27577711)


@dataclass(frozen=True)
class ZooSpec:
    """Everything that defines one zoo backbone.

    Attributes:
        name: Registered name (``tobo``, ``tobo_vit_b16``, ...).
        method: The method's display name (``ToBo``).
        arch: Architecture id for listings and records.
        build: ``build(input_size) -> nn.Module``, the network with random initialisation.
        wrap: The :class:`Backbone` class that embeds with the network.
        preprocessing: The backbone's own resolution, resize, crop, normalisation.
        checkpoint_filter: Official file layout -> the network's state dict.
        layout: One line describing the file layout this backbone reads.
        pools: Embedding rules on offer; the first is the default.
        native_size: Resolution the checkpoints' position embeddings are made for.
        patch_size: Patch side (for the position-embedding grid).
        pos_interpolation: ``"bicubic"`` (MAE/timm) or ``"dinov2"`` (DINOv2's own rule).
        published: The published file, where one exists.
        homepage: Where the method's weights are released (quoted in errors).
        options: Extra options ``name -> (default, choices)``, e.g. DINO's ``which``.
        arch_from_weights: ``f(filtered state dict) -> build keywords`` for what the file itself
            decides (ToBo: ``reg_tokens``, from ``reg_token``'s shape); None: ``build(input_size)``.
    """

    name: str
    method: str
    arch: str
    build: Callable[[int], torch.nn.Module]
    wrap: type[Backbone]
    preprocessing: Preprocessing
    checkpoint_filter: Filter
    layout: str
    pools: tuple[str, ...] = ("cls", "mean")
    native_size: int | None = 224
    patch_size: int = 16
    pos_interpolation: str = "bicubic"
    published: PublishedWeights | None = None
    homepage: str = ""
    options: dict[str, tuple[Any, tuple[Any, ...]]] = field(default_factory=dict)
    arch_from_weights: Callable[[StateDict], dict[str, Any]] | None = None


class ZooViT(Backbone):
    """A timm ``VisionTransformer`` with a declared embedding rule.

    Pools: ``cls`` (the CLS token after the final norm), ``mean`` (mean of the patch
    tokens after the final norm), ``proj`` / ``map`` (the network's own head on top:
    CLIP's projection of the normed CLS token, SigLIP's attention-pooling head).
    """

    def __init__(self, net: torch.nn.Module, pool: str, options: dict[str, Any] | None = None, **kwargs: Any):
        if pool in ("proj", "map"):
            dim = getattr(net.head, "out_features", net.embed_dim)
        else:
            dim = net.embed_dim
        super().__init__(embed_dim=dim, **kwargs)
        self.net = net
        self.pool = pool
        self.options = dict(options or {})

    def forward_features(self, x: torch.Tensor) -> torch.Tensor:
        tokens = self.net.forward_features(x)  # after the final norm
        if self.pool == "cls":
            return tokens[:, 0]
        if self.pool == "mean":
            return tokens[:, self.net.num_prefix_tokens:].mean(dim=1)
        return self.net.forward_head(tokens)

    pos_interpolation: str = "bicubic"
    """How :meth:`forward_patches` resamples the position embedding (the spec's rule, set by the factory)."""

    def forward_patches(self, x: torch.Tensor) -> torch.Tensor:
        return vit_patch_tokens(self.net, x, self.pos_interpolation)

    def identity(self) -> dict[str, Any]:
        ident = super().identity()
        if self.options:
            ident["options"] = dict(sorted(self.options.items()))
        if getattr(self.net, "num_reg_tokens", 0):  # only then: the keys of register-free ViTs stay as they were
            ident["reg_tokens"] = int(self.net.num_reg_tokens)
        return ident


def split_options(spec: ZooSpec, overrides: dict[str, Any]) -> tuple[dict, dict, dict]:
    """Split overrides into preprocessing fields, spec options, and backbone kwargs.

    Raises:
        EvalkitError: an unknown option, or a value outside its choices.
    """
    pre = {k: v for k, v in overrides.items() if k in _PREPROC_FIELDS}
    rest = {k: v for k, v in overrides.items() if k not in _PREPROC_FIELDS}
    opts = {}
    for key, (default, choices) in spec.options.items():
        val = rest.pop(key, None)
        val = default if val is None else val
        if choices and val not in choices:
            raise EvalkitError(f"backbone {spec.name}: unknown {key} '{val}'; choose one of: "
                               + ", ".join(map(str, choices)))
        opts[key] = val
    unknown = set(rest) - set(_COMMON_OPTIONS)
    if unknown:
        known = [*_COMMON_OPTIONS, *spec.options, *sorted(_PREPROC_FIELDS)]
        raise EvalkitError(f"unknown backbone option(s) {sorted(unknown)} for {spec.name}; known: {', '.join(known)}")
    pool = rest.get("pool") or spec.pools[0]
    if pool not in spec.pools:
        raise EvalkitError(f"backbone {spec.name}: unknown pool '{pool}'; choose one of: {', '.join(spec.pools)}")
    rest["pool"] = pool
    return pre, opts, rest


def needs_weights_message(spec: ZooSpec) -> str:
    """The refusal when no weights are given: how to pass them, and the random escape hatch."""
    msg = (f"backbone {spec.name} ({spec.method}, {spec.arch}) needs weights: pass "
           f"backbone.weights=<file path | https URL | hf://<repo>/<file>> "
           f"(python: create_backbone('{spec.name}', weights=...)); it reads {spec.layout}")
    if spec.published is not None:
        msg += (f"; the published file is {spec.published.uri}: backbone.weights=published downloads it to "
                f"{local_path(spec.published.uri)}")
    elif spec.homepage:
        msg += f"; weights are released at {spec.homepage}"
    return msg + f"; backbone.weights=random runs a randomly initialised network (a control, not {spec.method})"


def _preprocessing(spec: ZooSpec, pre: dict[str, Any]) -> Preprocessing:
    for k in ("mean", "std"):
        if k in pre and pre[k] is not None:
            pre[k] = tuple(pre[k])
    return replace(spec.preprocessing, **{k: v for k, v in pre.items() if v is not None})


def make_zoo_backbone(spec: ZooSpec, weights: str | None = None, **overrides: Any) -> Backbone:
    """Build the backbone ``spec`` describes, loading ``weights`` exactly.

    Args:
        spec: The backbone's spec.
        weights: A local path, https URL, ``hf://<repo>/<file>``, ``"published"`` (the
            published file), ``"random"`` (random init from a fixed seed), or ``None``
            (the published file if it is already on disk; otherwise an error).
        **overrides: ``pool``, ``precision``, ``batch_size``, preprocessing fields, and
            the spec's own options.

    Raises:
        EvalkitError: no weights given; CheckpointError: the file is missing, unsafe, or
        does not match the architecture.
    """
    pre, opts, rest = split_options(spec, overrides)
    preprocessing = _preprocessing(spec, pre)
    size = preprocessing.input_size
    if weights is None:
        if spec.published is not None and is_present(spec.published.uri):
            weights = spec.published.uri
            log.info("backbone %s: using the published weights already on disk (%s)", spec.name,
                     local_path(weights))
        else:
            raise EvalkitError(needs_weights_message(spec))
    if weights == "published":
        if spec.published is None:
            raise EvalkitError(f"backbone {spec.name} has no published weights file; "
                               + needs_weights_message(spec))
        weights = spec.published.uri
    if weights == "random":
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(RANDOM_SEED)
            net = spec.build(size)
        sd = net.state_dict()
        info = WeightsInfo(source=f"random(seed={RANDOM_SEED})", sha256=tensor_sha256(sd),
                           notes=[f"random initialisation: not a trained {spec.method} network"])
    else:
        net, info = _load_file(spec, str(weights), size, opts)
    model = spec.wrap(net, name=spec.name, arch=spec.arch, preprocessing=preprocessing, weights=info,
                      options=opts, **rest)
    model.pos_interpolation = spec.pos_interpolation
    return model


def _load_file(spec: ZooSpec, weights: str, size: int, opts: dict[str, Any]) -> tuple[torch.nn.Module, WeightsInfo]:
    """The network of ``spec`` at ``size`` holding the file ``weights`` (resolved, filtered, strict)."""
    published = spec.published if spec.published is not None and weights == spec.published.uri else None
    resolved = resolve_weights(weights, sha256=published.sha256 if published else None,
                               homepage=(published.homepage or spec.homepage) if published else "")
    ckpt = read_checkpoint(resolved.path)
    sd, notes = spec.checkpoint_filter(ckpt, opts)
    del ckpt
    with torch.device("meta"):
        net = build_for_weights(spec, size, sd)
    sd, pos_notes = adapt_pos_embed(spec, net, sd, size)
    load_strict(net, sd, source=str(resolved.path), assign=True)
    _check_materialised(net)
    info = WeightsInfo(source=resolved.source, sha256=resolved.sha256, notes=[*notes, *pos_notes])
    if str(resolved.path) != resolved.source:
        info.notes.insert(0, f"local file {resolved.path}")
    return net, info


def build_for_weights(spec: ZooSpec, size: int, sd: StateDict) -> torch.nn.Module:
    """``spec``'s network at ``size`` with what the filtered state dict ``sd`` decides
    (:attr:`ZooSpec.arch_from_weights`, e.g. ToBo's register count), on the current device."""
    arch = spec.arch_from_weights(sd) if spec.arch_from_weights is not None else {}
    return spec.build(size, **arch) if arch else spec.build(size)


def _check_materialised(net: torch.nn.Module) -> None:
    """After loading into a network built on ``meta``, every tensor must have come from the file."""
    left = [n for n, t in [*net.named_parameters(), *net.named_buffers()] if t.is_meta]
    if left:
        raise CheckpointError(f"tensors not set by the checkpoint: {left[:8]}")


def adapt_pos_embed(spec: ZooSpec, net: torch.nn.Module, sd: StateDict, input_size: int) -> tuple[StateDict, list[str]]:
    """Interpolate ``pos_embed`` when the requested resolution differs from the checkpoint's.

    Only a position embedding of exactly the spec's native grid is interpolated; any other
    shape is left for the strict load to report. Its rows for the prefix tokens (CLS, registers:
    :func:`~evalkit.backbones.pos_embed.pos_embed_prefix`) are kept as they are.
    """
    if "pos_embed" not in sd or not hasattr(net, "pos_embed") or spec.native_size is None:
        return sd, []
    got, want = sd["pos_embed"], net.pos_embed
    if tuple(got.shape) == tuple(want.shape) or input_size == spec.native_size:
        return sd, []
    prefix = pos_embed_prefix(net)
    old = spec.native_size // spec.patch_size
    new = tuple(net.patch_embed.grid_size)
    if got.ndim != 3 or got.shape[1] != old * old + prefix or got.shape[2] != want.shape[2]:
        return sd, []
    out = dict(sd)
    out["pos_embed"] = interpolate_pos_embed(got, old, new, prefix, spec.pos_interpolation)
    note = (f"pos_embed interpolated from a {old}x{old} grid ({spec.native_size}px) to "
            f"{new[0]}x{new[1]} ({input_size}px), {spec.pos_interpolation}")
    log.info("backbone %s: %s", spec.name, note)
    return out, [note]


# ---- helpers for filters ---------------------------------------------------------------


def is_state_dict(obj: Any) -> bool:
    """A non-empty dict whose values are all tensors."""
    return isinstance(obj, dict) and bool(obj) and all(isinstance(v, torch.Tensor) for v in obj.values())


def take_entry(ckpt: Any, entries: Iterable[str], what: str) -> tuple[StateDict, str | None]:
    """The state dict under the first of ``entries`` present, or ``ckpt`` itself if it is one.

    Raises:
        CheckpointError: naming the top-level entries that were found.
    """
    entries = tuple(entries)
    if isinstance(ckpt, dict):
        for e in entries:
            if e in ckpt and isinstance(ckpt[e], dict):
                return ckpt[e], e
    if is_state_dict(ckpt):
        return ckpt, None
    found = sorted(map(str, ckpt))[:12] if isinstance(ckpt, dict) else type(ckpt).__name__
    raise CheckpointError(f"not a {what} checkpoint: expected a state dict or one of the entries "
                          f"{list(entries)}, found {found}")


def clean(sd: StateDict, prefixes: Iterable[str] = (), drop: Iterable[str] = ()) -> tuple[StateDict, list[str]]:
    """Strip ``prefixes`` and drop ``drop`` patterns; returns the state dict and notes."""
    notes = []
    prefixes = tuple(prefixes)
    if prefixes and any(k.startswith(prefixes) for k in sd):
        sd = strip_prefixes(sd, prefixes)
        notes.append(f"stripped prefixes {', '.join(prefixes)}")
    sd, dropped = drop_keys(sd, drop)
    if dropped:
        notes.append(f"dropped {len(dropped)} non-encoder keys ({', '.join(_group(dropped))})")
    return sd, notes


def _group(keys: list[str]) -> list[str]:
    heads = []
    for k in keys:
        h = k.split(".")[0]
        if h not in heads:
            heads.append(h)
    return heads[:6] + (["..."] if len(heads) > 6 else [])


def mae_style_filter(drop: tuple[str, ...], what: str = "MAE-format") -> Filter:
    """A filter for ``{'model': state_dict, 'optimizer', 'epoch', 'scaler', 'args'}`` files."""

    def _filter(ckpt: Any, options: dict[str, Any]) -> tuple[StateDict, list[str]]:
        sd, entry = take_entry(ckpt, ("model",), what)
        notes = [f"encoder from the '{entry}' entry"] if entry else []
        sd, more = clean(sd, ("module.",), drop)
        return sd, notes + more

    return _filter


# ---- architectures -----------------------------------------------------------------------

VIT_SIZES: dict[str, dict[str, Any]] = {
    "t16": dict(patch_size=16, embed_dim=192, depth=12, num_heads=3),
    "s16": dict(patch_size=16, embed_dim=384, depth=12, num_heads=6),
    "b16": dict(patch_size=16, embed_dim=768, depth=12, num_heads=12),
    "l16": dict(patch_size=16, embed_dim=1024, depth=24, num_heads=16),
}
VIT_ARCH_IDS = {"t16": "vit_tiny_patch16_128", "s16": "vit_small_patch16_224", "b16": "vit_base_patch16_224", "l16": "vit_large_patch16_224"}
SIZE_TITLES = {"t16": "ViT-Ti/16 (128 px)", "s16": "ViT-S/16", "b16": "ViT-B/16", "l16": "ViT-L/16"}


def vit_builder(size: str, **changes: Any) -> Callable[[int], torch.nn.Module]:
    """A builder of a headless timm ViT (qkv bias, LayerNorm eps 1e-6) of ``size``; ``build(input_size,
    **more)`` takes further timm keywords (``reg_tokens``, from :attr:`ZooSpec.arch_from_weights`)."""

    def build(input_size: int, **more: Any) -> torch.nn.Module:
        from timm.models.vision_transformer import VisionTransformer

        kw = {**VIT_SIZES[size], **changes, **more}
        return VisionTransformer(img_size=input_size, num_classes=0, global_pool="token", qkv_bias=True, **kw,
                                 **timm_init_kwargs())

    return build


def imagenet_preprocessing(interpolation: str = "bilinear", **changes: Any) -> Preprocessing:
    """Resize 256 -> centre-crop 224 -> ImageNet mean/std (the CortexBench protocol)."""
    return Preprocessing(**{**dict(input_size=224, resize=256, mean=IMAGENET_MEAN, std=IMAGENET_STD,
                                   interpolation=interpolation), **changes})


def register_spec(spec: ZooSpec, description: str) -> ZooSpec:
    """Register ``spec`` under its name: ``create_backbone(spec.name, weights=...)`` builds it."""

    def factory(weights: str | None = None, **overrides: Any) -> Backbone:
        return make_zoo_backbone(spec, weights, **overrides)

    factory.__name__ = spec.name
    factory.__qualname__ = spec.name
    factory.__doc__ = description
    factory.__module__ = _caller_module()
    register_backbone(spec.name, arch=spec.arch, description=description, spec=spec)(factory)
    return spec


def _caller_module() -> str:
    import inspect

    frame = inspect.currentframe()
    try:
        f = frame.f_back.f_back if frame and frame.f_back else None
        return f.f_globals.get("__name__", __name__) if f else __name__
    finally:
        del frame

