"""The command line: ``python -m evalkit {run,demos,list,backbones,report,bench,check} [key=value ...]``.

``run`` and ``demos`` are one Hydra application (``version_base`` set, no ``os.chdir``,
configs shipped inside the package as ``evalkit.conf``). Before Hydra starts, every
argument is checked (:mod:`evalkit.arguments`): unknown keys (with the closest valid key), values out of range
(:data:`evalkit.config.RULES`), unknown names (backbone, suite, task, camera, protocol,
policy, launcher) and missing required keys (``run``: ``backbone=`` and ``suite=``;
``demos``: ``suite=``) are one-line errors with exit code 2. Once Hydra has composed the
config, ``run`` checks it again (:func:`evalkit.config.validate`, the resolved protocol
included) and that ``results_dir`` and ``EVALKIT_HOME`` are writable folders, before any
demo is recorded or any frame rendered. ``check`` is :mod:`evalkit.selfcheck`; ``report`` and
``bench`` are :mod:`evalkit.report` and :mod:`evalkit.bench`.

Start-up stays fast: ``--help``, ``--version``, ``<command> --help`` and usage errors
import neither torch nor Hydra nor a simulator.
"""

from __future__ import annotations

import logging
import sys
import time
from typing import Any

from evalkit.api import _progress, _suite_and_tasks, check_folders, quiet_unused_notices, validate_run
from evalkit.arguments import check_keys, check_values, choices, prevalidate, register_configs
from evalkit.errors import EvalkitError, UnknownNameError, UsageError

log = logging.getLogger("evalkit")

COMMANDS = ("run", "demos", "probe", "propagate", "pretrain", "list", "backbones", "report", "bench", "check")

USAGE = """usage: python -m evalkit <command> [key=value ...]
       python -m evalkit <command> --help     what a command does, its keys, an example
       python -m evalkit --version            version and commit

commands:
  run     train and evaluate BC policies: backbone=<name> suite=<name> (both required) [task=<name>]
          [camera=<name>] [seed=<int>] [protocol=paper|quick] [force=true] [results_dir=<dir>] (with -m: sweeps)
          sweeps: run -m backbone=a,b seed=0,1,2,3 | run seeds=protocol (the protocol's seed list);
          [launcher=basic|joblib|slurm|submitit_local|ray] [loggers.tensorboard=true] [video.enabled=true]
  demos   record expert demonstrations: suite=<name> (required) [task=<name>] [n=<int>]
  pretrain  ToBo / MAE / SiamMAE pretraining: method=<name> pretrain=cpu_tiny|paper_vits16 data=<folder|suite:..>
          out=<dir> (pretrain help: all keys)
  probe   rollout-free score of a backbone: ridge R² (95% CI over held-out episodes) from its embeddings
          of demo frames to the simulator's state: backbone=<name> suite=<name> (both required) [task=]
  propagate  video label propagation (DAVIS J&F, VIP mIoU, JHMDB PCK) with frozen patch features, k-NN:
          backbone=<name> dataset=davis|vip|jhmdb data_root=<folder> [knn=rsp|dino|cropmae] [sweep=grid]
          (propagate help: all keys)
  list    backbones, suites with their tasks and cameras, protocols, policies
  backbones  one line per backbone: architecture, parameters, GMACs per image (measured),
          embedding size, input size, default weights source and whether it is on disk
  report  tables (mean +- 95% CI over seeds) and plots from run records, beside the paper's numbers:
          [results_dir=<dir>] [backbone=a,b] [suite=..] [task=..] [protocol=..] [benchmark=..]
          [cameras=mean|pool|best|separate] [map=<backbone>:<Method>,...] [out=<dir>] (report help: all keys)
  bench   speed figures measured side by side: render (evalkit's render settings against MuJoCo's
          defaults) | embed (fp32 and bf16 beside the matmul ceiling) | loop (an eai-vc-style loop against
          evalkit's rollouts) | scale (the paper tables' projected wall time) | pool (evalkit's rollout
          workers against Gymnasium's AsyncVectorEnv) (bench help: all keys)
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
  num_workers=<int>      processes that record demos, re-render demo frames, step and render rollouts
                         (0: in this process; default: one per core)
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
  num_workers=<int>      processes that record expert episodes (0: in this process; default: one per core)

example:
  python -m evalkit demos suite=metaworld task=hammer n=25
""",
    "probe": """usage: python -m evalkit probe backbone=<name> suite=<name> [task=<name>] [key=value ...]

A rollout-free measure of a representation: a ridge-regression probe from the backbone's
embeddings of the expert demos' frames (the embedding cache that run fills) to the suite's
low-dimensional observation at each frame (robot and object state, read from the stored
simulator states). The last probe.holdout of the demo episodes are held out; of the others,
the last probe.val pick the regulariser. Prints R² on the held-out episodes with a 95%
interval from resampling those episodes, and writes one record per task and camera under
<results_dir>/probes/. Seconds once the embeddings are cached.

required:
  backbone=<name>        the frozen encoder (python -m evalkit list); backbone.weights=...
  suite=<name>           metaworld | franka_kitchen | dmc | adroit | trifinger (or a plug-in suite)
main keys:
  task=<name> camera=<name> protocol=paper|quick (whose demos and render settings: demos=protocol.demos)
  probe.holdout=0.2  probe.val=0.25  probe.lambdas=[1e-4,...,1000]  probe.bootstrap=1000
  results_dir=<dir>  force=true  num_workers=<int>  render.width=/height=

example:
  python -m evalkit probe backbone=random_vit_s16 backbone.weights=random suite=metaworld task=hammer protocol.demos=10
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
    from evalkit.demos import DemoNoise, ensure_demos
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
            demos = ensure_demos(suite, task, n, progress=_progress(cfg), noise=DemoNoise.from_protocol(task_protocol),
                                 num_workers=cfg.get("num_workers"))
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
        where = f"pip extra: evalkit[{cls.extra}]" if cls.extra else f"from {cls.__module__.partition('.')[0]}"
        print(f"  {name}  ({where}; metrics: {', '.join(cls.metrics)})")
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
            elif cfg.command == "probe":
                from evalkit.probe import probe_config

                probe_config(cfg, _protocol_overrides())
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
        if cmd == "pretrain":
            from evalkit.pretrain.cli import main as pretrain_main

            return pretrain_main(rest)
        if cmd == "propagate":
            from evalkit.propagate.cli import main as propagate_main

            return propagate_main(rest)
        if cmd == "check":
            from evalkit.selfcheck import cmd_check

            return cmd_check(rest)
        if cmd not in ("run", "demos", "probe"):
            raise UnknownNameError("command", cmd, COMMANDS)
        check_keys(rest)  # misspelt keys, before Hydra could add or ignore them
        check_values(rest)  # ranges: seed, num_envs, render size, demos n, protocol.*
        prevalidate(rest, cmd)  # names, then the required keys
        register_configs()
        if cmd == "run":
            from evalkit.sweep import expand_seeds

            rest = expand_seeds(rest)
    except EvalkitError as exc:
        print(f"evalkit: error: {exc}", file=sys.stderr)
        return 2
    sys.argv = [f"evalkit {cmd}", *rest, f"command={cmd}"]
    _hydra_main()
    return 0
