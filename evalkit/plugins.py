"""Loading a registry's modules: the built-in ones, then every module a plug-in package names in an
entry-point group (importing a module registers what it defines). Used by the backbone and the
suite registries."""

from __future__ import annotations

import importlib
import logging
from collections.abc import Callable, Iterable
from importlib.metadata import EntryPoint, entry_points
from types import ModuleType

log = logging.getLogger(__name__)


def load_modules(builtin: Iterable[str], group: str, kind: str,
                 on_plugin: Callable[[EntryPoint, ModuleType], None] | None = None) -> None:
    """Import ``builtin``, then the module of every entry point of ``group`` (``module`` or
    ``module:attr``), calling ``on_plugin(entry_point, module)`` after each. A plug-in that fails to
    load is logged as a warning naming the ``kind`` of plug-in: it must not break evalkit."""
    for module in builtin:
        importlib.import_module(module)
    for ep in entry_points(group=group):
        try:
            mod = importlib.import_module(ep.value.partition(":")[0].strip())
            if on_plugin is not None:
                on_plugin(ep, mod)
        except Exception as exc:  # a broken plug-in must not break evalkit
            log.warning("%s plug-in %s (%s) failed to load: %s", kind, ep.name, ep.value, exc)
