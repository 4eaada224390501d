"""Run records: one JSON file per run, written atomically, reused unless forced.

A record holds the resolved config, package versions, git sha, benchmark id, backbone
weights sha256, per-evaluation results, the "highest" and "final" value of every metric,
and seconds per phase. Tables and confidence intervals are computed from records only.
"""

from __future__ import annotations

import datetime as _dt
import json
import logging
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


def git_sha() -> str | None:
    """The commit of the evalkit source tree, if it is a git checkout (``+dirty`` if modified)."""
    src = Path(__file__).resolve().parent.parent
    try:
        sha = subprocess.run(["git", "-C", str(src), "rev-parse", "HEAD"], capture_output=True, text=True,
                             timeout=5, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(src), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5).stdout.strip()
        return sha + ("+dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return None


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
