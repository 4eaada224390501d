"""The backbone registry: a decorator, an entry-point group, and ``create_backbone``.

A backbone is a factory function decorated with :func:`register_backbone`. Modules that
register backbones are found through the ``evalkit.backbones`` entry-point group (the
entry point names a module; importing it registers its backbones), so a separately
installed package adds backbones with no edit to evalkit.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

from evalkit.backbones.base import Backbone
from evalkit.errors import EvalkitError, UnknownNameError
from evalkit.plugins import load_modules


ENTRY_POINT_GROUP = "evalkit.backbones"
_BUILTIN_MODULES = (
    "evalkit.backbones.vit",
    "evalkit.backbones.mae_family",
    "evalkit.backbones.contrastive",
    "evalkit.backbones.robot_models",
    "evalkit.backbones.vlm",
    "evalkit.backbones.state",
)


@dataclass(frozen=True)
class BackboneEntry:
    """One registered backbone.

    Attributes:
        name: The name used on the command line.
        factory: ``factory(weights=None, **overrides) -> Backbone``.
        arch: Architecture id (for listings).
        description: One line for ``evalkit list``.
        module: The module that registered it.
        spec: The zoo spec (:class:`evalkit.backbones.zoo.ZooSpec`) for zoo backbones, else None.
    """

    name: str
    factory: Callable[..., Backbone]
    arch: str
    description: str
    module: str
    spec: Any = None


_REGISTRY: dict[str, BackboneEntry] = {}
_plugins_loaded = False


def register_backbone(
    name: str | None = None, *, arch: str = "", description: str = "", spec: Any = None
) -> Callable[[Callable[..., Backbone]], Callable[..., Backbone]]:
    """Register a backbone factory under ``name`` (default: the function's name).

    Example:
        >>> @register_backbone("my_encoder", arch="resnet18", description="my lab's encoder")
        ... def my_encoder(weights=None, **overrides) -> Backbone: ...
    """

    def deco(fn: Callable[..., Backbone]) -> Callable[..., Backbone]:
        key = name or fn.__name__
        if key in _REGISTRY and _REGISTRY[key].module != fn.__module__:
            raise EvalkitError(
                f"backbone '{key}' registered twice: by {_REGISTRY[key].module} and {fn.__module__}"
            )
        doc = (fn.__doc__ or "").strip().splitlines()
        _REGISTRY[key] = BackboneEntry(key, fn, arch, description or (doc[0] if doc else ""), fn.__module__, spec)
        return fn

    return deco


def _load_plugins() -> None:
    global _plugins_loaded
    if _plugins_loaded:
        return
    _plugins_loaded = True
    load_modules(_BUILTIN_MODULES, ENTRY_POINT_GROUP, "backbone")


def list_backbones() -> list[str]:
    """Names of all registered backbones, built-in and plug-in."""
    _load_plugins()
    return sorted(_REGISTRY)


def backbone_entry(name: str) -> BackboneEntry:
    """The registry entry for ``name``; unknown names list the known ones."""
    _load_plugins()
    if name not in _REGISTRY:
        raise UnknownNameError("backbone", name, sorted(_REGISTRY))
    return _REGISTRY[name]


def create_backbone(name: str, weights: str | None = None, device: str | None = None,
                    **overrides: Any) -> Backbone:
    """Build the backbone registered as ``name``, frozen and in eval mode.

    Args:
        name: A name from :func:`list_backbones`.
        weights: A weights file for backbones that load one (``None``: the backbone's default).
        device: Move the backbone there (``None``: stay on the CPU). ``precision="auto"`` is
            resolved for this device (:func:`evalkit.backbones.precision.resolve_precision`).
        **overrides: Backbone options such as ``precision`` (``fp32``, ``bf16`` or ``auto``),
            ``pool``, ``batch_size``, or preprocessing fields (``resize``, ``input_size``,
            ``crop``, ``interpolation``).

    Returns:
        The backbone, with ``requires_grad`` off on every parameter; for ``precision="auto"``,
        :attr:`Backbone.precision_choice` holds the probe behind the choice.
    """
    from evalkit.backbones.precision import resolve_precision

    entry = backbone_entry(name)
    requested = overrides.get("precision")
    probe = None
    if requested is not None:
        try:
            overrides["precision"], probe = resolve_precision(requested, device or "cpu")
        except ValueError as exc:
            raise EvalkitError(f"backbone.precision: {exc}") from None
    model = entry.factory(weights=weights, **overrides)
    if probe is not None and model.inputs == "pixels":
        model.precision_choice = {"requested": requested, "probe": probe}
    if device is not None:
        model = model.to(device)
    model.eval()
    for p in model.parameters():
        p.requires_grad_(False)
    return model
