"""Tables of our runs: one per group (protocol, benchmark id, policy), per task, with marks and notes."""

from __future__ import annotations

import logging
import math
from collections import defaultdict
from dataclasses import dataclass, field
from typing import Any

from evalkit.records import is_fraction_metric
from evalkit.report.options import FEWER_SEEDS, FEWER_TASKS, ReportOptions
from evalkit.report.samples import Cell, Sample, cell_stats

log = logging.getLogger(__name__)


@dataclass
class Table:
    """A rendered-ready table: header, rows of text cells, numeric long form, notes."""

    name: str
    title: str
    header: list[str]
    rows: list[list[str]]
    long: list[dict[str, Any]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    bars: list[dict[str, Any]] = field(default_factory=list)  # row, series, mean, err, kind (ours|paper)
    ylabel: str = ""  # what the plot's y axis shows
    bounded: bool = False  # a 0-100 axis (success in %, DMC's normalised score)


def fmt(cell: Cell | None, latex: bool = False) -> str:
    """``57.0 ± 2.0 (n=4)†`` (Markdown) or ``57.0{\\scriptsize $\\pm$2.0} (n=4)`` (LaTeX)."""
    if cell is None:
        return "—" if not latex else "--"
    ci = cell.ci
    pm = "" if math.isnan(ci.half_width) else (f" ± {ci.half_width:.1f}" if not latex
                                               else f"{{\\scriptsize $\\pm${ci.half_width:.1f}}}")
    marks = cell.marks
    if latex:
        marks = marks.replace(FEWER_SEEDS, "$^\\dagger$").replace(FEWER_TASKS, "$^\\ddagger$")
    cam = f" [{cell.note}]" if cell.note.startswith("camera") else ""  # cameras=best names its camera
    return f"{ci.mean:.1f}{pm} (n={ci.n}){marks}{cam}"


def fmt_paper(value: float | None, pm: float | None, latex: bool = False) -> str:
    if value is None:
        return "—" if not latex else "--"
    if pm is None:
        return f"{value:.1f}"
    return f"{value:.1f} ± {pm:.1f}" if not latex else f"{value:.1f}{{\\scriptsize $\\pm${pm:.1f}}}"


def fmt_diff(ours: Cell | None, paper: float | None) -> str:
    if ours is None or paper is None:
        return "—"
    return f"{ours.ci.mean - paper:+.1f}"


def _long(table: str, row: str, column: str, source: str, cell: Cell | None = None, value: float | None = None,
          pm: float | None = None) -> dict[str, Any]:
    if cell is not None:
        return {"table": table, "row": row, "column": column, "source": source, "mean": round(cell.ci.mean, 4),
                "half_width": None if math.isnan(cell.ci.half_width) else round(cell.ci.half_width, 4),
                "n": cell.ci.n, "seeds_required": cell.required, "marks": cell.marks, "note": cell.note}
    return {"table": table, "row": row, "column": column, "source": source, "mean": value, "half_width": pm,
            "n": None, "seeds_required": None, "marks": "", "note": ""}


EXPERT_BAR = 0.9
"""Tasks whose demos came from an expert below this success rate get a footnote under every table."""


def expert_notes(samples: list[Sample]) -> list[str]:
    """One footnote per task whose expert succeeded on fewer than 90% of its demo attempts."""
    seen: dict[tuple, Sample] = {}
    for s in samples:
        if s.expert_rate is not None and s.expert_rate < EXPERT_BAR:
            seen.setdefault((s.suite, s.task, s.expert), s)
    return [f"{suite}/{task}: its demos come from an expert ({expert}) that succeeded on "
            f"{100 * s.expert_rate:.0f}% of its demo attempts" + (f" ({s.expert_note})." if s.expert_note else ".")
            for (suite, task, expert), s in sorted(seen.items(), key=lambda kv: tuple(map(str, kv[0])))]


def _group_notes(group: tuple[str, str, str], samples: list[Sample], opts: ReportOptions) -> list[str]:
    cams = sorted({s.camera for s in samples})
    ids = sorted({s.benchmark_id for s in samples})
    notes = [f"Protocol `{group[0]}`; benchmark id{'s' if len(ids) > 1 else ''}: " + "; ".join(f"`{i}`" for i in ids)]
    mode = {"mean": "per seed, the mean over the cameras", "pool": "every camera x seed is one sample",
            "best": "the camera with the higher mean (named in the cell)", "separate": "one row per camera"}
    notes.append(f"Cameras: {', '.join(cams)}; combined by cameras={opts.cameras} ({mode[opts.cameras]})."
                 if len(cams) > 1 else f"Camera: {cams[0]} (cameras={opts.cameras}; one camera, nothing combined).")
    notes.append(f"Mean ± {round(100 * opts.confidence)}% confidence interval over seeds (Student t), n seeds; "
                 f"{FEWER_SEEDS}: fewer seeds than the protocol asks for.")
    return notes + expert_notes(samples)


def per_task_tables(samples: list[Sample], opts: ReportOptions) -> list[Table]:
    """One table per group and per "highest"/"final": rows (suite, task), columns backbones."""
    out = []
    groups: dict[tuple, list[Sample]] = defaultdict(list)
    for s in samples:
        groups[s.group].append(s)
    for gi, (group, ss) in enumerate(sorted(groups.items())):
        backbones = sorted({s.backbone for s in ss})
        rows_keys = sorted({(s.suite, s.task, s.camera if opts.cameras == "separate" else "") for s in ss})
        metric = ss[0].metric
        for summary in ("highest", "final"):
            name = f"tasks_{group[0]}_g{gi}_{summary}"
            header = ["suite", "task"] + backbones
            rows, long, bars = [], [], []
            for suite, task, cam in rows_keys:
                label = task + (f" [{cam}]" if cam else "")
                row = [suite, label]
                for b in backbones:
                    cs = [s for s in ss if (s.suite, s.task) == (suite, task) and s.backbone == b
                          and (not cam or s.camera == cam)]
                    cell = cell_stats(cs, summary, opts.cameras, opts.confidence) if cs else None
                    row.append(fmt(cell))
                    if cell:
                        long.append(_long(name, f"{suite}/{label}", b, "ours", cell))
                        bars.append({"row": label, "series": f"{b} (ours)", "mean": cell.ci.mean,
                                     "err": cell.ci.half_width, "kind": "ours"})
                rows.append(row)
            title = (f"{summary.capitalize()} {metric} per task ({'the best evaluation' if summary == 'highest' else 'last evaluation'}), "
                     f"protocol {group[0]}")
            if any(s.inputs == "state" for s in ss):
                title += ": state oracle (the simulator's observation, no vision: a check of BC, not a backbone)"
            ylabel, bounded = metric_axis(metric)
            out.append(Table(name, title, header, rows, long, _group_notes(group, ss, opts), bars, ylabel, bounded))
    return out


# --------------------------------------------------------------------------- the paper's layouts



def metric_axis(metric: str) -> tuple[str, bool]:
    """The y label of a plot of ``metric`` as tables show it, and whether its axis is 0-100."""
    if is_fraction_metric(metric):
        return f"{metric} (%)", True
    if metric == "score":  # DMC: return / 10, CortexBench's normalised score
        return "normalised score (0-100)", True
    return metric, False
