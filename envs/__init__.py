"""Simulator suites, one module per suite, behind one interface (:mod:`evalkit.envs.base`).

A suite is a :class:`Suite` subclass registered with :func:`register_suite`, like backbones
with :func:`evalkit.backbones.register_backbone`. It carries its own data: tasks, cameras,
metrics, the policy ``policy=auto`` picks, and its values for each protocol
(:attr:`Suite.protocols`), which the command line exposes as the ``suite`` config group.

The built-in suites' modules import NumPy, not their simulators (those are imported when an
env is made), so listing suites stays cheap. A suite in another package registers through the
``evalkit.suites`` entry-point group: the entry point names the module that defines it
(``my_pkg.suite``), or ``module:Class`` for a class that is not decorated. No file in evalkit
changes, and no YAML is needed.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from evalkit.envs.base import Suite, TaskEnv, TaskSpec, StepResult, Expert
from evalkit.errors import EvalkitError, UnknownNameError
from evalkit.plugins import load_modules

ENTRY_POINT_GROUP = "evalkit.suites"
"""The entry-point group plug-in packages register suites in."""

BUILTIN_MODULES = (
    "evalkit.envs.metaworld",
    "evalkit.envs.franka_kitchen",
    "evalkit.envs.dmc",
    "evalkit.envs.adroit",
    "evalkit.envs.trifinger",
    "evalkit.envs.rlbench",
)
"""The modules of evalkit's own suites (importing one registers its suite)."""

_REGISTRY: dict[str, type[Suite]] = {}
_loaded = False


def register_suite(cls: type[Suite] | None = None, *, name: str | None = None) -> Callable | type[Suite]:
    """Register a :class:`Suite` subclass under ``name`` (default: its ``name`` attribute).

    Example:
        >>> @register_suite
        ... class MySuite(Suite):
        ...     name = "my_suite"
        ...     ...  # doctest: +SKIP
    """

    def deco(suite_cls: type[Suite]) -> type[Suite]:
        if not (isinstance(suite_cls, type) and issubclass(suite_cls, Suite)):
            raise EvalkitError(f"register_suite: {suite_cls!r} is not a subclass of evalkit.envs.Suite")
        key = name or getattr(suite_cls, "name", None)
        if not key:
            raise EvalkitError(f"register_suite: {suite_cls.__qualname__} has no name")
        known = _REGISTRY.get(key)
        if known is not None and (known.__module__, known.__qualname__) != (suite_cls.__module__, suite_cls.__qualname__):
            raise EvalkitError(f"suite '{key}' registered twice: by {known.__module__} and {suite_cls.__module__}")
        _REGISTRY[key] = suite_cls
        return suite_cls

    return deco(cls) if cls is not None else deco


def _load() -> None:
    """Import the built-in suites' modules and every ``evalkit.suites`` entry point, once."""
    global _loaded
    if _loaded:
        return
    _loaded = True

    def undecorated(ep: Any, module: Any) -> None:  # ``module:Class`` naming a class not registered itself
        attr = ep.value.partition(":")[2].strip()
        if attr and ep.name not in _REGISTRY:
            register_suite(getattr(module, attr), name=ep.name)

    load_modules(BUILTIN_MODULES, ENTRY_POINT_GROUP, "suite", undecorated)


def list_suites() -> list[str]:
    """Names of all registered suites, built-in and plug-in."""
    _load()
    return sorted(_REGISTRY)


def get_suite_class(name: str) -> type[Suite]:
    """The suite class registered as ``name`` (its module is imported, not its simulator)."""
    _load()
    if name not in _REGISTRY:
        raise UnknownNameError("suite", name, sorted(_REGISTRY))
    return _REGISTRY[name]


def make_suite(name: str) -> Suite:
    """An instance of the suite registered as ``name``."""
    return get_suite_class(name)()


__all__ = ["Suite", "TaskEnv", "TaskSpec", "StepResult", "Expert", "ENTRY_POINT_GROUP", "register_suite",
           "list_suites", "get_suite_class", "make_suite"]
