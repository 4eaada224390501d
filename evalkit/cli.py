"""The command line: ``python -m evalkit {run,demos,list,backbones,report,bench} [key=value ...]``.

``run`` and ``demos`` are one Hydra application (``version_base`` set, no ``os.chdir``,
configs shipped inside the package as ``evalkit.conf``). Names are checked before Hydra
starts, so an unknown backbone, suite, task, camera, protocol or policy is a one-line
error that lists the valid choices.
"""

from __future__ import annotations

import logging
import sys
from importlib import resources
from pathlib import Path
from typing import Any

from evalkit.errors import EvalkitError, UnknownNameError

log = logging.getLogger("evalkit")

USAGE = """usage: python -m evalkit <command> [key=value ...]

commands:
  run     train and evaluate BC policies: backbone=<name> suite=<name> [task=<name>] [camera=<name>]
          [seed=<int>] [protocol=paper|quick] [force=true] [results_dir=<dir>] (with -m: sweeps)
          sweeps: run -m backbone=a,b seed=0,1,2,3 | run seeds=protocol (the protocol's seed list);
          [launcher=basic|joblib|slurm|submitit_local|ray] [loggers.tensorboard=true] [video.enabled=true]
  demos   record expert demonstrations: suite=<name> [task=<name>] [n=<int>]
  list    backbones, suites with their tasks and cameras, protocols, policies
  backbones  one line per backbone: architecture, parameters, GMACs per image (measured),
          embedding size, input size, default weights source and whether it is on disk
  report  tables (mean +- 95% CI over seeds) and plots from run records, beside the paper's numbers:
          [results_dir=<dir>] [backbone=a,b] [suite=..] [task=..] [protocol=..] [benchmark=..]
          [cameras=mean|pool|best|separate] [map=<backbone>:<Method>,...] [out=<dir>] (report help: all keys)
  bench   speed figures measured side by side: render (evalkit's render settings against MuJoCo's
          defaults) | embed (a backbone in fp32 and bf16) (bench help: all keys)
"""

BACKBONE_FIELDS = ("weights", "precision", "pool", "resize", "input_size", "crop", "interpolation", "batch_size",
                   "which")  # which: the DINO training checkpoint entry (teacher | student)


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


def prevalidate(overrides: list[str]) -> None:
    """Check group names and task/camera names in command-line overrides before Hydra runs.

    Raises:
        UnknownNameError: for the first unknown name.
    """
    from evalkit.envs import get_suite_class

    values: dict[str, str] = {}
    for tok in overrides:
        if tok.startswith("-") or "=" not in tok:
            continue
        key, val = tok.split("=", 1)
        values[key.lstrip("+~")] = val
    for group in ("backbone", "suite", "protocol", "policy", "launcher"):
        if group in values and "(" not in values[group]:
            valid = choices(group)
            for v in values[group].split(","):
                if v not in valid:
                    raise UnknownNameError(group, v, valid)
    if "launcher" in values:
        from evalkit.sweep import check_launcher

        check_launcher(values["launcher"])
    suite_names = values.get("suite", "metaworld").split(",")
    for name in suite_names:
        cls = get_suite_class(name)
        for key, valid in (("task", cls.tasks), ("camera", cls.cameras)):
            if key in values and values[key] not in ("null", "") and "(" not in values[key]:
                for v in values[key].split(","):
                    if v not in valid:
                        raise UnknownNameError(f"{name} {key}", v, valid)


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


def cmd_run(cfg: Any) -> list[dict[str, Any]]:
    """``evalkit run``: one record per task and camera (without ``camera=``: the suite's protocol cameras)."""
    from omegaconf import OmegaConf

    from evalkit.config import render_settings, resolve_protocol
    from evalkit.envs import get_suite_class
    from evalkit.render import check_gl, configure_gl

    from evalkit.paths import evalkit_home
    from evalkit.sweep import apply_launcher_settings, clean_stale_tmp, seed_skipped

    skipped = seed_skipped(cfg, _protocol_overrides())
    if skipped:
        print(f"skipped: {skipped}", flush=True)
        return []
    apply_launcher_settings(cfg)
    clean_stale_tmp([Path(cfg.results_dir) / "runs", evalkit_home()])  # files of a killed earlier run
    configure_gl(cfg.render.backend)
    protocol = resolve_protocol(cfg.protocol, cfg.suite, _protocol_overrides())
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

    from evalkit.runner import CellSpec, run_cell

    resolved = OmegaConf.to_container(cfg, resolve=True)
    resolved.pop("hydra", None)
    records = []
    failed: list[str] = []
    cells = [(camera, task) for camera in cameras for task in tasks]
    for camera, task in cells:
        # a suite's config may set task-specific values (protocols.<name>.tasks.<task>)
        task_protocol = resolve_protocol(cfg.protocol, cfg.suite, _protocol_overrides(), task=task)
        spec = CellSpec(suite=suite, task=task, camera=camera, backbone=backbone, protocol=task_protocol,
                        reference_protocol=_paper_protocol(cfg.suite, task), policy=policy, policy_name=policy_name, render=render,
                        seed=int(cfg.seed), results_dir=Path(cfg.results_dir), device=cfg.device,
                        num_envs=cfg.num_envs, cache_frames=bool(cfg.cache_frames), force=bool(cfg.force),
                        progress=_progress(cfg), resolved_config={**resolved, "task": task, "camera": camera},
                        loggers=dict(cfg.get("loggers") or {}), video=dict(cfg.get("video") or {}),
                        demos_path=Path(cfg.demos_path).expanduser() if cfg.get("demos_path") else None)
        try:
            rec = run_cell(spec)
        except EvalkitError as exc:
            if len(cells) == 1:
                raise
            failed.append(f"{task} [{camera}]")  # the other cells still run; the command fails at the end
            print(f"{suite.name}/{task} [{camera}]: {exc}", file=sys.stderr, flush=True)
            continue
        m = rec["primary_metric"]
        how = "reused" if rec.get("_reused") else "new"
        print(f"{suite.name}/{task} [{camera}] {backbone.name} seed {cfg.seed} {task_protocol.name}: "
              f"highest {m} {rec['highest'][m]:.3f}, final {rec['final'][m]:.3f} ({how} record)", flush=True)
        records.append(rec)
    if failed:
        raise EvalkitError(f"{len(failed)} of {len(cells)} cells failed (no record): {', '.join(failed)}")
    return records


def resolve_policy(cfg: Any) -> tuple[str, Any]:
    """The policy group's choice; ``auto`` takes the policy the suite config names."""
    from omegaconf import OmegaConf

    from evalkit.config import policy_config

    node = cfg.policy
    if node.name == "auto":
        name = cfg.suite.get("policy") or "cortexbench"
        if name not in choices("policy"):
            raise UnknownNameError("policy", name, choices("policy"))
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


def cmd_demos(cfg: Any) -> None:
    """``evalkit demos``: record (or reuse) demonstrations and print the expert's success rate."""
    from evalkit.config import render_settings, resolve_protocol
    from evalkit.demos import ensure_demos
    from evalkit.envs import get_suite_class
    from evalkit.render import check_gl

    protocol = resolve_protocol(cfg.protocol, cfg.suite, _protocol_overrides())
    if get_suite_class(cfg.suite.name).uses_gl:
        check_gl(render_settings(cfg.render, protocol))  # MuJoCo binds its GL backend on import
    suite, tasks = _suite_and_tasks(cfg)
    failures = []
    for task in tasks:
        n = int(cfg.n or resolve_protocol(cfg.protocol, cfg.suite, _protocol_overrides(), task=task).demos)
        try:
            demos = ensure_demos(suite, task, n, progress=_progress(cfg))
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

    app()


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``python -m evalkit`` and the ``evalkit`` script."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(USAGE)
        return 0
    cmd, rest = argv[0], argv[1:]
    try:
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
        if cmd not in ("run", "demos"):
            raise UnknownNameError("command", cmd, ["run", "demos", "list", "report", "backbones", "bench"])
        prevalidate(rest)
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
