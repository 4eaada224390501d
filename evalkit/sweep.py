"""Seed sweeps and launchers: ``seeds=protocol``, launcher checks, and crash clean-up.

A sweep is a Hydra multirun (``python -m evalkit run -m ... seed=0,1,2,3``); every job is
one ``run`` and every cell one record, so a sweep that dies is resumed by starting it
again: finished cells are reused (their records are written by temporary file + rename),
and :func:`clean_stale_tmp` removes the temporary files a killed writer left behind.
While a cell runs, :func:`running_marker` keeps a small file under ``<results_dir>/runs/.running``
naming it and its process; a worker killed mid-cell (OOM killer, ``kill -9``, a lost node) leaves
that file, and :func:`report_unfinished` names the cell when the sweep fails.

``seeds=protocol`` expands, before Hydra starts, into ``seed=<the protocol's seeds>``: the
``seeds`` of the suite's ``protocols[<name>]`` values, else of the protocol
file (``conf/protocol/paper.yaml``: five seeds, CortexBench's count). When a sweep spans
suites whose protocols ask for different seeds, the union is swept and each job skips a
seed its own protocol does not list (:func:`seed_skipped`).
"""

from __future__ import annotations

import fcntl
import importlib.util
import json
import logging
import os
import stat
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterable, Iterator

from evalkit.errors import EvalkitError

log = logging.getLogger(__name__)

LAUNCHER_PLUGINS = {
    "joblib": ("hydra_plugins.hydra_joblib_launcher", "launchers"),
    "slurm": ("hydra_plugins.hydra_submitit_launcher", "launchers"),
    "submitit_local": ("hydra_plugins.hydra_submitit_launcher", "launchers"),
    "ray": ("hydra_plugins.hydra_ray_launcher", "ray"),
}
"""Launcher config name -> (Hydra plugin module, evalkit extra that installs it)."""

STALE_TMP_AGE_S = 2.0
"""A temporary file younger than this is never removed (its writer may not have locked it yet)."""


def check_launcher(name: str) -> None:
    """Raise a one-line error when the plugin behind ``launcher=<name>`` is not installed."""
    if name not in LAUNCHER_PLUGINS:
        return
    module, extra = LAUNCHER_PLUGINS[name]
    try:
        found = importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        found = False
    if not found:
        raise EvalkitError(f"launcher={name} needs the Hydra plugin {module.split('.')[-1]}: "
                           f"pip install 'evalkit[{extra}]'")


def _as_seeds(value: Any, where: str) -> list[int]:
    try:
        seeds = [int(s) for s in value]
    except (TypeError, ValueError) as exc:
        raise EvalkitError(f"{where}: seeds must be a list of integers, got {value!r}") from exc
    if not seeds or len(set(seeds)) != len(seeds):
        raise EvalkitError(f"{where}: seeds must be a non-empty list without repeats, got {seeds}")
    return seeds


def protocol_seeds(protocol: Any, suite: Any, explicit: Iterable[str] = ()) -> list[int]:
    """The seeds a protocol asks for on a suite.

    Args:
        protocol: The composed ``protocol`` node (its ``seeds`` list is the generic default).
        suite: The composed ``suite`` node; ``protocols.<protocol name>.seeds`` wins.
        explicit: The user's ``protocol.<key>=<value>`` overrides relative to the protocol
            node; a ``seeds=[...]`` among them wins over both.

    Raises:
        EvalkitError: when no seed list is configured or it is malformed.
    """
    from omegaconf import OmegaConf

    name = protocol.get("name") if protocol is not None else None
    for tok in explicit:
        if tok.startswith("seeds="):
            return _as_seeds(OmegaConf.from_dotlist([tok]).seeds, "protocol.seeds")
    section = OmegaConf.select(OmegaConf.create(suite), f"protocols.{name}") if suite is not None else None
    if section is not None and section.get("seeds") is not None:
        return _as_seeds(section.seeds, f"suite {suite.get('name')} protocols.{name}.seeds")
    if protocol is not None and protocol.get("seeds") is not None:
        return _as_seeds(protocol.seeds, f"protocol {name} seeds")
    raise EvalkitError(f"protocol '{name}' names no seeds: add `seeds: [0, 1, ...]` to its config")


def seed_skipped(cfg: Any, explicit: Iterable[str] = ()) -> str | None:
    """Why this job's seed is not run (``seeds=protocol`` and the protocol does not list it), else None."""
    if cfg.get("seeds") != "protocol":
        return None
    seeds = protocol_seeds(cfg.protocol, cfg.suite, explicit)
    if int(cfg.seed) in seeds:
        return None
    return f"seed {cfg.seed} is not among {cfg.suite.name}'s {cfg.protocol.name} protocol seeds {seeds}"


def _sweep_values(override: Any) -> list[str]:
    """The values of a choice sweep ``key=a,b`` (or the single value of ``key=a``)."""
    if override.is_sweep_override():
        return [str(v) for v in override.sweep_string_iterator()]
    return [override.get_value_element_as_str()]


def expand_seeds(overrides: list[str]) -> list[str]:
    """Rewrite ``seeds=protocol`` into ``seed=<protocol seeds>`` and make the run a multirun.

    The config is composed once per suite x protocol named on the command line, so the seed
    lists come from the same files a run reads. ``seeds=protocol`` stays in the overrides:
    each job uses it to skip seeds its protocol does not list.

    Raises:
        EvalkitError: for ``seeds=`` values other than ``protocol``, or ``seed=`` given as well.
    """
    from hydra import compose, initialize_config_module
    from hydra.core.override_parser.overrides_parser import OverridesParser

    values = [t for t in overrides if t.split("=", 1)[0].lstrip("+~") == "seeds"]
    if not values:
        return overrides
    if any(v.split("=", 1)[1] not in ("protocol", "null") for v in values):
        raise EvalkitError(f"seeds= takes 'protocol' (the protocol's seed list), got {values[-1]!r}; "
                           "for other seeds sweep seed=0,1,2 with -m")
    if values[-1].endswith("=null"):
        return overrides
    if any(t.split("=", 1)[0].lstrip("+~") == "seed" for t in overrides if "=" in t):
        raise EvalkitError("give either seeds=protocol or seed=..., not both")
    parser = OverridesParser.create()
    parsed = parser.parse_overrides([t for t in overrides if not t.startswith("-") and "=" in t])
    by_key = {o.key_or_group: o for o in parsed}
    suites = _sweep_values(by_key["suite"]) if "suite" in by_key else [None]
    protocols = _sweep_values(by_key["protocol"]) if "protocol" in by_key else [None]
    explicit = [f"{o.key_or_group[len('protocol.'):]}={o.get_value_element_as_str()}"
                for o in parsed if o.key_or_group.startswith("protocol.") and not o.is_sweep_override()]
    union: list[int] = []
    for s in suites:
        for p in protocols:
            ov = [x for x in (f"suite={s}" if s else None, f"protocol={p}" if p else None) if x]
            with initialize_config_module(config_module="evalkit.conf", version_base="1.3"):
                cfg = compose(config_name="config", overrides=ov)
            for seed in protocol_seeds(cfg.protocol, cfg.suite, explicit):
                if seed not in union:
                    union.append(seed)
    out = list(overrides) + [f"seed={','.join(str(s) for s in union)}"]
    if not any(t in ("-m", "--multirun") for t in out):
        out.insert(0, "-m")
    log.info("seeds=protocol: sweeping seeds %s", union)
    return out


def apply_launcher_settings(cfg: Any) -> None:
    """Settings a launcher config asks of each job (``launcher.torch_threads``)."""
    launcher = cfg.get("launcher") or {}
    threads = launcher.get("torch_threads") if hasattr(launcher, "get") else None
    if threads:
        import torch

        torch.set_num_threads(int(threads))


def _pid_alive(pid: int) -> bool:
    """Whether a process ``pid`` exists on this host (``True`` when that cannot be told)."""
    if pid <= 0:
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # PermissionError: it exists, as another user's process
        return True
    return True


def clean_stale_tmp(roots: Iterable[str | os.PathLike], min_age_s: float = STALE_TMP_AGE_S) -> list[Path]:
    """Remove the temporary files of evalkit writers that are gone.

    Only files evalkit itself names (``.evalkit-tmp-<pid>@<host>+<random>+<target>.tmp``,
    see :func:`evalkit.fileio.open_tmp`) are candidates; any other file (a user's
    ``.thesis.tmp``) is never touched. A candidate is removed only when its writer is
    provably gone: no process with its pid is alive on this host (for a file written on
    another host, sharing the folder: that it is not locked), and in every case it can be
    ``flock``-ed here (a writer holds its lock until the rename; the kernel drops it when
    the writer dies) and it is older than ``min_age_s``. Symlinks are not followed.

    Returns:
        The files removed.
    """
    from evalkit.fileio import TMP_PREFIX, host_tag, tmp_owner

    removed: list[Path] = []
    now = time.time()
    host = host_tag()
    for root in roots:
        root = Path(root)
        if not root.is_dir():
            continue
        for folder, _dirs, files in os.walk(root):  # followlinks=False: stay inside the root
            for name in files:
                if not name.startswith(TMP_PREFIX):
                    continue
                owner = tmp_owner(name)
                if owner is None:
                    continue
                pid, writer_host = owner
                if writer_host == host and _pid_alive(pid):
                    continue  # its writer may still be running
                path = Path(folder) / name
                if _remove_if_unlocked(path, now, min_age_s):
                    removed.append(path)
    if removed:
        log.info("removed %d temporary file(s) left by a killed evalkit run", len(removed))
    return removed


def _remove_if_unlocked(path: Path, now: float, min_age_s: float) -> bool:
    try:
        st = path.lstat()
        if not stat.S_ISREG(st.st_mode) or now - st.st_mtime < min_age_s:
            return False
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
    except OSError:
        return False
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            return False  # a live writer holds it
        if os.fstat(fd).st_ino != st.st_ino:
            return False
        try:
            path.unlink()
        except FileNotFoundError:
            return False
        except OSError as exc:  # a read-only cache: nothing to clean there
            log.debug("cannot remove %s: %s", path, exc)
            return False
        return True
    finally:
        os.close(fd)


RUNNING_DIR = ".running"
"""Folder under ``<results_dir>/runs`` of the markers of cells being run."""


def _running_dir(results_dir: str | os.PathLike) -> Path:
    return Path(results_dir) / "runs" / RUNNING_DIR


@contextmanager
def running_marker(results_dir: str | os.PathLike, cell_id: str, cell: dict[str, Any]) -> Iterator[Path]:
    """Mark ``cell`` as being run by this process until the block ends.

    The marker (``<results_dir>/runs/.running/<cell id>.json``: the cell, pid, host, start
    time) is written atomically and removed when the block ends, with a record or with an
    error that this process reports itself. Only a process that dies inside the block (a
    killed sweep worker) leaves it behind, for :func:`report_unfinished`.
    """
    from evalkit.fileio import atomic_write_json, host_tag

    path = _running_dir(results_dir) / f"{cell_id}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(path, {"cell": cell, "cell_id": cell_id, "pid": os.getpid(), "host": host_tag(),
                             "started": time.time()})
    try:
        yield path
    finally:
        try:
            path.unlink()
        except FileNotFoundError:
            pass
        except OSError as exc:  # a read-only results folder cannot have got here; say so and go on
            log.warning("cannot remove the running marker %s: %s", path, exc)


def unfinished_cells(results_dir: str | os.PathLike, since: float = 0.0) -> list[dict[str, Any]]:
    """Cells started at or after ``since`` whose process ended without finishing them.

    A marker of a process still alive on this host is skipped (its cell is running). A
    marker written on another host cannot be checked from here; it is listed with
    ``"host"`` set, as a cell that has no record yet.
    """
    from evalkit.fileio import host_tag

    folder = _running_dir(results_dir)
    if not folder.is_dir():
        return []
    out = []
    here = host_tag()
    for p in sorted(folder.glob("*.json")):
        try:
            info = json.loads(p.read_text())
            pid, host, started = int(info["pid"]), str(info["host"]), float(info["started"])
        except (OSError, ValueError, KeyError, TypeError):
            continue  # a marker being written, or not ours: nothing to say
        if started < since or (host == here and _pid_alive(pid)):
            continue
        out.append({"cell_id": info.get("cell_id", p.stem), "cell": info.get("cell") or {}, "pid": pid,
                    "host": host, "same_host": host == here})
    return out


def describe_cell(cell: dict[str, Any]) -> str:
    """``suite/task [camera] backbone protocol seed N``: a cell as ``run`` prints it."""
    if not cell:
        return "?"
    return (f"{cell.get('suite')}/{cell.get('task')} [{cell.get('camera')}] {cell.get('backbone')} "
            f"{cell.get('protocol')} seed {cell.get('seed')}")


def report_unfinished(results_dirs: Iterable[str | os.PathLike], since: float) -> list[str]:
    """Lines naming the cells a failed sweep left without a record (printed by the CLI)."""
    lines = []
    for results_dir in results_dirs:
        for u in unfinished_cells(results_dir, since):
            how = (f"its worker (pid {u['pid']}) died" if u["same_host"]
                   else f"started by pid {u['pid']} on {u['host']}, no record")
            lines.append(f"unfinished cell {describe_cell(u['cell'])}: {how}")
    if lines:
        lines.append("run the same command again to complete them (finished cells are reused)")
    return lines
