"""Measured size and cost of each backbone, for ``python -m evalkit backbones``.

Parameters and multiply-accumulates are measured, not typed in: the network is built on
the ``meta`` device (no memory, no initialisation time, so ViT-L and ResNet-50 list in
well under a second) and one ``[1, 3, S, S]`` input at the backbone's own resolution is
traced under :class:`torch.utils.flop_counter.FlopCounterMode`. That counter reports
FLOPs with a multiply-add as 2; the papers' "GFLOPs" for ViTs (4.6 for ViT-S/16 at 224)
are multiply-accumulates, so we report ``MACs = FLOPs / 2``. Attention is counted through
its matrix products (timm's fused attention is switched off while counting, so the
count does not depend on which SDPA kernel a device would pick).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import torch
from torch.utils.flop_counter import FlopCounterMode

from evalkit.backbones.base import Backbone, WeightsInfo
from evalkit.backbones.registry import backbone_entry, list_backbones
from evalkit.errors import EvalkitError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class BackboneFigures:
    """One row of the backbone listing.

    Attributes:
        name: Registered name.
        arch: Architecture id.
        params: Parameters of the encoder that embeds (text towers and heads excluded).
        gmacs: Multiply-accumulates per image at ``input_size``, in units of 1e9.
        embed_dim: Embedding size with the default pool.
        input_size: The backbone's own input resolution.
        weights: The default weights source (published file, ``random``, or what to pass).
        present: ``"yes"``/``"no"`` for a published file on disk, ``"-"`` where none applies.
    """

    name: str
    arch: str
    params: int
    gmacs: float
    embed_dim: int
    input_size: int
    weights: str
    present: str


def build_on_meta(name: str) -> Backbone:
    """The backbone ``name`` with its default options, built on the ``meta`` device."""
    entry = backbone_entry(name)
    spec = entry.spec
    if spec is not None:
        size = spec.preprocessing.input_size
        with torch.device("meta"):
            net = spec.build(size)
        return spec.wrap(net, name=spec.name, arch=spec.arch, preprocessing=spec.preprocessing,
                         weights=WeightsInfo("meta", "meta"), pool=spec.pools[0])
    with torch.device("meta"):
        try:
            return entry.factory(weights="random")
        except EvalkitError:  # a plug-in that does not know "random"
            return entry.factory(weights=None)


_MACS_CACHE: dict[tuple[Any, ...], int] = {}


def count_macs(model: Backbone, input_size: int) -> int:
    """Multiply-accumulates of one forward of ``model`` on a ``[1, 3, S, S]`` input.

    Backbones of one architecture (the same class, module tree and tensor shapes, embedding
    rule and input size) are traced once per process: the zoo lists many methods per ViT.
    """
    shapes = tuple((k, tuple(t.shape)) for k, t in model.state_dict().items())
    key = (type(model).__qualname__, repr(model), shapes, getattr(model, "pool", None), input_size)
    if key not in _MACS_CACHE:
        _MACS_CACHE[key] = _trace_macs(model, input_size)
    return _MACS_CACHE[key]


def _trace_macs(model: Backbone, input_size: int) -> int:
    for p in model.parameters():  # the counter's module tracker hooks tensors that need grad
        p.requires_grad_(False)
    fused = [(m, m.fused_attn) for m in model.modules() if hasattr(m, "fused_attn")]
    for m, _ in fused:
        m.fused_attn = False
    try:
        x = torch.empty(1, 3, input_size, input_size, device=model.device)
        counter = FlopCounterMode(display=False)
        with counter, torch.no_grad():
            model.forward_features(x)
        return counter.get_total_flops() // 2
    finally:
        for m, v in fused:
            m.fused_attn = v


def measure(name: str) -> BackboneFigures:
    """Measure the backbone ``name`` (parameters, GMACs, embedding size) and its weights status."""
    from evalkit.backbones.sources import is_present

    entry = backbone_entry(name)
    model = build_on_meta(name)
    size = model.preprocessing.input_size
    macs = count_macs(model, size) if model.inputs == "pixels" else 0  # the state oracle runs no network
    params = sum(p.numel() for p in model.parameters())
    spec = entry.spec
    if spec is not None and spec.published is not None:
        weights, present = spec.published.uri, "yes" if is_present(spec.published.uri) else "no"
    elif spec is not None:
        weights, present = "none published: pass backbone.weights=", "-"
    else:
        weights, present = _generic_weights(entry), "-"
    return BackboneFigures(name, entry.arch or model.arch, params, macs / 1e9, model.embed_dim, size, weights, present)


def _generic_weights(entry: Any) -> str:
    """What a backbone without a zoo spec uses when given no weights (it may refuse)."""
    try:
        with torch.device("meta"):
            model = entry.factory(weights=None)
    except EvalkitError:
        return "needs backbone.weights="
    except Exception as exc:  # noqa: BLE001 - a listing must not fail on one plug-in
        return f"? ({type(exc).__name__})"
    return model.weights.source if model.weights.source != "meta" else "random"


def format_params(n: int) -> str:
    """``21.7M``, ``11.2M``, ``35.1K``, ``512``: readable at every size."""
    if n >= 1e6:
        return f"{n / 1e6:.1f}M"
    if n >= 1e3:
        return f"{n / 1e3:.1f}K"
    return str(n)


def format_gmacs(g: float) -> str:
    """``4.60`` for paper-sized networks; two significant digits below 0.01 (``0.00014``)."""
    if g >= 0.01 or g == 0:
        return f"{g:.2f}"
    return f"{g:.2g}" if g >= 1e-4 else f"{g:.1e}"


def backbone_table(names: list[str] | None = None) -> list[str]:
    """Lines of ``python -m evalkit backbones``: a header, then one line per backbone."""
    rows: list[Any] = []
    for name in names or list_backbones():
        try:
            rows.append(measure(name))
        except Exception as exc:  # a broken plug-in must not hide the others
            log.warning("cannot measure backbone %s: %s", name, exc)
            rows.append(name)
    width = max([len(r.name) if isinstance(r, BackboneFigures) else len(r) for r in rows] + [8])
    archw = max([len(r.arch) for r in rows if isinstance(r, BackboneFigures)] + [4])
    lines = [f"{'name':<{width}}  {'architecture':<{archw}}  {'params':>7}  {'GMACs':>7}  {'dim':>4}  "
             f"{'input':>5}  {'local':<5}  weights"]
    for r in rows:
        if not isinstance(r, BackboneFigures):
            lines.append(f"{r:<{width}}  (could not be built; see the warning)")
            continue
        lines.append(f"{r.name:<{width}}  {r.arch:<{archw}}  {format_params(r.params):>7}  {format_gmacs(r.gmacs):>7}  "
                     f"{r.embed_dim or 'obs':>4}  {r.input_size:>5}  {r.present:<5}  {r.weights}")
    return lines
