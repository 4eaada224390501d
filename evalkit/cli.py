"""The command line: ``python -m evalkit {run,demos,list,backbones,report,bench,check} [key=value ...]``.

``run`` and ``demos`` are one Hydra application (``version_base`` set, no ``os.chdir``,
configs shipped inside the package as ``evalkit.conf``). Before Hydra starts, every
argument is checked: unknown keys (with the closest valid key), values out of range
(:data:`evalkit.config.RULES`), unknown names (backbone, suite, task, camera, protocol,
policy, launcher) and missing required keys (``run``: ``backbone=`` and ``suite=``;
``demos``: ``suite=``) are one-line errors with exit code 2. Once Hydra has composed the
config, ``run`` checks it again (:func:`evalkit.config.validate`, the resolved protocol
included) and that ``results_dir`` and ``EVALKIT_HOME`` are writable folders, before any
demo is recorded or any frame rendered.

Start-up stays fast: ``--help``, ``--version``, ``<command> --help`` and usage errors
import neither torch nor Hydra nor a simulator.
"""

from __future__ import annotations

import difflib
import logging
import os
import sys
import time
from importlib import resources
from pathlib import Path
from typing import Any, Iterable

from evalkit.api import (  # noqa: F401  (the cell-building helpers live in the library; re-exported for scripts)
    BACKBONE_FIELDS, _check_writable, _paper_protocol, _progress, _suite_and_tasks, build_backbone, check_folders,
    quiet_unused_notices, resolve_policy, validate_run)
from evalkit.errors import EvalkitError, UnknownKeyError, UnknownNameError, UsageError

log = logging.getLogger("evalkit")

COMMANDS = ("run", "demos", "list", "backbones", "report", "bench", "check")

USAGE = """usage: python -m evalkit <command> [key=value ...]
       python -m evalkit <command> --help     what a command does, its keys, an example
       python -m evalkit --version            version and commit

commands:
  run     train and evaluate BC policies: backbone=<name> suite=<name> (both required) [task=<name>]
          [camera=<name>] [seed=<int>] [protocol=paper|quick] [force=true] [results_dir=<dir>] (with -m: sweeps)
          sweeps: run -m backbone=a,b seed=0,1,2,3 | run seeds=protocol (the protocol's seed list);
          [launcher=basic|joblib|slurm|submitit_local|ray] [loggers.tensorboard=true] [video.enabled=true]
  demos   record expert demonstrations: suite=<name> (required) [task=<name>] [n=<int>]
  list    backbones, suites with their tasks and cameras, protocols, policies
  backbones  one line per backbone: architecture, parameters, GMACs per image (measured),
          embedding size, input size, default weights source and whether it is on disk
  report  tables (mean +- 95% CI over seeds) and plots from run records, beside the paper's numbers:
          [results_dir=<dir>] [backbone=a,b] [suite=..] [task=..] [protocol=..] [benchmark=..]
          [cameras=mean|pool|best|separate] [map=<backbone>:<Method>,...] [out=<dir>] (report help: all keys)
  bench   speed figures measured side by side: render (evalkit's render settings against MuJoCo's
          defaults) | embed (a backbone in fp32 and bf16) (bench help: all keys)
  check   install self-test (under a minute): GL renders, a backbone embeds, a tiny cell trains and
          evaluates, the cache and results folders are writable
"""

HELP = {
    "run": """usage: python -m evalkit run backbone=<name> suite=<name> [key=value ...]

Train behaviour-cloning policies on a frozen backbone's embeddings of expert demonstrations,
roll them out in simulation and write one record per task and camera under
<results_dir>/runs/ (printed: the highest and the final success rate). A cell whose record
exists is reused (force=true runs it again).

required:
  backbone=<name>        the frozen encoder (python -m evalkit list); backbone.weights=<path|https://..|hf://..|random>
  suite=<name>           metaworld | franka_kitchen | dmc | adroit | trifinger (or a plug-in suite)
main keys:
  task=<name>            one task (default: every task of the suite)
  camera=<name>          one camera (default: the suite's protocol cameras)
  protocol=paper|quick   paper: the original evaluation code's settings (hours); quick: CPU minutes
  seed=<int>             run seed, 0..2147483647 (seeds=protocol: the protocol's own seed list, a sweep)
  protocol.<key>=<value> e.g. protocol.demos=10 protocol.eval.episodes=5 protocol.train.length=50
  render.width=/height=  render size in pixels, 16..4096 (default: the protocol's); render.backend=egl|osmesa
  num_envs=<int>         environments stepped together in rollouts (>= 1; default: all episodes at once)
  results_dir=<dir>      where records go (default ./results); the caches live under $EVALKIT_HOME
  device=cpu|cuda  force=true  progress=true|false  video.enabled=true  loggers.tensorboard=true
  -m ... launcher=basic|joblib|slurm|submitit_local|ray   a sweep over comma-separated values
Every value is checked before any work starts (one-line errors, exit code 2).

examples:
  python -m evalkit run backbone=random_vit_s16 suite=metaworld task=button-press-topdown protocol=quick
  python -m evalkit run -m backbone=tobo,mae backbone.weights=... suite=franka_kitchen seeds=protocol
""",
    "demos": """usage: python -m evalkit demos suite=<name> [task=<name>] [n=<int>]

Record (or reuse) the suite's expert demonstrations under $EVALKIT_HOME and print the expert's
success rate per task; run does this itself, demos lets you do it ahead of time.

required:
  suite=<name>           metaworld | franka_kitchen | dmc | adroit | trifinger
main keys:
  task=<name>            one task (default: every task of the suite)
  n=<int>                demonstrations to keep, >= 1 (default: the protocol's demo count)
  protocol=paper|quick   whose demo count n defaults to

example:
  python -m evalkit demos suite=metaworld task=hammer n=25
""",
    "list": """usage: python -m evalkit list

Print everything that can be named on the command line: backbones (architecture, one line),
suites with their tasks, cameras, metrics and pip extra, protocols and policies. Takes no keys.

example:
  python -m evalkit list
""",
    "backbones": """usage: python -m evalkit backbones

One line per backbone: architecture, parameters, GMACs per image at its own resolution
(measured with torch.utils.flop_counter), embedding size, input size, where its published
weights come from and whether they are on disk. Takes no keys; builds every backbone once.

example:
  python -m evalkit backbones
""",
    "check": """usage: python -m evalkit check [render.backend=egl|osmesa] [results_dir=<dir>]

Install self-test, under a minute. Checks and prints, one line each:
  folders    EVALKIT_HOME (the caches) and results_dir (default ./results) are writable folders
  gl         the GL backend renders a non-constant frame (a MetaWorld scene at 64x64)
  backbone   a backbone (tiny_test) embeds images into finite vectors
  cell       a tiny cell trains and evaluates through the runner: MetaWorld button-press-topdown,
             backbone tiny_test, 1 demo, 1 epoch, 1 episode, 64x64, in a temporary EVALKIT_HOME
             and results folder (nothing of yours is read or written)
Exit code 0 when every check passes; 1 naming the checks that failed.

example:
  python -m evalkit check
""",
}
"""``python -m evalkit <command> --help``; ``report`` and ``bench`` print their own."""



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

        return sorted(set(list_suites()) | set(_group_choices("suite")))
    return _group_choices(group)


GROUPS = ("backbone", "suite", "policy", "protocol", "launcher")
"""Config groups: ``<group>=<name>`` picks a file (or a registered node), ``<group>.<key>=`` sets a key of it."""

_OPEN = "<any key>"
"""A node of the key tree whose keys are free (``hydra.*``, a suite's ``protocols`` sections)."""

REQUIRED = {"run": ("backbone", "suite"), "demos": ("suite",)}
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
    rel = f"{group}/{name}.yaml"
    if not resources.files("evalkit.conf").joinpath(rel).is_file():
        return {"name": None, "protocols": _OPEN} if group == "suite" else None  # a plug-in suite's node
    data, text = _yaml(rel)
    data.pop("defaults", None)
    if any(ln.strip() == "# @package _global_" for ln in text.splitlines()):
        data = data.get(group) or {}  # launchers: `launcher:` and `hydra:` sections at the top level
    if group == "suite":
        data["protocols"] = _OPEN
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
    Hydra's group syntax (``hydra/launcher=..``) and a suite's ``protocols`` sections are free.

    Raises:
        UnknownKeyError: ``unknown key 'protocl' (did you mean 'protocol'?)``.
    """
    top, _ = _yaml("config.yaml")
    chosen: dict[str, list[str]] = {}
    for entry in top.pop("defaults", []):
        if isinstance(entry, dict):
            for group, name in entry.items():
                if group in GROUPS:
                    chosen[group] = [str(name)]
    top["hydra"] = _OPEN
    for group in GROUPS:
        top[group] = None  # a group's own keys are checked against the chosen option below
    values = _overrides(overrides)
    for group in GROUPS:
        names = _sweep(values.get(group, "")) if group in values else None
        if names:
            chosen[group] = names
    for tok in overrides:
        if tok.startswith("-") or ("=" not in tok and not tok.startswith("~")):
            continue
        key = tok.split("=", 1)[0].lstrip("+~")
        if not key or "/" in key or "@" in key:
            continue  # Hydra's group and package syntax: checked by Hydra
        parts = key.split(".")
        if parts[0] not in top:
            near = _closest(parts[0], top)
            raise UnknownKeyError(key, near, detail=None if near else "python -m evalkit run --help lists the main keys")
        if parts[0] not in GROUPS or len(parts) == 1:
            bad = _walk(top, parts)
            if bad:
                i, siblings = bad
                near = _closest(parts[i], siblings)
                raise UnknownKeyError(key, ".".join(parts[:i] + [near]) if near else None, siblings)
            continue
        group, rest = parts[0], parts[1:]
        trees = [(n, _group_tree(group, n)) for n in chosen.get(group, [])]
        trees = [(n, t) for n, t in trees if t is not None]  # an unknown name is prevalidate's error
        if not trees:
            continue
        misses = [(n, _walk(t, rest)) for n, t in trees]
        if any(m is None for _, m in misses):
            continue
        if group != "backbone":  # a key of another option of the group: say which
            others = [n for n in _group_choices(group) if n not in chosen.get(group, [])
                      and _walk(_group_tree(group, n), rest) is None]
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
        example = ("python -m evalkit run backbone=random_vit_s16 suite=metaworld task=button-press-topdown "
                   "protocol=quick" if cmd == "run" else "python -m evalkit demos suite=metaworld task=hammer")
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


def _register_configs() -> None:
    """Put every registered backbone (built-in or plug-in) and suite into Hydra's ConfigStore."""
    from hydra.core.config_store import ConfigStore

    from evalkit.backbones import list_backbones
    from evalkit.envs import list_suites

    cs = ConfigStore.instance()
    for name in list_backbones():
        cs.store(group="backbone", name=name, node={"name": name, **{f: None for f in BACKBONE_FIELDS}})
    yaml_suites = set(_group_choices("suite"))
    for name in list_suites():
        if name not in yaml_suites:
            cs.store(group="suite", name=name, node={"name": name, "protocols": {}})


def cmd_run(cfg: Any, protocol_overrides: list[str] | None = None) -> list[dict[str, Any]]:
    """``evalkit run``: :func:`evalkit.api.run_config` on the config Hydra composed.

    Args:
        cfg: The composed config.
        protocol_overrides: The user's ``protocol.<key>=`` overrides relative to the protocol
            node (None: read them from Hydra's overrides).
    """
    from evalkit.api import run_config

    return run_config(cfg, _protocol_overrides() if protocol_overrides is None else list(protocol_overrides))


def _protocol_overrides() -> list[str]:
    """The user's ``protocol.<key>=<value>`` overrides, relative to the protocol node."""
    from hydra.core.hydra_config import HydraConfig

    if not HydraConfig.initialized():
        return []
    out = []
    for tok in HydraConfig.get().overrides.task:
        key = tok.lstrip("+~")
        if key.startswith("protocol.") and "=" in key:
            out.append(key[len("protocol."):])
    return out


def cmd_demos(cfg: Any) -> None:
    """``evalkit demos``: record (or reuse) demonstrations and print the expert's success rate."""
    from evalkit.config import render_settings, resolve_protocol
    from evalkit.demos import ensure_demos
    from evalkit.envs import get_suite_class
    from evalkit.render import check_gl

    explicit = _protocol_overrides()
    quiet_unused_notices([cfg.suite.name])
    protocol = validate_run(cfg, explicit)  # n, the render size and the demo count, before any work
    check_folders(None)  # demos go under EVALKIT_HOME
    if get_suite_class(cfg.suite.name).uses_gl:
        check_gl(render_settings(cfg.render, protocol))  # MuJoCo binds its GL backend on import
    suite, tasks = _suite_and_tasks(cfg)
    failures = []
    for task in tasks:
        task_protocol = resolve_protocol(cfg.protocol, cfg.suite, explicit, task=task)
        n = int(cfg.n or task_protocol.demos)
        try:
            demos = ensure_demos(suite, task, n, progress=_progress(cfg), noise=task_protocol.demo_noise)
            means = ", ".join(f"{m} {sum(e.metrics[m] for e in demos.episodes) / max(len(demos.episodes), 1):.4g}"
                              for m in suite.metrics)
            print(f"{suite.name}/{task}: expert success {len(demos.episodes)}/{demos.attempts} "
                  f"= {100 * demos.success_rate:.1f}%, mean over kept demos: {means} ({n} demos in {demos.path})",
                  flush=True)
        except EvalkitError as exc:
            failures.append(str(exc))
            print(f"{suite.name}/{task}: {exc}", flush=True)
    if failures:
        raise EvalkitError(f"{len(failures)} task(s) without enough demos")


def cmd_list() -> None:
    """``evalkit list``: everything that can be named on the command line."""
    from evalkit.backbones.registry import backbone_entry, list_backbones
    from evalkit.envs import get_suite_class, list_suites

    print("backbones:")
    for name in list_backbones():
        e = backbone_entry(name)
        print(f"  {name:<18} {e.arch:<24} {e.description}")
    print("suites:")
    for name in list_suites():
        cls = get_suite_class(name)
        print(f"  {name}  (pip extra: evalkit[{cls.extra}]; metrics: {', '.join(cls.metrics)})")
        print(f"    tasks:   {', '.join(cls.tasks)}")
        runs = ", ".join(cls.protocol_cameras or (cls.default_camera,))
        print(f"    cameras: {', '.join(cls.cameras)} (without camera=: {runs})")
    print(f"protocols: {', '.join(choices('protocol'))}")
    print(f"policies:  {', '.join(choices('policy'))}")


def cmd_backbones() -> None:
    """``evalkit backbones``: measured size and cost of every backbone, and its weights."""
    from evalkit.backbones.flops import backbone_table

    for line in backbone_table():
        print(line)


def _hydra_main() -> None:
    import hydra

    @hydra.main(version_base="1.3", config_path="pkg://evalkit.conf", config_name="config")
    def app(cfg: Any) -> None:
        logging.getLogger("OpenGL").setLevel(logging.WARNING)  # PyOpenGL's "no accelerate" note
        try:
            if cfg.command == "demos":
                cmd_demos(cfg)
            else:
                cmd_run(cfg)
        except EvalkitError as exc:
            print(f"evalkit: error: {exc}", file=sys.stderr, flush=True)
            raise SystemExit(2)

    started = time.time()
    try:
        app()
    except SystemExit as exc:
        if exc.code not in (0, None) and _is_multirun(sys.argv[1:]):
            _report_unfinished(sys.argv[1:], started)
        raise


def _is_multirun(argv: list[str]) -> bool:
    return any(a in ("-m", "--multirun") for a in argv)


def _report_unfinished(argv: list[str], since: float) -> None:
    """After a failed sweep: name every cell whose worker died before writing its record."""
    from evalkit.sweep import report_unfinished

    values = [a.split("=", 1)[1] for a in argv if a.startswith("results_dir=")]
    dirs = [d for v in values for d in v.split(",")] or ["./results"]  # conf/config.yaml's default
    for line in report_unfinished(dirs, since):
        print(f"evalkit: {line}", file=sys.stderr, flush=True)


def version_text() -> str:
    """``evalkit <version> (commit <sha>[, uncommitted changes])``: which code this is."""
    from evalkit import __version__
    from evalkit import records

    info = records.build_info() if hasattr(records, "build_info") else None
    if info is None:  # an older records module: git only
        sha = records.git_sha()
        info = {"commit": sha.removesuffix("+dirty") if sha else None, "dirty": bool(sha and sha.endswith("+dirty"))}
    if not info.get("commit"):
        return f"evalkit {__version__} (commit unknown: not a git checkout, and not stamped at build time)"
    return f"evalkit {__version__} (commit {info['commit']}{', uncommitted changes' if info.get('dirty') else ''})"


CHECK_KEYS = ("render.backend", "results_dir")
CHECK_CELL = ["backbone=tiny_test", "suite=metaworld", "task=button-press-topdown", "protocol=quick",
              "render.width=64", "render.height=64", "progress=false"]
CHECK_PROTOCOL = ["demos=1", "eval.episodes=1", "train.length=1", "train.eval_every=1", "train.eval_offset=0",
                  "precision=fp32"]
"""``check``'s tiny cell: the smallest run of the real pipeline (demos, render, embed, train, roll out, record)."""


def compose_config(overrides: list[str]) -> Any:
    """The config ``run`` would compose from ``overrides`` (Hydra's compose API; no job is started)."""
    from hydra import compose, initialize_config_module
    from hydra.core.global_hydra import GlobalHydra

    _register_configs()
    GlobalHydra.instance().clear()
    with initialize_config_module(config_module="evalkit.conf", version_base="1.3"):
        return compose(config_name="config", overrides=overrides)


def _check_folders(results_dir: str) -> str:
    from evalkit.paths import evalkit_home

    home = evalkit_home()
    writable = _check_writable(home, "EVALKIT_HOME", allow_read_only=True)
    _check_writable(results_dir, "results_dir")
    home_note = "writable" if writable else "read-only: cached entries are read, nothing new can be cached"
    return f"EVALKIT_HOME {home} ({home_note}), results_dir {Path(results_dir).resolve()} (writable)"


def _check_gl(backend: str) -> str:
    import numpy as np

    from evalkit.envs import make_suite
    from evalkit.errors import MissingExtraError
    from evalkit.render import RenderSettings, check_gl

    settings = RenderSettings(width=64, height=64, backend=backend)
    check_gl(settings)  # a one-sphere scene: the backend loads and draws
    suite = make_suite("metaworld")
    try:
        suite.check_available()
    except MissingExtraError:
        return f"{backend}: a test scene renders non-constant frames (MetaWorld not installed: its scene not tried)"
    quiet_unused_notices(["metaworld"])
    env = suite.make_env("button-press-topdown", settings)
    try:
        env.reset(0)
        camera = suite.run_cameras()[0]
        frame = np.asarray(env.render(camera))
    finally:
        env.close()
    if frame.shape != (64, 64, 3) or float(frame.astype(np.float32).std()) == 0.0:
        raise EvalkitError(f"GL backend {backend} rendered a {'x'.join(map(str, frame.shape))} frame that is "
                           f"constant ({int(frame.min())}..{int(frame.max())}): the black-frame trap")
    return (f"{backend}: MetaWorld button-press-topdown [{camera}] at 64x64, pixel std "
            f"{float(frame.astype(np.float32).std()):.1f}")


def _check_backbone() -> str:
    import numpy as np
    import torch

    from evalkit.backbones import create_backbone

    model = create_backbone("tiny_test", weights="random", precision="fp32")
    size = model.preprocessing.input_size
    images = torch.from_numpy(np.random.default_rng(0).integers(0, 256, (4, 3, size, size), dtype=np.uint8))
    emb = model.embed(images)
    if emb.ndim != 2 or emb.shape[0] != 4:
        raise EvalkitError(f"tiny_test embedded 4 images into shape {tuple(emb.shape)}, expected (4, D)")
    if not bool(torch.isfinite(emb).all()):
        raise EvalkitError("tiny_test embeddings hold NaN or inf")
    if float((emb[0] - emb[1]).abs().max()) == 0.0:
        raise EvalkitError("tiny_test embeds two different images identically")
    return f"tiny_test embeds 4 images of {size}x{size} into finite, distinct {emb.shape[1]}-d vectors"


def _check_cell(backend: str) -> str:
    import contextlib
    import io
    import math
    import tempfile

    from evalkit.envs import make_suite
    from evalkit.render import configure_gl

    import torch

    configure_gl(backend)  # before the simulator imports MuJoCo
    make_suite("metaworld").check_available()  # MissingExtraError names the extra
    threads = torch.get_num_threads()
    with tempfile.TemporaryDirectory(prefix="evalkit-check-") as tmp:
        saved = os.environ.get("EVALKIT_HOME")
        os.environ["EVALKIT_HOME"] = str(Path(tmp) / "home")
        # One torch thread: the tiny network's per-step calls otherwise wait on thread hand-offs that
        # compete with the software GL renderer for the cores (5x slower rollouts on 2 cores).
        torch.set_num_threads(1)
        try:
            cfg = compose_config([*CHECK_CELL, f"render.backend={backend}", f"results_dir={Path(tmp) / 'results'}"])
            with contextlib.redirect_stdout(io.StringIO()):
                (rec,) = cmd_run(cfg, protocol_overrides=CHECK_PROTOCOL)
        finally:
            torch.set_num_threads(threads)
            if saved is None:
                os.environ.pop("EVALKIT_HOME", None)
            else:
                os.environ["EVALKIT_HOME"] = saved
        written = list((Path(tmp) / "results" / "runs").glob("*.json"))
    metric = rec["primary_metric"]
    value = rec["final"][metric]
    if not written or not rec.get("evaluations") or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise EvalkitError(f"the tiny cell wrote {len(written)} record(s) with final {metric} {value!r}")
    phases = ", ".join(f"{k} {v:.1f} s" for k, v in (rec.get("seconds") or {}).items() if isinstance(v, (int, float)))
    return (f"MetaWorld button-press-topdown, tiny_test, 1 demo, {len(rec['evaluations'])} evaluation(s) of "
            f"1 episode: final {metric} {value:.2f}, record written ({phases}; temporary folders, removed)")


def cmd_check(args: list[str]) -> int:
    """``evalkit check``: the install self-test; exit code 0 when every check passes, else 1."""
    opts: dict[str, str] = {}
    for tok in args:
        if "=" not in tok:
            raise UsageError(f"check: expected key=value, got '{tok}' (python -m evalkit check --help)")
        key, val = tok.split("=", 1)
        if key not in CHECK_KEYS:
            raise UnknownKeyError(key, _closest(key, CHECK_KEYS), CHECK_KEYS)
        opts[key] = val
    backend = opts.get("render.backend", "egl")
    results_dir = opts.get("results_dir", "./results")
    logging.getLogger("OpenGL").setLevel(logging.WARNING)
    failed: list[str] = []
    t_all = time.perf_counter()
    steps = [("folders", lambda: _check_folders(results_dir)), ("gl", lambda: _check_gl(backend)),
             ("backbone", _check_backbone), ("cell", lambda: _check_cell(backend))]
    print(f"{version_text()}: install self-test", flush=True)
    for name, fn in steps:
        t0 = time.perf_counter()
        if name == "cell" and "gl" in failed:
            failed.append(name)
            print(f"  {name:<9} FAILED: not run (needs the GL backend)", flush=True)
            continue
        try:
            detail, ok = fn(), True
        except Exception as exc:  # a self-test reports every failure as one line, whatever it is
            text = str(exc).strip().splitlines()
            detail, ok = f"{type(exc).__name__}: {text[0] if text else ''}", False
        if not ok:
            failed.append(name)
        print(f"  {name:<9} {'ok' if ok else 'FAILED'}: {detail} ({time.perf_counter() - t0:.1f} s)", flush=True)
    took = time.perf_counter() - t_all
    if failed:
        print(f"evalkit check: {len(failed)} of {len(steps)} checks failed: {', '.join(failed)} ({took:.1f} s)",
              file=sys.stderr, flush=True)
        return 1
    print(f"evalkit check: all {len(steps)} checks passed ({took:.1f} s)", flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``python -m evalkit`` and the ``evalkit`` script."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(USAGE)
        return 0
    if argv[0] in ("--version", "-V", "version"):
        print(version_text())
        return 0
    cmd, rest = argv[0], argv[1:]
    if cmd in HELP and any(tok in ("-h", "--help", "help") for tok in rest):
        print(HELP[cmd])
        return 0
    try:
        if cmd in ("list", "backbones") and rest:
            raise UsageError(f"{cmd} takes no arguments, got {' '.join(rest)!r} (python -m evalkit {cmd} --help)")
        if cmd == "list":
            cmd_list()
            return 0
        if cmd == "backbones":
            cmd_backbones()
            return 0
        if cmd == "report":
            from evalkit.report import main as report_main

            return report_main(rest)
        if cmd == "bench":
            from evalkit.bench import main as bench_main

            return bench_main(rest)
        if cmd == "check":
            return cmd_check(rest)
        if cmd not in ("run", "demos"):
            raise UnknownNameError("command", cmd, COMMANDS)
        check_keys(rest)  # misspelt keys, before Hydra could add or ignore them
        check_values(rest)  # ranges: seed, num_envs, render size, demos n, protocol.*
        prevalidate(rest, cmd)  # names, then the required keys
        _register_configs()
        if cmd == "run":
            from evalkit.sweep import expand_seeds

            rest = expand_seeds(rest)
    except EvalkitError as exc:
        print(f"evalkit: error: {exc}", file=sys.stderr)
        return 2
    sys.argv = [f"evalkit {cmd}", *rest, f"command={cmd}"]
    _hydra_main()
    return 0
