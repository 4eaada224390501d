"""evalkit: how good is a frozen visual backbone for robot control?

The Python API mirrors the CLI: :func:`evaluate` (what ``evalkit run`` does, returning the
records), :func:`create_backbone`, :func:`list_backbones`, :func:`list_suites`,
:func:`make_suite`, :func:`validate` (the CLI's range checks).

Importing ``evalkit`` imports neither torch nor a simulator: the names below are loaded on
first use (module ``__getattr__``), so ``python -m evalkit --help`` and the CLI's usage
errors answer at once.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

_LAZY = {
    "evaluate": "evalkit.api",
    "list_suites": "evalkit.envs",
    "make_suite": "evalkit.envs",
    "Backbone": "evalkit.backbones",
    "Preprocessing": "evalkit.backbones",
    "create_backbone": "evalkit.backbones",
    "list_backbones": "evalkit.backbones",
    "register_backbone": "evalkit.backbones",
    "validate": "evalkit.config",
}
"""Public name -> the module that defines it (imported on first access)."""

__all__ = ["__version__", *_LAZY]


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        if name.startswith("_"):
            raise AttributeError(f"module 'evalkit' has no attribute '{name}'")
        try:  # a submodule (evalkit.envs, evalkit.backbones, ...), as an eager import made available
            return importlib.import_module(f"evalkit.{name}")
        except ModuleNotFoundError as exc:
            if exc.name != f"evalkit.{name}":
                raise
            raise AttributeError(f"module 'evalkit' has no attribute '{name}'") from None
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # later accesses skip __getattr__
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
