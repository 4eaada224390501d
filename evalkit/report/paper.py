"""The paper's tables: the published numbers beside ours, in the paper's layouts."""

from __future__ import annotations

import csv
import logging
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Iterable

if TYPE_CHECKING:
    from importlib.resources.abc import Traversable


from evalkit.report.options import FEWER_SEEDS, FEWER_TASKS, PAPER_ORDER, ReportOptions
from evalkit.report.propagation import PROPAGATION_TABLE
from evalkit.report.samples import Sample, _norm, cell_stats, mean_over_tasks, suite_tasks
from evalkit.report.tables import Table, _group_notes, _long, expert_notes, fmt, fmt_diff, fmt_paper

log = logging.getLogger(__name__)


@dataclass
class PaperRow:
    """One published number."""

    table: str
    suite: str
    arch: str
    method: str
    task: str
    value: float
    pm: float | None
    pm_kind: str
    seeds: int | None
    metric: str


def load_paper(paper_dir: Path | Traversable) -> list[PaperRow]:
    """Every published number in ``<paper_dir>/*.csv``.

    ``paper_dir`` is a folder or an :mod:`importlib.resources` ``Traversable`` (the installed
    ``evalkit.published``): its files are listed and read through that interface only.
    """
    rows = []
    for entry in sorted((e for e in paper_dir.iterdir() if e.name.endswith(".csv") and e.is_file()),
                        key=lambda e: e.name):
        with entry.open("r", newline="", encoding="utf-8") as f:
            for r in csv.DictReader(f):
                rows.append(PaperRow(r["table"], r["suite"], r["arch"], r["method"], r["task"], float(r["value"]),
                                     float(r["pm"]) if r["pm"] else None, r["pm_kind"],
                                     int(r["seeds"]) if r["seeds"] else None, r["metric"]))
    return rows


def method_of(backbone: str, methods: Iterable[str], mapping: dict[str, str]) -> str | None:
    """The paper method a backbone stands for: ``map=`` first, else the longest method-name prefix."""
    name = backbone.split("@")[0]
    if name in mapping:
        return mapping[name]
    n = _norm(name)
    hits = [m for m in methods if n.startswith(_norm(m))]
    return max(hits, key=lambda m: len(_norm(m))) if hits else None


def _match_task(paper_task: str, tasks: Iterable[str]) -> list[str]:
    key = _norm(paper_task)
    return [t for t in tasks if key and key in _norm(t)]


PM_NOTE = {"ci95": "published ± is the 95% confidence interval", "std": "published ± is the standard deviation "
           "over seeds (paper text)", "none": "published without ±",
           "unstated": "published ± of a kind the paper does not state"}


def paper_tables(samples: list[Sample], paper: list[PaperRow], opts: ReportOptions) -> list[Table]:
    """The paper's tables with our backbones beside the published methods."""
    by_table: dict[str, list[PaperRow]] = defaultdict(list)
    for p in paper:
        by_table[p.table].append(p)
    wanted = opts.tables
    out = []
    order = {label: i for i, label in enumerate(PAPER_ORDER)}
    for label, prs in sorted(by_table.items(), key=lambda kv: (order.get(kv[0], len(order)), kv[0])):
        if wanted == "none" or (isinstance(wanted, list) and label not in wanted):
            continue
        if label == PROPAGATION_TABLE:  # evalkit propagate's records: evalkit.report.propagation
            continue
        suites = {p.suite for p in prs}
        # the paper's tables compare vision backbones: the state oracle has its own tables only
        ours = [s for s in samples if _norm(s.suite) in {_norm(x) for x in suites} and s.inputs == "pixels"]
        if not ours and wanted == "auto":
            continue
        by_proto: dict[tuple, list[Sample]] = defaultdict(list)
        for s in ours:
            by_proto[(s.group[0], s.group[2])].append(s)
        if not by_proto:
            by_proto[("", "")] = []
        for pi, (pkey, ss) in enumerate(sorted(by_proto.items())):
            if len(suites) > 1:
                t = _suite_rows_table(label, prs, ss, opts)
            elif len({p.arch for p in prs}) == 1 and "Mean" not in {p.task for p in prs}:
                t = _task_rows_table(label, prs, ss, opts)
            else:
                t = _method_rows_table(label, prs, ss, opts)
            t.name = f"{label.replace('tab:', 'paper_')}_{pkey[0] or 'none'}_p{pi}"
            if ss:
                groups = sorted({s.group for s in ss})
                for g in groups:
                    t.notes += _group_notes(g, [s for s in ss if s.group == g], opts)[:2]
                t.notes.append(f"Ours: mean ± {round(100 * opts.confidence)}% CI over seeds (Student t), n seeds; "
                               f"{FEWER_SEEDS}: fewer seeds than the protocol asks for; {FEWER_TASKS}: mean over "
                               "fewer tasks than the suite has; Δ = ours − the method the backbone stands for "
                               "(map=<backbone>:<Method>).")
                t.notes += expert_notes(ss)
            else:
                t.notes.append("No records of ours for this table.")
            archs = sorted({p.arch for p in prs})
            other = sorted({f"{s.backbone} ({s.arch})" for s in ss if s.arch not in archs})
            if other:
                t.notes.append(f"The paper's numbers are for {paper_archs(prs)}; ours with another architecture: "
                               f"{', '.join(other)}" + (" (no Δ across architectures)."
                                                       if len(archs) > 1 or "Mean" in {p.task for p in prs}
                                                       else "."))
            kinds = sorted({p.pm_kind for p in prs})
            t.notes.append("Paper: " + "; ".join(PM_NOTE.get(k, k) for k in kinds) +
                           (f"; {prs[0].seeds} seeds" if prs[0].seeds else "") + f"; {prs[0].metric}.")
            out.append(t)
    return out


def paper_archs(prs: list[PaperRow]) -> str:
    """The architectures a paper table's numbers are for, in words; methods whose architecture the
    paper does not state (e.g. Theia) are named as such instead of leaving an empty label."""
    named = sorted({p.arch for p in prs if p.arch.strip()})
    unstated = list(dict.fromkeys(p.method for p in prs if not p.arch.strip()))
    parts = named + ([f"an architecture not stated for {', '.join(unstated)}"] if unstated else [])
    return ", ".join(parts) if parts else "an architecture the paper does not state"


def _our_columns(ss: list[Sample], methods: list[str], opts: ReportOptions) -> list[tuple[str, str | None]]:
    return [(b, method_of(b, methods, opts.mapping)) for b in sorted({s.backbone for s in ss})]


def paper_axis(prs: list[PaperRow]) -> tuple[str, bool]:
    """The y label of a paper table's plot (its metrics; DMC's score named apart) and whether it is 0-100."""
    by_metric: dict[str, list[str]] = defaultdict(list)
    for p in prs:
        if p.task not in by_metric[p.metric]:
            by_metric[p.metric].append(p.task)
    bounded = all("%" in m or "score" in m for m in by_metric)
    if len(by_metric) == 1:
        return next(iter(by_metric)), bounded
    return "; ".join(f"{m}: {', '.join(ts)}" for m, ts in by_metric.items()), bounded


def with_paper_bars(ours: list[dict[str, Any]], published: dict[str, list[tuple[str, PaperRow]]]
                    ) -> list[dict[str, Any]]:
    """The plot's bars: for every row (task or suite) with a bar of ours, each published method of
    that row with its published ± (none where the paper gives none), then ours."""
    rows = list(dict.fromkeys(b["row"] for b in ours))
    paper = [{"row": r, "series": f"{name} (paper)", "mean": p.value, "err": p.pm, "kind": "paper"}
             for r in rows for name, p in published.get(r, [])]
    return paper + ours


def _header(methods: list[str], cols: list[tuple[str, str | None]]) -> list[str]:
    """``Tasks``, the paper's methods, then each of ours with its Δ to the method it stands for."""
    header = ["Tasks"] + methods
    for b, m in cols:
        header += [f"{b} (ours)"] + ([f"Δ vs {m}"] if m else [])
    return header


def _task_rows_table(label: str, prs: list[PaperRow], ss: list[Sample], opts: ReportOptions) -> Table:
    """Rows: the paper's tasks; columns: the paper's methods, then ours and Δ (tab:franka)."""
    methods = list(dict.fromkeys(p.method for p in prs))
    tasks = list(dict.fromkeys(p.task for p in prs))
    pv = {(p.task, p.method): p for p in prs}
    cols = _our_columns(ss, methods, opts)
    header = _header(methods, cols)
    rows, long, bars = [], [], []
    published: dict[str, list[tuple[str, PaperRow]]] = {}
    our_tasks = sorted({s.task for s in ss})
    for task in tasks:
        row = [task] + [fmt_paper(pv[(task, m)].value, pv[(task, m)].pm) if (task, m) in pv else "—" for m in methods]
        for m in methods:
            if (task, m) in pv:
                long.append(_long(label, task, m, "paper", value=pv[(task, m)].value, pm=pv[(task, m)].pm))
        matched = _match_task(task, our_tasks)
        for b, m in cols:
            cs = [s for s in ss if s.backbone == b and s.task in matched]
            cell = cell_stats(cs, "highest", opts.cameras, opts.confidence) if cs else None
            ref = pv.get((task, m)).value if m and (task, m) in pv else None
            row += [fmt(cell)] + ([fmt_diff(cell, ref)] if m else [])
            if cell:
                long.append(_long(label, task, b, "ours", cell))
                bars.append({"row": task, "series": f"{b} (ours)", "mean": cell.ci.mean, "err": cell.ci.half_width,
                             "kind": "ours"})
            if ref is not None and cell:
                long.append(_long(label, task, f"Δ {b} vs {m}", "diff", value=round(cell.ci.mean - ref, 4)))
        published[task] = [(m, pv[(task, m)]) for m in methods if (task, m) in pv]
        rows.append(row)
    return Table("", f"{label}: highest success per task, the paper's methods and ours", header, rows, long, [],
                 with_paper_bars(bars, published), *paper_axis(prs))


def _suite_rows_table(label: str, prs: list[PaperRow], ss: list[Sample], opts: ReportOptions) -> Table:
    """Rows: suites (the mean over each suite's tasks); columns: methods, ours, Δ (tab:cortexbench)."""
    methods = list(dict.fromkeys(p.method for p in prs))
    rows_def = list(dict.fromkeys((p.suite, p.task) for p in prs))
    pv = {(p.suite, p.method): p for p in prs}
    cols = _our_columns(ss, methods, opts)
    header = _header(methods, cols)
    rows, long, bars = [], [], []
    published: dict[str, list[tuple[str, PaperRow]]] = {}
    for suite, shown in rows_def:
        ours_suite = [s for s in ss if _norm(s.suite) == _norm(suite)]
        groups = sorted({s.group for s in ours_suite}) or [None]
        for gi, g in enumerate(groups):
            name = shown + (f" [{gi + 1}]" if len(groups) > 1 else "")
            row = [name] + [fmt_paper(pv[(suite, m)].value, pv[(suite, m)].pm) if (suite, m) in pv else "—"
                            for m in methods]
            if gi == 0:
                for m in methods:
                    if (suite, m) in pv:
                        long.append(_long(label, shown, m, "paper", value=pv[(suite, m)].value, pm=pv[(suite, m)].pm))
            for b, m in cols:
                cs = [s for s in ours_suite if s.backbone == b and s.group == g]
                real_suite = cs[0].suite if cs else suite
                cell = mean_over_tasks(cs, "highest", opts.cameras, opts.confidence, suite_tasks(real_suite)) \
                    if cs else None
                ref = pv[(suite, m)].value if m and (suite, m) in pv else None
                row += [fmt(cell)] + ([fmt_diff(cell, ref)] if m else [])
                if cell:
                    long.append(_long(label, name, b, "ours", cell))
                    bars.append({"row": name, "series": f"{b} (ours)", "mean": cell.ci.mean,
                                 "err": cell.ci.half_width, "kind": "ours"})
                if ref is not None and cell:
                    long.append(_long(label, name, f"Δ {b} vs {m}", "diff", value=round(cell.ci.mean - ref, 4)))
            published[name] = [(m, pv[(suite, m)]) for m in methods if (suite, m) in pv]
            rows.append(row)
    t = Table("", f"{label}: per suite, the mean over its tasks (highest), the paper's methods and ours",
              header, rows, long, [], with_paper_bars(bars, published), *paper_axis(prs))
    t.notes.append(f"A suite row of ours averages its tasks per seed first (seeds with every task run), "
                   f"then takes the CI over seeds; {FEWER_TASKS} when fewer tasks than the suite has were run.")
    return t


def _method_rows_table(label: str, prs: list[PaperRow], ss: list[Sample], opts: ReportOptions) -> Table:
    """Rows: (arch, method) of the paper, then ours and Δ; columns: tasks (+ Mean) (scalability, ablation)."""
    tasks = list(dict.fromkeys(p.task for p in prs))
    methods = list(dict.fromkeys(p.method for p in prs))
    pv = {(p.arch, p.method, p.task): p for p in prs}
    paper_rows = list(dict.fromkeys((p.arch, p.method) for p in prs))
    header = ["Arch.", "Method"] + tasks
    rows, long, bars = [], [], []
    for arch, m in paper_rows:
        rows.append([arch, m] + [fmt_paper(pv[(arch, m, t)].value, pv[(arch, m, t)].pm) if (arch, m, t) in pv
                                 else "—" for t in tasks])
        for t in tasks:
            if (arch, m, t) in pv:
                long.append(_long(label, f"{arch} {m}", t, "paper", value=pv[(arch, m, t)].value,
                                  pm=pv[(arch, m, t)].pm))
    our_tasks = sorted({s.task for s in ss})
    for b, m in _our_columns(ss, methods, opts):
        bs = [s for s in ss if s.backbone == b]
        arch = bs[0].arch
        cells = []
        for t in tasks:
            if t == "Mean":
                cell = mean_over_tasks([s for s in bs if any(s.task in _match_task(x, our_tasks) for x in tasks)],
                                       "highest", opts.cameras, opts.confidence,
                                       [x for x in tasks if x != "Mean"])
            else:
                cs = [s for s in bs if s.task in _match_task(t, our_tasks)]
                cell = cell_stats(cs, "highest", opts.cameras, opts.confidence) if cs else None
            cells.append(cell)
            if cell:
                long.append(_long(label, f"{arch} {b}", t, "ours", cell))
                bars.append({"row": t, "series": f"{b} (ours)", "mean": cell.ci.mean, "err": cell.ci.half_width,
                             "kind": "ours"})
        rows.append([arch, f"{b} (ours)"] + [fmt(c) for c in cells])
        ref_key = next(((a, mm) for a, mm in paper_rows if mm == m and a == arch), None)  # same arch only
        if m and ref_key:
            diffs = []
            for t, c in zip(tasks, cells):
                ref = pv.get((*ref_key, t))
                diffs.append(fmt_diff(c, ref.value if ref else None))
                if ref and c:
                    long.append(_long(label, f"Δ {b} vs {ref_key[0]} {m}", t, "diff", value=round(c.ci.mean - ref.value, 4)))
            rows.append(["", f"Δ vs {ref_key[0]} {m}"] + diffs)
    several = len({a for a, _ in paper_rows}) > 1
    published = {t: [(f"{a} {m}".strip() if several else m, pv[(a, m, t)]) for a, m in paper_rows if (a, m, t) in pv]
                 for t in tasks}
    return Table("", f"{label}: highest success per task, the paper's rows and ours", header, rows, long, [],
                 with_paper_bars(bars, published), *paper_axis(prs))
