"""The paper's label-propagation table: ``evalkit propagate`` records beside the published numbers.

Rows: the paper's methods (``evalkit/published/tab_main_video_label_propagation.csv``), then one
row per backbone of ours (its weights' sha256 prefix added where one name has several weights)
and its difference to the method it stands for (``map=<backbone>:<Method>``, else the longest
method-name prefix). Columns: DAVIS J&F, J and F means, VIP mIoU, JHMDB PCK@0.1 and @0.2. As the
paper reports the best setting of a grid search per method, each cell of ours is the best record
(by the dataset's primary metric) among that backbone's settings on the same benchmark id; the
notes name the setting and how many were tried. Records are checked first: a bad one is named and
skipped.
"""

from __future__ import annotations

import json
import math
from collections import defaultdict
from pathlib import Path
from typing import Any

from evalkit.report.options import ReportOptions
from evalkit.report.tables import Table

PROPAGATION_TABLE = "tab:main_video_label_propagation"
"""The published table's label in ``evalkit/published`` (the paper's ``table:main_video_label_propagation``)."""

COLUMNS = (("davis", "J&F_m", "jf_mean"), ("davis", "J_m", "j_mean"), ("davis", "F_m", "f_mean"),
           ("vip", "mIoU", "miou"), ("jhmdb", "PCK@0.1", "pck@0.1"), ("jhmdb", "PCK@0.2", "pck@0.2"))
"""(dataset, the published task name, the record's metric) per column."""


def check_propagation_record(rec: Any) -> list[str]:
    """What is wrong with a propagation record (empty: usable)."""
    if not isinstance(rec, dict) or rec.get("kind") != "propagation":
        return ["not a propagation record (kind is not 'propagation')"]
    problems = []
    cell = rec.get("cell")
    if not isinstance(cell, dict) or not all(isinstance(cell.get(k), str)
                                             for k in ("dataset", "split", "backbone", "settings")):
        problems.append("cell: needs dataset, split, backbone and settings as strings")
    m = rec.get("metrics")
    if not isinstance(m, dict) or not m or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                   and math.isfinite(v) and 0 <= v <= 100 for v in m.values()):
        problems.append(f"metrics: {m!r} is not an object of finite percentages")
    elif rec.get("primary_metric") not in m:
        problems.append(f"primary_metric {rec.get('primary_metric')!r} is not among the metrics")
    if not isinstance(rec.get("benchmark_id"), str):
        problems.append("benchmark_id missing")
    if not isinstance(rec.get("backbone"), dict) or not isinstance(rec["backbone"].get("weights_sha256"), str):
        problems.append("backbone.weights_sha256 missing")
    return problems


def read_propagation_records(results_dir: Path) -> tuple[list[dict[str, Any]], list[str]]:
    """The usable records under ``results_dir/propagation`` and a warning per bad one."""
    out, warnings = [], []
    for path in sorted((Path(results_dir) / "propagation").glob("*.json")):
        try:
            rec = json.loads(path.read_text())
        except (OSError, ValueError, UnicodeDecodeError) as exc:
            warnings.append(f"skipped propagation record {path}: unreadable ({type(exc).__name__})")
            continue
        problems = check_propagation_record(rec)
        if problems:
            warnings.append(f"skipped propagation record {path}: {'; '.join(problems)}")
            continue
        out.append(rec)
    return out, warnings


def best_records(records: list[dict[str, Any]]) -> dict[tuple[str, str], tuple[dict[str, Any], int]]:
    """Per (column name, dataset): the best record by its primary metric on the benchmark id with the
    most videos, and how many settings that benchmark id has."""
    shas: dict[str, set[str]] = defaultdict(set)
    for r in records:
        shas[r["cell"]["backbone"]].add(r["backbone"]["weights_sha256"])
    groups: dict[tuple[str, str], dict[str, list[dict[str, Any]]]] = defaultdict(lambda: defaultdict(list))
    for r in records:
        name = r["cell"]["backbone"]
        col = name if len(shas[name]) == 1 else f"{name} ({r['backbone']['weights_sha256'][:8]})"
        groups[(col, r["cell"]["dataset"])][r["benchmark_id"]].append(r)
    out = {}
    for key, by_bench in groups.items():
        bench = max(by_bench, key=lambda b: (by_bench[b][0].get("dataset", {}).get("videos", 0), b))
        recs = by_bench[bench]
        best = max(recs, key=lambda r: (r["metrics"][r["primary_metric"]], r["cell"]["settings"]))
        out[key] = (best, len(recs))
    return out


def propagation_tables(opts: ReportOptions, paper: list[Any]) -> tuple[list[Table], list[str]]:
    """The label-propagation table (none without records, unless ``tables=all`` or its label is named)."""
    from evalkit.report.paper import method_of

    records, warnings = read_propagation_records(opts.results_dir)
    if opts.backbone is not None:
        records = [r for r in records if r["cell"]["backbone"] in opts.backbone]
    wanted = opts.tables
    if wanted == "none" or (isinstance(wanted, list) and PROPAGATION_TABLE not in wanted):
        return [], warnings
    if not records and wanted == "auto":
        return [], warnings
    prs = [p for p in paper if p.table == PROPAGATION_TABLE]
    methods = list(dict.fromkeys(p.method for p in prs))
    pv = {(p.method, p.suite, p.task): p.value for p in prs}
    header = ["Method"] + [f"{d.upper() if d != 'jhmdb' else 'JHMDB'} {t}" for d, t, _ in COLUMNS]
    rows, long = [], []
    for m in methods:
        rows.append([m] + [f"{pv[(m, d, t)]:.1f}" if (m, d, t) in pv else "—" for d, t, _ in COLUMNS])
        long += [{"table": PROPAGATION_TABLE, "row": m, "column": f"{d} {t}", "kind": "paper", "value": pv[(m, d, t)],
                  "settings": None, "settings_tried": None, "benchmark_id": None}
                 for d, t, _ in COLUMNS if (m, d, t) in pv]  # the same columns as ours (one CSV)
    best = best_records(records)
    notes = []
    for col in sorted({c for c, _ in best}):
        cells = [best.get((col, d)) for d, _, _ in COLUMNS]
        rows.append([f"{col} (ours)"] + [f"{c[0]['metrics'][k]:.1f}" if c and k in c[0]["metrics"] else "—"
                                         for c, (_, _, k) in zip(cells, COLUMNS)])
        for c, (d, t, k) in zip(cells, COLUMNS):
            if c and k in c[0]["metrics"]:
                long.append({"table": PROPAGATION_TABLE, "row": col, "column": f"{d} {t}", "kind": "ours",
                             "value": c[0]["metrics"][k], "settings": c[0]["cell"]["settings"], "settings_tried": c[1],
                             "benchmark_id": c[0]["benchmark_id"]})
        ref = method_of(col.split(" (")[0], methods, opts.mapping)
        if ref:
            diffs = []
            for c, (d, t, k) in zip(cells, COLUMNS):
                ok = c and k in c[0]["metrics"] and (ref, d, t) in pv
                diffs.append(f"{c[0]['metrics'][k] - pv[(ref, d, t)]:+.1f}" if ok else "—")
            rows.append([f"Δ {col} vs {ref}"] + diffs)
        for d in ("davis", "vip", "jhmdb"):
            if (col, d) in best:
                r, n = best[(col, d)]
                notes.append(f"{col} on {d}: best of {n} setting(s), {r['cell']['settings']} "
                             f"(queue-radius-topk-temperature); benchmark {r['benchmark_id']}")
    notes.append("Paper: published without ±, best setting of a per-method grid search (ViT-S/16, Kinetics-400, "
                 "400 epochs). Ours: the best record of each backbone over the settings run (evalkit propagate "
                 "sweep=grid runs the grid), J and F as the official DAVIS evaluation, VIP mIoU over 20 classes, "
                 "JHMDB PCK of 0.6 x the person's joint-box diagonal.")
    table = Table(name="paper_main_video_label_propagation", title=f"{PROPAGATION_TABLE}: video label propagation, "
                  "the paper's methods and ours", header=header, rows=rows, long=long, notes=notes,
                  ylabel="score (%)", bounded=True)
    return [table], warnings
