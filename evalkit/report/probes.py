"""The probe table: ``evalkit probe`` records (``<results_dir>/probes``) beside the BC tables.

One table per (suite, protocol): a row per task and camera, a column per backbone (its weights'
sha256 prefix added where one name has several weights), each cell the held-out R² with its 95%
interval over held-out episodes. Records are checked first: a bad one is named and skipped.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from evalkit.report.options import ReportOptions
from evalkit.report.tables import Table


def check_probe_record(rec: Any) -> list[str]:
    """What is wrong with a probe record (empty: usable)."""
    if not isinstance(rec, dict) or rec.get("kind") != "probe":
        return ["not a probe record (kind is not 'probe')"]
    problems = []
    cell = rec.get("cell")
    if not isinstance(cell, dict) or not all(isinstance(cell.get(k), str)
                                             for k in ("suite", "task", "camera", "backbone", "protocol")):
        problems.append("cell: needs suite, task, camera, backbone and protocol as strings")
    r2, ci = rec.get("r2"), rec.get("r2_ci95")
    if not isinstance(r2, (int, float)) or isinstance(r2, bool) or not math.isfinite(r2) or r2 > 1:
        problems.append(f"r2: {r2!r} is not a finite number <= 1")
    if (not isinstance(ci, list) or len(ci) != 2 or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in ci)
            or ci[0] > ci[1]):
        problems.append(f"r2_ci95: {ci!r} is not [low, high]")
    if not isinstance(rec.get("backbone"), dict) or not isinstance(rec["backbone"].get("weights_sha256"), str):
        problems.append("backbone.weights_sha256 missing")
    return problems


def read_probe_records(results_dir: Path) -> tuple[list[dict[str, Any]], list[str]]:
    """The usable probe records under ``results_dir/probes`` and a warning per bad one."""
    out, warnings = [], []
    for path in sorted((Path(results_dir) / "probes").glob("*.json")):
        try:
            rec = json.loads(path.read_text())
        except (OSError, ValueError, UnicodeDecodeError) as exc:
            warnings.append(f"skipped probe record {path}: unreadable ({type(exc).__name__})")
            continue
        problems = check_probe_record(rec)
        if problems:
            warnings.append(f"skipped probe record {path}: {'; '.join(problems)}")
            continue
        out.append(rec)
    return out, warnings


def _wanted(rec: dict[str, Any], opts: ReportOptions) -> bool:
    cell = rec["cell"]
    return all(getattr(opts, key) is None or cell[key] in getattr(opts, key)
               for key in ("backbone", "suite", "task", "protocol"))


def probe_tables(opts: ReportOptions) -> tuple[list[Table], list[str]]:
    """The probe tables of ``opts.results_dir`` (none without probe records)."""
    records, warnings = read_probe_records(opts.results_dir)
    records = [r for r in records if _wanted(r, opts)]
    shas: dict[str, set[str]] = {}
    for r in records:
        shas.setdefault(r["cell"]["backbone"], set()).add(r["backbone"]["weights_sha256"])

    def column(r: dict[str, Any]) -> str:
        name = r["cell"]["backbone"]
        return name if len(shas[name]) == 1 else f"{name} ({r['backbone']['weights_sha256'][:8]})"

    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in records:
        groups.setdefault((r["cell"]["suite"], r["cell"]["protocol"]), []).append(r)
    tables = []
    for (suite, protocol), recs in sorted(groups.items()):
        cols = sorted({column(r) for r in recs})
        rows_keys = sorted({(r["cell"]["task"], r["cell"]["camera"]) for r in recs})
        cells = {(r["cell"]["task"], r["cell"]["camera"], column(r)): r for r in recs}
        rows, long = [], []
        for task, camera in rows_keys:
            row = [task if camera == "none" else f"{task} [{camera}]"]
            for c in cols:
                r = cells.get((task, camera, c))
                row.append("—" if r is None else f"{r['r2']:.3f} [{r['r2_ci95'][0]:.3f}, {r['r2_ci95'][1]:.3f}]")
                if r is not None:
                    long.append({"suite": suite, "task": task, "camera": camera, "backbone": c, "r2": r["r2"],
                                 "ci_low": r["r2_ci95"][0], "ci_high": r["r2_ci95"][1],
                                 "test_episodes": r["episodes"]["test"] if isinstance(r.get("episodes"), dict) else None})
            rows.append(row)
        notes = ["probe: ridge regression from the frozen embedding of each demo frame to the suite's observation "
                 "there; held-out R² (against the training mean, averaged over state dimensions) with a 95% interval "
                 "from resampling the held-out episodes (evalkit probe)"]
        tables.append(Table(name=f"probe_{suite}_{protocol}", title=f"Probe R² — {suite} ({protocol} demos)",
                            header=["task", *cols], rows=rows, long=long, notes=notes))
    return tables, warnings
