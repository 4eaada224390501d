"""Run records: one JSON file per run, written atomically, reused unless forced.

A record holds the resolved config, package versions, git sha, benchmark id, backbone
weights sha256, per-evaluation results, the "highest" and "final" value of every metric,
and seconds per phase. Tables and confidence intervals are computed from records only.
"""

from __future__ import annotations

import datetime as _dt
import json
import logging
import math
import os
import platform
import subprocess
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

from evalkit.fileio import atomic_write_json, stable_hash

log = logging.getLogger(__name__)

RECORD_SCHEMA = 1
_PACKAGES = ("evalkit", "torch", "torchvision", "timm", "numpy", "mujoco", "gymnasium", "hydra-core")


def package_versions(extra: dict[str, str] | None = None) -> dict[str, str]:
    """Versions of evalkit's main dependencies (and the suite's simulator packages)."""
    out = {"python": platform.python_version()}
    for name in _PACKAGES:
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = "not installed"
    out.update(extra or {})
    return out


def machine_facts(device: str = "cpu") -> dict[str, Any]:
    """What a record's numbers depend on beyond its settings and versions.

    oneDNN chooses its CPU kernels by the instruction set (``cpu_capability``, capped by
    ``ONEDNN_MAX_CPU_ISA`` when that is set), and sums in another order on another one; the
    thread count changes the order too. Same settings, versions and these facts: the same
    numbers, bit for bit.
    """
    import torch

    from evalkit.workers import usable_cores  # here: evalkit.workers sits above the records

    out: dict[str, Any] = {"cpu": _cpu_model(), "cpu_capability": torch.backends.cpu.get_cpu_capability(),
                           "cores": usable_cores(), "torch_threads": torch.get_num_threads(), "device": device}
    if os.environ.get("ONEDNN_MAX_CPU_ISA"):
        out["onednn_max_cpu_isa"] = os.environ["ONEDNN_MAX_CPU_ISA"]
    if device.startswith("cuda") and torch.cuda.is_available():
        out["gpu"] = torch.cuda.get_device_name(torch.device(device))
    return out


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _git_commit(root: Path) -> tuple[str, bool] | None:
    """``(commit, dirty)`` of the git checkout whose top level is ``root``; ``None`` if it is not one."""
    def git(*args: str) -> str:
        return subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, timeout=5,
                              check=True).stdout.strip()

    try:
        top = git("rev-parse", "--show-toplevel")
        if not top or Path(top).resolve() != root.resolve():  # e.g. a venv inside some other repository
            return None
        sha = git("rev-parse", "HEAD")
        dirty = bool(git("status", "--porcelain", "--untracked-files=no"))
    except (OSError, subprocess.SubprocessError):
        return None
    return (sha, dirty) if sha else None


def build_info() -> dict[str, Any]:
    """Which code this is: ``{"commit", "dirty", "from"}``.

    A source checkout (or an editable install of one) asks git (``from: "git"``); an installed
    package reads the commit and dirty flag written into it when it was built
    (``evalkit/_build_info.py``, ``from: "build"``); neither: ``commit`` is ``None``.
    """
    src = Path(__file__).resolve().parent.parent
    from evalkit import _build_info

    if getattr(_build_info, "COMMIT", None):
        return {"commit": _build_info.COMMIT, "dirty": bool(_build_info.DIRTY), "from": "build"}
    live = _git_commit(src)
    if live:
        return {"commit": live[0], "dirty": live[1], "from": "git"}
    return {"commit": None, "dirty": None, "from": None}


def git_sha() -> str | None:
    """The commit of the code that runs (``+dirty`` if it was modified): :func:`build_info` as one string."""
    info = build_info()
    if not info["commit"]:
        return None
    return info["commit"] + ("+dirty" if info["dirty"] else "")


def cell_id(cell: dict[str, Any]) -> str:
    """A readable, unique file stem for a run cell (suite, task, camera, backbone, protocol, seed)."""
    readable = "__".join(str(cell[k]) for k in ("suite", "task", "camera", "backbone", "protocol"))
    return f"{readable}__seed{cell['seed']}__{stable_hash(cell, 10)}"


def record_path(results_dir: str | Path, cell: dict[str, Any]) -> Path:
    """Where the record of ``cell`` lives: ``<results_dir>/runs/<cell id>.json``."""
    return Path(results_dir) / "runs" / f"{cell_id(cell)}.json"


def load_record(path: str | Path) -> dict[str, Any]:
    """Read one record."""
    with open(path) as f:
        return json.load(f)


def iter_records(results_dir: str | Path) -> list[dict[str, Any]]:
    """All complete records under ``<results_dir>/runs`` (temporary files are skipped)."""
    runs = Path(results_dir) / "runs"
    return [load_record(p) for p in sorted(runs.glob("*.json")) if not p.name.startswith(".")]


# --------------------------------------------------------------------------- the record schema


def is_fraction_metric(metric: str) -> bool:
    """Success-type metrics (``success``, ``success_any``, TriFinger's ``scaled_success``) are
    fractions in [0, 1] in records (and percentages in tables)."""
    return "success" in str(metric)


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _check_metrics(where: str, metrics: Any, problems: list[str]) -> None:
    if not isinstance(metrics, dict):
        problems.append(f"'{where}' is {_show(metrics)}, not an object of metrics")
        return
    for m, v in metrics.items():
        if not _is_number(v):
            problems.append(f"'{where}.{m}' is {_show(v)}, not a number")
        elif not math.isfinite(v):
            problems.append(f"'{where}.{m}' is {v!r}, not finite")
        elif is_fraction_metric(m) and not 0.0 <= v <= 1.0:
            problems.append(f"'{where}.{m}' is {v!r}, outside [0, 1] (a success rate)")


_TYPES = {str: "a string", int: "an integer", dict: "an object", list: "a list"}


def _check_type(where: str, v: Any, kind: type, problems: list[str], optional: bool = False) -> bool:
    if v is None and optional:
        return False
    ok = isinstance(v, kind) and not (kind is int and isinstance(v, bool))
    if not ok:
        problems.append(f"'{where}' is {_show(v)}, not {_TYPES[kind]}")
    return ok


def _show(v: Any) -> str:
    """A value as a problem names it: short values as they are, containers by their type."""
    if isinstance(v, (dict, list)):
        return f"a {'list' if isinstance(v, list) else 'object'}"
    text = repr(v)
    return text if len(text) <= 40 else text[:37] + "..."


def check_record(record: Any) -> list[str]:
    """What is wrong with a record, against schema :data:`RECORD_SCHEMA`; empty if nothing.

    Required: ``schema`` (1); ``cell`` with strings ``suite``, ``task``, ``camera``,
    ``backbone``, ``protocol`` and an integer ``seed``; strings ``benchmark_id`` and
    ``primary_metric``; ``highest`` and ``final``, objects of finite numbers that hold the
    primary metric (success-type metrics, :func:`is_fraction_metric`, in [0, 1]);
    ``evaluations``, a list of objects whose metrics obey the same rules; ``backbone`` with a
    string ``weights_sha256``. Checked where present: ``highest_evaluation`` (an index into
    ``evaluations``, or null), ``backbone.name``/``arch``/``inputs`` (strings), ``policy``,
    ``config``, ``demos`` (objects; ``demos.expert_success_rate`` a number in [0, 1] or null),
    ``created`` (a string).
    """
    if not isinstance(record, dict):
        return [f"the record is {type(record).__name__}, not an object"]
    problems: list[str] = []
    schema = record.get("schema")
    if schema != RECORD_SCHEMA:
        problems.append("no 'schema'" if schema is None else
                        f"'schema' is {schema!r}; this evalkit reads schema {RECORD_SCHEMA}")
        return problems
    missing = [k for k in ("cell", "benchmark_id", "primary_metric", "highest", "final", "evaluations", "backbone")
               if k not in record]
    if missing:
        problems.append("missing " + ", ".join(f"'{k}'" for k in missing))
    _check_cell(record, problems)
    for k in ("benchmark_id", "primary_metric"):
        if k in record:
            _check_type(k, record[k], str, problems)
    primary = record.get("primary_metric") if isinstance(record.get("primary_metric"), str) else None
    _check_results(record, primary, problems)
    _check_backbone(record, problems)
    _check_extras(record, problems)
    return problems


def _check_cell(record: dict[str, Any], problems: list[str]) -> None:
    """``cell``: an object with the string keys of a cell and an integer ``seed``."""
    cell = record.get("cell")
    if "cell" in record and _check_type("cell", cell, dict, problems):
        for k in ("suite", "task", "camera", "backbone", "protocol", "seed"):
            if k not in cell:
                problems.append(f"missing 'cell.{k}'")
            else:
                _check_type(f"cell.{k}", cell[k], int if k == "seed" else str, problems)


def _check_results(record: dict[str, Any], primary: str | None, problems: list[str]) -> None:
    """``highest`` and ``final`` (metrics, holding the ``primary`` metric), ``evaluations`` (a list of
    objects whose metrics of ``highest`` and the primary one are checked) and ``highest_evaluation``
    (an index into ``evaluations``, or null)."""
    for k in ("highest", "final"):
        if k in record:
            _check_metrics(k, record[k], problems)
            if primary and isinstance(record[k], dict) and primary not in record[k]:
                problems.append(f"'{k}' has no '{primary}' (the primary metric)")
    evals = record.get("evaluations")
    if "evaluations" in record and _check_type("evaluations", evals, list, problems):
        for i, e in enumerate(evals):
            if not isinstance(e, dict):
                problems.append(f"'evaluations[{i}]' is {type(e).__name__}, not an object")
                continue
            names = set(record.get("highest") or {}) if isinstance(record.get("highest"), dict) else set()
            _check_metrics(f"evaluations[{i}]", {m: e[m] for m in sorted(names | {primary} - {None}) if m in e},
                           problems)
    hi = record.get("highest_evaluation")
    if hi is not None and _check_type("highest_evaluation", hi, int, problems) and isinstance(evals, list) \
            and not 0 <= hi < len(evals):
        problems.append(f"'highest_evaluation' is {hi}, not an index of the {len(evals)} evaluations")


def _check_backbone(record: dict[str, Any], problems: list[str]) -> None:
    """``backbone``: an object with a string ``weights_sha256`` and, where present, string (or null)
    ``name``, ``arch`` and ``inputs``."""
    bb = record.get("backbone")
    if "backbone" in record and _check_type("backbone", bb, dict, problems):
        if "weights_sha256" not in bb:
            problems.append("missing 'backbone.weights_sha256'")
        else:
            _check_type("backbone.weights_sha256", bb["weights_sha256"], str, problems)
        for k in ("name", "arch", "inputs"):
            if k in bb:
                _check_type(f"backbone.{k}", bb[k], str, problems, optional=True)


def _check_extras(record: dict[str, Any], problems: list[str]) -> None:
    """Where present: ``policy``, ``config`` and ``demos`` (objects or null), ``demos.expert_success_rate``
    (a number in [0, 1] or null) and ``created`` (a string or null)."""
    for k in ("policy", "config", "demos"):
        if k in record:
            _check_type(k, record[k], dict, problems, optional=True)
    rate = (record.get("demos") or {}).get("expert_success_rate") if isinstance(record.get("demos"), dict) else None
    if rate is not None and not (_is_number(rate) and math.isfinite(rate) and 0.0 <= rate <= 1.0):
        problems.append(f"'demos.expert_success_rate' is {rate!r}, not a number in [0, 1]")
    if "created" in record:
        _check_type("created", record["created"], str, problems, optional=True)


def read_records(results_dir: str | Path) -> tuple[list[tuple[Path, dict[str, Any]]], list[str]]:
    """The valid records under ``<results_dir>/runs`` with their paths; and one line per bad one.

    A file that is not valid JSON (truncated, garbled) or breaks the schema
    (:func:`check_record`) is named, with what is wrong, and left out; the rest are returned.
    """
    runs = Path(results_dir) / "runs"
    good: list[tuple[Path, dict[str, Any]]] = []
    bad: list[str] = []
    for p in sorted(runs.glob("*.json")):
        if p.name.startswith("."):
            continue
        try:
            rec = load_record(p)
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            bad.append(f"skipped record {p}: not readable JSON ({type(e).__name__}: {e})")
            continue
        problems = check_record(rec)
        if problems:
            shown = "; ".join(problems[:3]) + (f"; and {len(problems) - 3} more" if len(problems) > 3 else "")
            bad.append(f"skipped record {p}: {shown}")
            continue
        good.append((p, rec))
    return good, bad


def best_evaluation(evaluations: list[dict[str, Any]], primary: str, lower_is_better: bool = False) -> int:
    """Index of the evaluation with the best ``primary`` metric; ties go to the earlier one.

    That is how the original loops pick their reported maximum: they keep a running best and
    replace it only on a strictly better value (CortexBench's ``train_loop.py``, R3M's
    ``train_loop.py``), so the first of equal evaluations stands.
    """
    if not evaluations:
        raise ValueError("no evaluations to choose from")
    values = [float(e[primary]) for e in evaluations]
    best = min(values) if lower_is_better else max(values)
    return values.index(best)


def summarise(evaluations: list[dict[str, Any]], metrics: tuple[str, ...] | list[str],
              lower_is_better: tuple[str, ...] | list[str] = ()) -> tuple[dict, dict, int | None]:
    """``highest`` and ``final`` of a run: two evaluations' metrics, never a mix.

    ``highest`` is the evaluation with the best primary metric (``metrics[0]``; the earlier
    one on a tie), every metric taken from that one evaluation; ``final`` is the last
    evaluation. A primary metric in ``lower_is_better`` is minimised, not maximised.

    Returns:
        ``(highest, final, index of the highest evaluation)``; empty dicts and ``None`` without
        evaluations.
    """
    if not evaluations:
        return {}, {}, None
    primary = metrics[0]
    i = best_evaluation(evaluations, primary, primary in lower_is_better)
    highest = {m: evaluations[i][m] for m in metrics}
    final = {m: evaluations[-1][m] for m in metrics}
    return highest, final, i


def write_record(path: Path, record: dict[str, Any]) -> Path:
    """Write a finished run's record atomically (temporary file + rename)."""
    record = {"schema": RECORD_SCHEMA, "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
              **record}
    atomic_write_json(path, record)
    log.info("record written: %s", path)
    return path
