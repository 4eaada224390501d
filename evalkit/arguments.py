"""Command-line ``key=value`` arguments: their checks before Hydra starts, and the config groups
made from the registries.

Before Hydra composes anything, every argument of ``run`` and ``demos`` is checked here:
unknown keys (with the closest valid key, :func:`check_keys`), values out of range
(:func:`check_values`, from :data:`evalkit.config.RULES`), unknown names of a group, task or
camera, and missing required keys (:func:`prevalidate`). The ``backbone`` and ``suite`` config
groups are made from the backbone and suite registries (:func:`register_configs`), so a
plug-in's backbone or suite is a choice like a built-in one; :func:`compose_config` composes
the config ``run`` would, without starting a job.

Nothing here imports torch, Hydra or a simulator at module level.
"""

from __future__ import annotations

import difflib
from importlib import resources
from pathlib import Path
from typing import Any, Iterable

from evalkit.errors import UnknownKeyError, UnknownNameError, UsageError

BACKBONE_FIELDS = ("weights", "precision", "pool", "resize", "input_size", "crop", "interpolation", "batch_size",
                   "which")  # which: the DINO training checkpoint entry (teacher | student)
"""The keys of every ``backbone=<name>`` node (the backbone group's schema)."""

def _group_choices(group: str) -> list[str]:
    files = resources.files("evalkit.conf").joinpath(group)
    return sorted(Path(f.name).stem for f in files.iterdir() if f.name.endswith(".yaml"))


def choices(group: str) -> list[str]:
    """Valid names for a config group."""
    if group == "backbone":
        from evalkit.backbones import list_backbones

        return list_backbones()
    if group == "suite":
        from evalkit.envs import list_suites

        return list_suites()
    return _group_choices(group)


GROUPS = ("backbone", "suite", "policy", "protocol", "launcher")
"""Config groups: ``<group>=<name>`` picks a file (or a registered node), ``<group>.<key>=`` sets a key of it."""

_OPEN = "<any key>"
"""A node of the key tree whose keys are free (``hydra.*``)."""

REQUIRED = {"run": ("backbone", "suite"), "demos": ("suite",), "probe": ("backbone", "suite")}
"""Keys a command cannot start without: a bare ``run`` must not start the paper protocol on every task."""

INSPECT_FLAGS = ("--cfg", "-c", "--info", "-i", "--resolve", "--package", "-p")
"""Hydra flags that print the config and start no work (no key is required with them)."""


def _yaml(rel: str) -> tuple[dict[str, Any], str]:
    import yaml

    text = resources.files("evalkit.conf").joinpath(rel).read_text()
    return (yaml.safe_load(text) or {}), text


def _overrides(overrides: Iterable[str]) -> dict[str, str]:
    """``key -> value`` of the ``key=value`` arguments (``+``/``++``/``~`` prefixes dropped)."""
    values: dict[str, str] = {}
    for tok in overrides:
        if tok.startswith("-") or "=" not in tok:
            continue
        key, val = tok.split("=", 1)
        values[key.lstrip("+~")] = val
    return values


def _sweep(value: str) -> list[str] | None:
    """The names of ``a,b`` (None for a sweep function such as ``choice(..)``, checked by Hydra)."""
    return None if "(" in value else value.split(",")


def _group_tree(group: str, name: str) -> dict[str, Any] | None:
    """The keys of ``<group>=<name>`` as a nested dict (None: no such option)."""
    if group == "backbone":
        return {"name": None, **{f: None for f in BACKBONE_FIELDS}}  # every backbone's node (_register_configs)
    if group == "suite":  # the node Hydra is given (_register_configs): a key it lacks, Hydra refuses
        from evalkit.errors import UnknownNameError

        try:
            return suite_node(name)
        except UnknownNameError:
            return None
    rel = f"{group}/{name}.yaml"
    if not resources.files("evalkit.conf").joinpath(rel).is_file():
        return None
    data, text = _yaml(rel)
    data.pop("defaults", None)
    if any(ln.strip() == "# @package _global_" for ln in text.splitlines()):
        data = data.get(group) or {}  # launchers: `launcher:` and `hydra:` sections at the top level
    return data


def _walk(tree: Any, parts: list[str]) -> tuple[int, list[str]] | None:
    """None when ``parts`` is a key of ``tree``; else the index of the first unknown part and its siblings."""
    node = tree
    for i, part in enumerate(parts):
        if node == _OPEN:
            return None
        if not isinstance(node, dict) or part not in node:
            return i, (sorted(node) if isinstance(node, dict) else [])
        node = node[part]
    return None


def _closest(word: str, options: Iterable[str]) -> str | None:
    found = difflib.get_close_matches(word, list(options), n=1, cutoff=0.6)
    return found[0] if found else None


def check_keys(overrides: list[str]) -> None:
    """Refuse a ``key=value`` argument whose key is not in the configuration, before Hydra starts.

    ``+key=`` and ``++key=`` (Hydra's advice for a key that is not there) are refused the same
    way: a misspelt key must not be added and then silently ignored. Keys under ``hydra.``,
    and Hydra's group syntax (``hydra/launcher=..``) are free; a suite's ``protocols`` keys are those its class sets.

    Raises:
        UnknownKeyError: ``unknown key 'protocl' (did you mean 'protocol'?)``.
    """
    top, chosen = _key_tree(overrides)
    for key in _checked_keys(overrides):
        parts = key.split(".")
        if parts[0] not in top:
            near = _closest(parts[0], top)
            raise UnknownKeyError(key, near, detail=None if near else "python -m evalkit run --help lists the main keys")
        if parts[0] not in GROUPS or len(parts) == 1:
            _check_plain_key(top, key, parts)
        else:
            _check_group_key(key, parts[0], parts[1:], chosen.get(parts[0], []))


def _key_tree(overrides: list[str]) -> tuple[dict[str, Any], dict[str, list[str]]]:
    """The key tree of ``config.yaml`` (``hydra`` free, each group a leaf: a group's own keys are
    checked against its chosen options) and each group's chosen option names: the defaults list's,
    or those that ``overrides`` name (every name of a sweep)."""
    top, _ = _yaml("config.yaml")
    chosen: dict[str, list[str]] = {}
    for entry in top.pop("defaults", []):
        if isinstance(entry, dict):
            for group, name in entry.items():
                if group in GROUPS:
                    chosen[group] = [str(name)]
    top["hydra"] = _OPEN
    for group in GROUPS:
        top[group] = None
    values = _overrides(overrides)
    for group in GROUPS:
        names = _sweep(values.get(group, "")) if group in values else None
        if names:
            chosen[group] = names
    return top, chosen


def _checked_keys(overrides: list[str]) -> list[str]:
    """The keys of the ``key=value`` and ``~key`` arguments, without their ``+``, ``++`` or ``~``;
    flags and Hydra's group and package syntax (``a/b=``, ``@``: checked by Hydra) left out."""
    keys = []
    for tok in overrides:
        if tok.startswith("-") or ("=" not in tok and not tok.startswith("~")):
            continue
        key = tok.split("=", 1)[0].lstrip("+~")
        if key and "/" not in key and "@" not in key:
            keys.append(key)
    return keys


def _check_plain_key(top: dict[str, Any], key: str, parts: list[str]) -> None:
    """Refuse ``key`` (split into ``parts``) unless it is in the key tree ``top``."""
    bad = _walk(top, parts)
    if bad:
        i, siblings = bad
        near = _closest(parts[i], siblings)
        raise UnknownKeyError(key, ".".join(parts[:i] + [near]) if near else None, siblings)


def _check_group_key(key: str, group: str, rest: list[str], chosen: list[str]) -> None:
    """Refuse ``key`` (``group`` and the ``rest`` of its parts) unless one of the group's ``chosen``
    options has it; a key that only other options of the group have is named as theirs (not for
    ``backbone``)."""
    trees = [(n, _group_tree(group, n)) for n in chosen]
    trees = [(n, t) for n, t in trees if t is not None]  # an unknown name is prevalidate's error
    if not trees:
        return
    misses = [(n, _walk(t, rest)) for n, t in trees]
    if any(m is None for _, m in misses):
        return
    if group == "suite" and rest[0] == "protocols" and len(rest) > 2 and misses[0][1][0] >= 2:
        i, siblings = misses[0][1]
        protocol = _group_tree("protocol", rest[1])
        if not _closest(rest[i], siblings) and protocol is not None and _walk(protocol, rest[2:]) is None:
            # a protocol value the suite does not set itself: the protocol's own key sets it
            raise UnknownKeyError(key, detail=f"suite={misses[0][0]} sets no {'.'.join(rest[2:])} in its "
                                  f"{rest[1]} protocol; protocol.{'.'.join(rest[2:])}=... sets the protocol's")
    if group != "backbone":  # a key of another option of the group: say which
        others = [n for n in choices(group) if n not in chosen and _walk(_group_tree(group, n), rest) is None]
        if others:
            mine = ", ".join(f"{group}={n}" for n, _ in trees)
            raise UnknownKeyError(key, detail=f"{mine} has no such key; it is a key of "
                                  f"{', '.join(f'{group}={n}' for n in others)} (name one of them)")
    i, siblings = misses[0][1]
    siblings = sorted({s for _, m in misses for s in m[1]})
    near = _closest(rest[i], siblings)
    raise UnknownKeyError(key, ".".join([group, *rest[:i], near]) if near else None, siblings)


def check_values(overrides: list[str]) -> None:
    """Range-check the ``key=value`` arguments (:func:`evalkit.config.check_override`), before Hydra starts.

    Raises:
        ValueRangeError: naming the key and its valid range.
    """
    from evalkit.config import check_override

    for key, val in _overrides(overrides).items():
        check_override(key, val)


def check_required(cmd: str, overrides: list[str]) -> None:
    """``run`` needs ``backbone=`` and ``suite=``, ``demos`` needs ``suite=``: no silent default.

    Raises:
        UsageError: naming the missing keys, with an example.
    """
    if any(tok.split("=", 1)[0] in INSPECT_FLAGS for tok in overrides):
        return
    values = _overrides(overrides)
    missing = [k for k in REQUIRED.get(cmd, ()) if not values.get(k)]
    if missing:
        example = {"demos": "python -m evalkit demos suite=metaworld task=hammer"}.get(
            cmd, f"python -m evalkit {cmd} backbone=random_vit_s16 suite=metaworld task=button-press-topdown protocol=quick")
        raise UsageError(f"{cmd} needs {' and '.join(f'{k}=<name>' for k in REQUIRED[cmd])} "
                         f"(missing: {', '.join(f'{k}=' for k in missing)}); python -m evalkit list names them; "
                         f"e.g. {example}")


def prevalidate(overrides: list[str], cmd: str | None = None) -> None:
    """Check group names, task/camera names (of the suites named) and required keys in command-line
    overrides before Hydra runs.

    Args:
        overrides: The ``key=value`` arguments.
        cmd: ``run`` or ``demos``: their required keys are checked after the names
            (None: no required keys).

    Raises:
        UnknownNameError: for the first unknown name.
        UsageError: a required key is missing.
    """
    values = _overrides(overrides)
    for group in ("suite", "protocol", "policy", "launcher", "backbone"):  # backbone last: its registry imports torch
        if group in values and "(" not in values[group]:
            valid = choices(group)
            for v in values[group].split(","):
                if v not in valid:
                    raise UnknownNameError(group, v, valid)
    if "launcher" in values:
        from evalkit.sweep import check_launcher

        check_launcher(values["launcher"])
    if values.get("suite") and "(" not in values["suite"]:
        from evalkit.envs import get_suite_class

        for name in values["suite"].split(","):
            cls = get_suite_class(name)
            for key, valid in (("task", cls.tasks), ("camera", cls.cameras)):
                if key in values and values[key] not in ("null", "") and "(" not in values[key]:
                    for v in values[key].split(","):
                        if v not in valid:
                            raise UnknownNameError(f"{name} {key}", v, valid)
    if cmd:
        check_required(cmd, overrides)


def register_configs() -> None:
    """Put every registered backbone and suite (built-in or plug-in) into Hydra's ConfigStore: the
    ``backbone`` and ``suite`` config groups are made from the registries, not from files."""
    from hydra.core.config_store import ConfigStore

    from evalkit.backbones import list_backbones
    from evalkit.envs import list_suites

    cs = ConfigStore.instance()
    for name in list_backbones():
        cs.store(group="backbone", name=name, node={"name": name, **{f: None for f in BACKBONE_FIELDS}})
    for name in list_suites():
        cs.store(group="suite", name=name, node=suite_node(name))


def suite_node(name: str) -> dict[str, Any]:
    """The ``suite`` config group's node of the suite registered as ``name``: its name, the policy
    ``policy=auto`` picks, and its protocol values (a copy: overrides never reach the class)."""
    import copy

    from evalkit.envs import get_suite_class

    cls = get_suite_class(name)
    return {"name": name, "policy": cls.policy, "protocols": copy.deepcopy(dict(cls.protocols))}


def compose_config(overrides: list[str]) -> Any:
    """The config ``run`` would compose from ``overrides`` (Hydra's compose API; no job is started)."""
    from hydra import compose, initialize_config_module
    from hydra.core.global_hydra import GlobalHydra

    register_configs()
    GlobalHydra.instance().clear()
    with initialize_config_module(config_module="evalkit.conf", version_base="1.3"):
        return compose(config_name="config", overrides=overrides)


def _holds_list(tp: Any) -> bool:
    """Whether a field's type is a list (``List[str]``, ``Optional[List[str]]``)."""
    import typing

    if typing.get_origin(tp) in (list, typing.List):
        return True
    return any(_holds_list(a) for a in typing.get_args(tp) if a is not type(None))


def parse_key_values(args: Iterable[str], schema: type, command: str) -> Any:
    """The ``key=value`` arguments of a command that is not a Hydra job (``report``, ``bench``),
    read with the grammar ``run`` uses: Hydra's override parser, then the values checked against
    ``schema`` (a dataclass) as OmegaConf checks a structured config.

    So quoting, ``null``, ``true``/``false``, numbers and lists (``[a,b]``) mean what they mean for
    ``run``; ``a,b`` (a sweep there) is a list here, and a list field given one value holds that
    value. A value holding ``=`` is quoted, as for ``run``: ``benchmark='cam=top'``.

    Raises:
        UsageError: an argument that is not ``key=value`` in Hydra's grammar.
        UnknownKeyError: a key that is not a field of ``schema`` (with the closest one).
        ValueRangeError: a value of the wrong type for its field.
    """
    import dataclasses
    import typing

    from hydra.core.override_parser.overrides_parser import OverridesParser
    from omegaconf import OmegaConf

    from evalkit.errors import ValueRangeError

    hints = typing.get_type_hints(schema)
    fields = [f.name for f in dataclasses.fields(schema)]
    parser = OverridesParser.create()
    data: dict[str, Any] = {}
    for tok in args:
        try:
            (override,) = parser.parse_overrides([tok])
        except Exception as exc:  # Hydra's grammar error, several lines: say what to do in one
            hint = " (quote a value that holds '=' or a space: key='a=b')" if tok.count("=") > 1 else ""
            raise UsageError(f"{command}: cannot read {tok!r} as key=value{hint}; "
                             f"python -m evalkit {command.split()[0]} --help") from exc
        key = override.key_or_group
        if override.package is not None or override.is_delete():
            raise UsageError(f"{command}: {tok!r}: only key=value here (no ~key or @package)")
        if key not in fields:
            raise UnknownKeyError(key, _closest(key, fields), fields)
        value = list(override.sweep_iterator()) if override.is_sweep_override() else override.value()
        if _holds_list(hints[key]) and value is not None and not isinstance(value, list):
            value = [value]
        data[key] = value
    try:
        return OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(schema), data))
    except Exception as exc:  # omegaconf's validation error: its first line names the key and value
        key = str(getattr(exc, "full_key", "") or "").split(".")[0] or None
        if key not in data:
            raise UsageError(f"{command}: {str(exc).splitlines()[0]}") from exc
        expected = str(hints[key]).replace("typing.", "").replace("<class '", "").replace("'>", "")
        raise ValueRangeError(key, data[key], f"of type {expected}") from exc
