"""The library's entry: run evaluation cells from Python with the settings of the command line.

``evalkit.evaluate(backbone="tobo", suite="franka_kitchen", task="light_on", protocol="paper")``
does what ``python -m evalkit run backbone=tobo suite=franka_kitchen task=light_on
protocol=paper`` does, in this process, and returns the records. ``evalkit run`` is a Hydra job
that calls :func:`run_config` on the config Hydra composed; :func:`evaluate` composes the same
config with Hydra's compose API and calls it too. Nothing here imports torch, Hydra or a
simulator at import time.
"""

from __future__ import annotations

import logging
import os
import sys
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Iterable, Mapping

from evalkit.arguments import BACKBONE_FIELDS
from evalkit.errors import EvalkitError, UnknownNameError

log = logging.getLogger(__name__)



def evaluate(backbone: str | Mapping[str, Any], suite: str, task: str | None = None,
             protocol: str | Mapping[str, Any] = "quick", *, overrides: Iterable[str] = (), echo: bool = False,
             **settings: Any) -> list[dict[str, Any]]:
    """Run the cells ``python -m evalkit run`` would run for these settings; return their records.

    Args:
        backbone: A registered backbone (``evalkit list``), or a mapping of its settings with
            its ``name`` (``{"name": "mae", "weights": "/path/mae.pth"}``).
        suite: A suite name.
        task: One task (None: every task of the suite).
        protocol: ``paper``, ``quick`` or a user protocol, or a mapping of protocol settings
            with its ``name`` (default quick): ``{"name": "paper", "demos": 5}``.
        overrides: More ``key=value`` settings, exactly as on the command line
            (``"protocol.train.lr=3e-4"``).
        echo: Print one line per cell, as ``run`` does.
        **settings: Other settings as keywords; a mapping value sets the keys below it
            (``seed=1``, ``results_dir="out"``, ``render={"width": 128, "height": 128}``).

    Returns:
        One record per task and camera (a record of the same cell already on disk is reused,
        with ``"_reused": True``), as written under ``<results_dir>/runs``.

    Raises:
        EvalkitError: a misspelt key, a value out of range, an unknown name (one line, before
            any work), or a cell that failed.
    """
    from evalkit.arguments import check_keys, check_values, compose_config, prevalidate

    args = [*_group("backbone", backbone, None), f"suite={suite}", *_group("protocol", protocol, "quick"),
            *([f"task={task}"] if task else []), *_flatten(settings), *overrides]
    check_keys(args)  # the same checks as the command line, before any work
    check_values(args)
    prevalidate(args, "run")
    cfg = compose_config(args)
    explicit = [a.lstrip("+~")[len("protocol."):] for a in args if a.lstrip("+~").startswith("protocol.")]
    return run_config(cfg, explicit, echo=echo)


def _group(group: str, value: str | Mapping[str, Any], default: str | None) -> list[str]:
    """``group=<name>`` and ``group.<key>=<value>`` from a name or a mapping with a ``name``."""
    if not isinstance(value, Mapping):
        return [f"{group}={value}"]
    rest = dict(value)
    name = rest.pop("name", default)
    if name is None:
        raise EvalkitError(f"{group}: give its name, e.g. {group}={{'name': ..., ...}}")
    return [f"{group}={name}", *_flatten(rest, f"{group}.")]


def _flatten(settings: Mapping[str, Any], prefix: str = "") -> list[str]:
    out = []
    for key, value in settings.items():
        if isinstance(value, Mapping):
            out += _flatten(value, f"{prefix}{key}.")
        elif isinstance(value, (list, tuple)):
            out.append(f"{prefix}{key}=[{','.join(str(v) for v in value)}]")
        else:
            out.append(f"{prefix}{key}={'null' if value is None else value}")
    return out


@dataclass
class RunPlan:
    """What every cell of one ``run`` shares: the suite, its tasks and cameras, the models."""

    suite: Any
    tasks: list[str]
    cameras: list[str]
    backbone: Any
    policy_name: str
    policy: Any
    render: Any
    resolved: dict[str, Any]


def plan_run(cfg: Any, explicit: list[str]) -> RunPlan | None:
    """Check everything, prepare folders, GL and the models; None when the seed is skipped."""
    from omegaconf import OmegaConf

    from evalkit.config import render_settings
    from evalkit.envs import get_suite_class
    from evalkit.paths import evalkit_home
    from evalkit.render import check_gl, configure_gl
    from evalkit.sweep import apply_launcher_settings, clean_stale_tmp, seed_skipped

    quiet_unused_notices([cfg.suite.name])
    protocol = validate_run(cfg, explicit)  # before anything is written, rendered or trained
    skipped = seed_skipped(cfg, explicit)
    if skipped:
        print(f"skipped: {skipped}", flush=True)
        return None
    check_folders(cfg.results_dir)
    apply_launcher_settings(cfg)
    clean_stale_tmp([Path(cfg.results_dir) / "runs", evalkit_home()])  # files of a killed earlier run
    configure_gl(cfg.render.backend)
    render = render_settings(cfg.render, protocol)
    if get_suite_class(cfg.suite.name).uses_gl:
        check_gl(render)  # before any simulator import: MuJoCo binds its GL backend on import
    suite, tasks = _suite_and_tasks(cfg)
    cameras = [suite.check_camera(cfg.camera)] if cfg.camera else list(suite.run_cameras())
    backbone = build_backbone(cfg, protocol)
    if backbone.inputs == "state":  # the state oracle renders nothing: one cell per task, camera "none"
        if cfg.camera:
            raise EvalkitError("backbone=state renders nothing: drop camera=")
        cameras = ["none"]
    policy_name, policy = resolve_policy(cfg)
    resolved = OmegaConf.to_container(cfg, resolve=True)
    resolved.pop("hydra", None)
    return RunPlan(suite, tasks, cameras, backbone, policy_name, policy, render, resolved)


def cell_spec(cfg: Any, explicit: list[str], plan: RunPlan, task: str, camera: str) -> Any:
    """The :class:`~evalkit.runner.CellSpec` of one task and camera of ``plan``."""
    from evalkit.config import resolve_protocol
    from evalkit.runner import CellSpec

    # a suite may set task-specific values (protocols.<name>.tasks.<task>)
    task_protocol = resolve_protocol(cfg.protocol, cfg.suite, explicit, task=task)
    return CellSpec(suite=plan.suite, task=task, camera=camera, backbone=plan.backbone, protocol=task_protocol,
                    reference_protocol=_paper_protocol(cfg.suite, task), policy=plan.policy,
                    policy_name=plan.policy_name, render=plan.render, seed=int(cfg.seed),
                    results_dir=Path(cfg.results_dir), device=cfg.device, num_envs=cfg.num_envs,
                    num_workers=cfg.get("num_workers"),
                    cache_frames=bool(cfg.cache_frames), force=bool(cfg.force), progress=_progress(cfg),
                    resolved_config={**plan.resolved, "task": task, "camera": camera},
                    loggers=dict(cfg.get("loggers") or {}), video=dict(cfg.get("video") or {}),
                    demos_path=Path(cfg.demos_path).expanduser() if cfg.get("demos_path") else None)


def run_config(cfg: Any, explicit: list[str], echo: bool = True) -> list[dict[str, Any]]:
    """Run every cell of a composed ``run`` config: one record per task and camera.

    Args:
        cfg: The composed config (Hydra's job config, or :func:`evalkit.arguments.compose_config`).
        explicit: The user's ``protocol.<key>=`` overrides relative to the protocol node
            (``demos=5``); they win over the suite's and the task's protocol sections.
        echo: Print one line per cell (the command line's output).
    """
    from evalkit.runner import run_cell

    plan = plan_run(cfg, list(explicit))
    if plan is None:
        return []
    records = []
    failed: list[str] = []
    cells = [(camera, task) for camera in plan.cameras for task in plan.tasks]
    for camera, task in cells:
        spec = cell_spec(cfg, list(explicit), plan, task, camera)
        try:
            rec = run_cell(spec)
        except EvalkitError as exc:
            if len(cells) == 1:
                raise
            failed.append(f"{task} [{camera}]")  # the other cells still run; the command fails at the end
            print(f"{plan.suite.name}/{task} [{camera}]: {exc}", file=sys.stderr, flush=True)
            continue
        m = rec["primary_metric"]
        line = (f"{plan.suite.name}/{task} [{camera}] {plan.backbone.name} seed {cfg.seed} {spec.protocol.name}: "
                f"highest {m} {rec['highest'][m]:.3f}, final {rec['final'][m]:.3f} "
                f"({'reused' if rec.get('_reused') else 'new'} record)")
        print(line, flush=True) if echo else log.info(line)
        records.append(rec)
    if failed:
        raise EvalkitError(f"{len(failed)} of {len(cells)} cells failed (no record): {', '.join(failed)}")
    return records


def policy_names() -> list[str]:
    """The policies of the ``policy`` config group (``conf/policy/*.yaml``)."""
    folder = resources.files("evalkit.conf").joinpath("policy")
    return sorted(Path(f.name).stem for f in folder.iterdir() if f.name.endswith(".yaml"))


def quiet_unused_notices(suites: Iterable[str]) -> None:
    """Keep simulator packages' import-time notices that concern other suites off the output.

    A package may print a multi-line notice when imported, from its ``farama_notifications``
    entry (a print, not a warning, so no warnings filter catches it): gymnasium-robotics' about
    its Adroit v1 reward functions, printed for Franka Kitchen too. Each suite names the notices
    that concern only it (:attr:`Suite.import_notices`); those of suites not in ``suites`` are
    dropped.
    """
    from evalkit.envs import get_suite_class, list_suites

    running = set(suites)
    unused = {key for name in list_suites() if name not in running for key in get_suite_class(name).import_notices}
    unused -= {key for name in running & set(list_suites()) for key in get_suite_class(name).import_notices}
    if not unused:
        return
    try:
        import farama_notifications
    except ImportError:
        return
    notes = getattr(farama_notifications, "notifications", None)
    if isinstance(notes, dict):
        for key in unused:
            notes.pop(key, None)


def _progress(cfg: Any) -> bool:
    return sys.stderr.isatty() if cfg.get("progress") is None else bool(cfg.progress)


def _suite_and_tasks(cfg: Any) -> tuple[Any, list[str]]:
    from evalkit.envs import make_suite

    suite = make_suite(cfg.suite.name)
    suite.check_available()
    tasks = [suite.check_task(cfg.task)] if cfg.task else list(suite.tasks)
    return suite, tasks


def _paper_protocol(suite_cfg: Any, task: str | None = None) -> Any:
    from omegaconf import OmegaConf

    from evalkit.config import resolve_protocol

    text = resources.files("evalkit.conf").joinpath("protocol/paper.yaml").read_text()
    return resolve_protocol(OmegaConf.create(text), suite_cfg, task=task)


def _check_writable(path: str | os.PathLike, what: str, allow_read_only: bool = False) -> bool:
    """``evalkit.paths.check_writable``: the folder exists (created if missing) and can be written."""
    from evalkit.paths import check_writable

    return check_writable(path, what, allow_read_only=allow_read_only)


def check_folders(results_dir: str | os.PathLike | None) -> None:
    """Before any work: ``results_dir`` must be a writable folder; ``EVALKIT_HOME`` a folder,
    writable or read-only (a frozen, fully populated shared cache is read; a note says so).

    Raises:
        NotWritableError: one line naming the folder (a file, read-only, cannot be created).
    """
    from evalkit.paths import evalkit_home

    if results_dir is not None:
        _check_writable(results_dir, "results_dir")
    home = evalkit_home()
    if not _check_writable(home, "EVALKIT_HOME", allow_read_only=True):
        print(f"evalkit: note: EVALKIT_HOME {home} is read-only: cached entries are read, nothing new can be "
              f"cached (a run that needs a missing entry fails naming it)", file=sys.stderr, flush=True)


def validate_run(cfg: Any, explicit: list[str] | None = None, task: str | None = None) -> Any:
    """Range-check the composed config and the protocol it resolves to, for the suite and for every
    task that will run (``task``, else ``cfg.task``, else all of the suite's); return the suite's
    resolved protocol.

    Raises:
        ValueRangeError: naming the key and its valid range.
    """
    from evalkit.config import resolve_protocol, validate
    from evalkit.envs import get_suite_class

    validate(cfg)
    tasks = [task] if task else [cfg.task] if cfg.get("task") else list(get_suite_class(cfg.suite.name).tasks)
    for t in tasks:  # a suite may set task-specific values (protocols.<name>.tasks.<task>)
        validate(protocol=resolve_protocol(cfg.protocol, cfg.suite, explicit, task=t))
    protocol = resolve_protocol(cfg.protocol, cfg.suite, explicit)
    validate(protocol=protocol)
    return protocol


def resolve_policy(cfg: Any) -> tuple[str, Any]:
    """The policy group's choice; ``auto`` takes the policy the suite names (``Suite.policy``)."""
    from omegaconf import OmegaConf

    from evalkit.config import policy_config

    node = cfg.policy
    if node.name == "auto":
        name = cfg.suite.get("policy") or "cortexbench"
        if name not in policy_names():
            raise UnknownNameError("policy", name, policy_names())
        text = resources.files("evalkit.conf").joinpath(f"policy/{name}.yaml").read_text()
        node = OmegaConf.create(text)
    return str(node.name), policy_config(node)


def build_backbone(cfg: Any, protocol: Any) -> Any:
    """The configured backbone, with the protocol's precision and crop unless overridden."""
    from evalkit.backbones import backbone_entry, create_backbone

    bcfg = cfg.backbone
    backbone_entry(bcfg.name)
    opts = {f: bcfg.get(f) for f in BACKBONE_FIELDS if f != "weights" and bcfg.get(f) is not None}
    opts.setdefault("precision", protocol.precision)  # auto: probed on cfg.device (evalkit.backbones.precision)
    model = create_backbone(bcfg.name, weights=bcfg.get("weights"), device=cfg.device, **opts)
    if model.precision_choice:
        log.info("backbone precision auto -> %s: %s", model.precision, model.precision_choice["probe"]["reason"])
    if "resize" not in opts:
        size = model.preprocessing.input_size
        model.with_preprocessing(resize=round(size / protocol.crop_pct))
    if protocol.interpolation and "interpolation" not in opts:  # the original pipeline's resize (TriFinger)
        model.with_preprocessing(interpolation=protocol.interpolation)
    return model
