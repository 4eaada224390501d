"""``python -m evalkit report``: tables and plots from run records, beside the paper's numbers.

Everything is computed from the records under ``<results_dir>/runs`` (never from logs).

- **Groups.** Records are averaged only within one group: the same protocol, the same
  benchmark id (camera aside, see below) and the same policy. Each group gets its own
  tables; a group's benchmark id is printed under them.
- **Cells.** Within a group a cell is (suite, task, backbone + weights sha256); its seeds
  give the mean and the Student-t 95% confidence interval (:func:`evalkit.stats.mean_ci`),
  for "highest" (the periodic evaluation with the best primary metric, every metric taken
  from it: what the papers report) and "final" (the last evaluation).
  A cell with fewer seeds than its protocol asks for is marked ``†``.
- **Cameras** (``cameras=``): ``mean`` (default; per seed, the mean over the cameras run,
  R3M's convention for Franka Kitchen), ``pool`` (every camera x seed is one sample),
  ``best`` (the camera with the higher mean, named), ``separate`` (one row per camera).
  The choice is stated under every table.
- **Paper layouts.** The tables of the paper (``evalkit/published/*.csv``, one file per table
  label) with our backbones beside the published methods and the difference to the method
  each backbone stands for (``map=<backbone>:<Method>``; by default a backbone whose name
  starts with a method's name, e.g. ``tobo_vit_s16`` -> ToBo). Suite-level rows
  (CortexBench) and "Mean" columns average the tasks per seed; ``‡`` marks a mean over
  fewer tasks than the suite has.

- **Bad records.** Every record is checked against its schema
  (:func:`evalkit.records.check_record`) before it is used: one that is not valid JSON
  (truncated), has a field of the wrong type, a non-finite number or a success rate outside
  [0, 1] is named with what is wrong and skipped with a warning; the rest is reported.

Outputs: Markdown on stdout, and under ``out=`` (default ``<results_dir>/report``) one
``.md``, ``.tex``, ``.csv`` (the table as shown), ``.long.csv`` (numbers) and ``.png``
per table (needs matplotlib): one group of bars per task or suite, the paper's methods with
their published ± (hatched) beside ours with confidence intervals, on a 0-100 axis for
success rates and DMC's normalised score.
"""

from __future__ import annotations

import csv
import logging
import math
import re
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Iterable

if TYPE_CHECKING:
    from importlib.resources.abc import Traversable

import numpy as np

from evalkit.errors import EvalkitError
from evalkit.fileio import atomic_write_bytes, stable_hash
from evalkit.records import best_evaluation, is_fraction_metric, read_records
from evalkit.stats import MeanCI, mean_ci

log = logging.getLogger(__name__)

CAMERA_MODES = ("mean", "pool", "best", "separate")
FEWER_SEEDS = "†"
FEWER_TASKS = "‡"
PAPER_ORDER = ("tab:franka", "tab:cortexbench", "tab:scale_franka", "tab:ablation_num_bottleneck",
               "tab:ablation_temp_diff", "tab:ablation_use_temp_diff", "tab:ablation_multi_frame")
"""The order in which the paper's tables are printed (others follow, alphabetically)."""
def _paper_dir() -> Path | Traversable:
    """The published numbers: the ``evalkit.published`` package data (``evalkit/published/*.csv``).

    Read from the folder beside this module where there is one (a checkout or an installed
    package), else through :mod:`importlib.resources` as it is (a zip member, ...), never
    through ``str()`` of it.
    """
    here = Path(__file__).resolve().parent / "published"
    if here.is_dir():
        return here
    from importlib.resources import files

    return files("evalkit.published")


PAPER_DIR = _paper_dir()
"""Published numbers (``evalkit/published/*.csv``, the package ``evalkit.published``)."""

REPORT_HELP = """usage: python -m evalkit report [key=value ...]

  results_dir=<dir>       records under <dir>/runs (default ./results)
  backbone=a,b suite=.. task=.. protocol=..   keep only these (comma-separated)
  benchmark=<text>        keep records whose benchmark id contains <text> (comma: any of)
  metric=<name>           default: each record's primary metric
  cameras=mean|pool|best|separate   how per-camera results combine (default mean)
  map=<backbone>:<Method>,...       which paper method a backbone stands for
  confidence=0.95         confidence level of the intervals
  tables=auto|all|none|<label>,...  paper layouts: auto (those with our records), all, none
  format=md,latex,csv     files to write (default all three)
  out=<dir>               where files go (default <results_dir>/report); out=none: stdout only
  plots=true|false        bar plots (PNG, needs matplotlib)
  paper=<dir>             published numbers (default: the copy installed with evalkit)
"""


# --------------------------------------------------------------------------- options


@dataclass
class ReportOptions:
    """What ``evalkit report`` reads, keeps and writes (see :data:`REPORT_HELP`)."""

    results_dir: Path = Path("./results")
    backbone: list[str] | None = None
    suite: list[str] | None = None
    task: list[str] | None = None
    protocol: list[str] | None = None
    benchmark: list[str] | None = None
    metric: str | None = None
    cameras: str = "mean"
    mapping: dict[str, str] = field(default_factory=dict)
    confidence: float = 0.95
    tables: list[str] | str = "auto"
    formats: tuple[str, ...] = ("md", "latex", "csv")
    out: Path | None = None
    plots: bool = True
    paper_dir: Path | None = None


def parse_args(argv: list[str]) -> ReportOptions:
    """``key=value`` arguments -> :class:`ReportOptions`.

    Raises:
        EvalkitError: for an unknown key or a bad value.
    """
    opts = ReportOptions()
    lists = {"backbone", "suite", "task", "protocol", "benchmark"}
    for tok in argv:
        if "=" not in tok:
            raise EvalkitError(f"report arguments are key=value, got {tok!r} (python -m evalkit report help)")
        key, val = tok.split("=", 1)
        key = key.lstrip("+")
        if key in lists:
            setattr(opts, key, [v for v in val.split(",") if v])
        elif key == "results_dir":
            opts.results_dir = Path(val)
        elif key == "metric":
            opts.metric = val or None
        elif key == "cameras":
            if val not in CAMERA_MODES:
                raise EvalkitError(f"unknown cameras '{val}'; choose one of: {', '.join(CAMERA_MODES)}")
            opts.cameras = val
        elif key == "map":
            for pair in filter(None, val.split(",")):
                if ":" not in pair:
                    raise EvalkitError(f"map= takes <backbone>:<Method> pairs, got {pair!r}")
                b, m = pair.split(":", 1)
                opts.mapping[b] = m
        elif key == "confidence":
            opts.confidence = float(val)
            if not 0 < opts.confidence < 1:
                raise EvalkitError(f"confidence must lie in (0, 1), got {val}")
        elif key == "tables":
            opts.tables = val if val in ("auto", "all", "none") else val.split(",")
        elif key == "format":
            fmts = tuple(f for f in val.split(",") if f)
            bad = [f for f in fmts if f not in ("md", "latex", "csv")]
            if bad:
                raise EvalkitError(f"unknown format '{bad[0]}'; choose from: md, latex, csv")
            opts.formats = fmts
        elif key == "out":
            opts.out = None if val in ("none", "null", "") else Path(val)
            if opts.out is None:
                opts.formats, opts.plots = (), False
        elif key == "plots":
            opts.plots = val.lower() in ("1", "true", "yes", "on")
        elif key == "paper":
            opts.paper_dir = Path(val)
        else:
            raise EvalkitError(f"unknown report option '{key}' (python -m evalkit report help)")
    if opts.out is None and not any(t.startswith("out=") for t in argv):
        opts.out = opts.results_dir / "report"
    return opts


# --------------------------------------------------------------------------- records -> samples


def _norm(text: str) -> str:
    return re.sub(r"[^a-z0-9]", "", str(text).lower())


def _strip_camera(benchmark_id: str) -> str:
    return "|".join(p for p in benchmark_id.split("|") if not p.startswith("cam="))


def _scale(metric: str) -> float:
    """Success-type metrics (TriFinger's ``scaled_success`` too) are fractions in records and
    percentages in tables."""
    return 100.0 if is_fraction_metric(metric) else 1.0


def arch_label(arch: str) -> str:
    """``vit_small_patch16_224`` -> ``ViT-S/16`` (the paper's spelling); other ids unchanged."""
    m = re.match(r"vit_(tiny|small|base|large|huge)_patch(\d+)", arch or "")
    if not m:
        return arch or "?"
    return f"ViT-{m.group(1)[0].upper()}/{m.group(2)}"


def _installed_seeds(protocol: str, suite: str) -> list[int] | None:
    """The protocol's seed list from the installed configs (for records that do not carry it)."""
    from importlib import resources

    from omegaconf import OmegaConf

    from evalkit.sweep import protocol_seeds

    conf = resources.files("evalkit.conf")
    try:
        pnode = OmegaConf.create(conf.joinpath(f"protocol/{protocol}.yaml").read_text())
    except (FileNotFoundError, OSError):
        return None
    try:
        snode = OmegaConf.create(conf.joinpath(f"suite/{suite}.yaml").read_text())
    except (FileNotFoundError, OSError):
        snode = None
    try:
        return protocol_seeds(pnode, snode)
    except EvalkitError:
        return None


def required_seeds(record: dict[str, Any]) -> int | None:
    """How many seeds the record's protocol asks for: the seed list the record carries
    (``protocol.seeds``), else its resolved config's, else (records older than both) the
    installed configs'. Editing a config never changes how a record that carries it is reported."""
    from omegaconf import OmegaConf

    from evalkit.sweep import protocol_seeds

    carried = (record.get("protocol") or {}).get("seeds")
    if isinstance(carried, list) and carried:
        return len(carried)
    cfg = record.get("config") or {}
    cell = record["cell"]
    try:
        if cfg.get("protocol", {}).get("seeds") is not None or (
                ((cfg.get("suite") or {}).get("protocols") or {}).get(cell["protocol"], {}) or {}).get("seeds"):
            return len(protocol_seeds(OmegaConf.create(cfg["protocol"]), OmegaConf.create(cfg.get("suite") or {})))
    except EvalkitError:
        pass
    seeds = _installed_seeds(cell["protocol"], cell["suite"])
    return len(seeds) if seeds else None


@dataclass
class Sample:
    """One record reduced to what tables need."""

    group: tuple[str, str, str]  # protocol, benchmark id without camera, policy signature
    suite: str
    task: str
    camera: str
    backbone: str  # display key: name, or name@sha when one name has several weights
    name: str
    sha: str
    arch: str
    seed: int
    highest: float
    final: float
    metric: str
    required: int | None
    benchmark_id: str
    created: str
    inputs: str = "pixels"  # "state": the state oracle, never in a table of vision backbones
    expert: str | None = None  # who made the demos, its success rate on the demo attempts, and why it is low
    expert_rate: float | None = None
    expert_note: str | None = None


def _highest_evaluation(record: dict[str, Any]) -> dict[str, Any]:
    """The metrics of a record's "highest" evaluation: the one with the best primary metric.

    Records name its index (``highest_evaluation``); for records written before they did (whose
    "highest" took each metric's maximum on its own), it is chosen here by the same rule
    (:func:`evalkit.records.best_evaluation`), so no table mixes metrics of two evaluations.
    """
    evals = record.get("evaluations") or []
    i = record.get("highest_evaluation")
    if i is None and evals:
        i = best_evaluation(evals, record["primary_metric"])
    return evals[i] if i is not None and 0 <= i < len(evals) else record["highest"]


def load_samples(opts: ReportOptions) -> tuple[list[Sample], list[str]]:
    """The records that pass the filters, as samples; and warnings (bad records, each named and
    skipped; duplicates; missing metric)."""
    found, bad = read_records(opts.results_dir)
    warnings: list[str] = list(bad)
    if not found:
        runs = Path(opts.results_dir) / "runs"
        if bad:
            shown = "; ".join(bad[:5]) + (f"; and {len(bad) - 5} more" if len(bad) > 5 else "")
            raise EvalkitError(f"no valid run record under {runs} ({len(bad)} skipped): {shown}")
        raise EvalkitError(f"no run records under {runs}")
    paths = {id(r): p for p, r in found}
    records = [r for _, r in found]
    keep = []
    for r in records:
        c = r["cell"]
        if opts.backbone and c["backbone"] not in opts.backbone:
            continue
        if opts.suite and c["suite"] not in opts.suite:
            continue
        if opts.task and c["task"] not in opts.task:
            continue
        if opts.protocol and c["protocol"] not in opts.protocol:
            continue
        if opts.benchmark and not any(b in r["benchmark_id"] for b in opts.benchmark):
            continue
        keep.append(r)
    if not keep:
        raise EvalkitError(f"no record under {opts.results_dir} passes the filters")
    shas: dict[str, set[str]] = defaultdict(set)
    for r in keep:
        shas[r["cell"]["backbone"]].add(r["backbone"]["weights_sha256"])
    latest: dict[tuple, Sample] = {}
    for r in keep:
        c = r["cell"]
        metric = opts.metric or r["primary_metric"]
        if metric not in r["highest"]:
            warnings.append(f"{c['suite']}/{c['task']} {c['backbone']} seed {c['seed']}: no metric '{metric}'")
            continue
        try:
            s = _sample(r, metric, shas)
        except (KeyError, TypeError, ValueError, IndexError, AttributeError) as e:  # past the schema check
            warnings.append(f"skipped record {paths[id(r)]}: {type(e).__name__}: {e}")
            continue
        k = (s.group, s.suite, s.task, s.camera, s.backbone, s.seed, s.metric)
        if k in latest:
            warnings.append(f"{s.suite}/{s.task} [{s.camera}] {s.backbone} seed {s.seed}: several records, "
                            "the latest is used")
            if s.created < latest[k].created:
                continue
        latest[k] = s
    return list(latest.values()), warnings


def _sample(r: dict[str, Any], metric: str, shas: dict[str, set[str]]) -> Sample:
    """One valid record (:func:`evalkit.records.check_record`) as a :class:`Sample` of ``metric``."""
    c = r["cell"]
    sha = r["backbone"]["weights_sha256"]
    key_bb = c["backbone"] if len(shas[c["backbone"]]) == 1 else f"{c['backbone']}@{sha[:8]}"
    policy = {k: v for k, v in (r.get("policy") or {}).items() if k != "input_dim"}
    s = Sample(
        group=(c["protocol"], _strip_camera(r["benchmark_id"]), stable_hash(policy, 8)),
        suite=c["suite"], task=c["task"], camera=c["camera"], backbone=key_bb, name=c["backbone"], sha=sha,
        arch=arch_label(r["backbone"].get("arch", "")), seed=int(c["seed"]),
        highest=float(_highest_evaluation(r)[metric]) * _scale(metric),
        final=float(r["final"][metric]) * _scale(metric),
        metric=metric, required=required_seeds(r), benchmark_id=r["benchmark_id"], created=r.get("created", ""),
        inputs=r["backbone"].get("inputs", "pixels"),
        expert=(r.get("demos") or {}).get("expert"), expert_rate=(r.get("demos") or {}).get("expert_success_rate"),
        expert_note=(r.get("demos") or {}).get("expert_note"),
    )
    return s


# --------------------------------------------------------------------------- statistics


@dataclass
class Cell:
    """Mean and CI of one table cell, with what it is made of."""

    ci: MeanCI
    required: int | None
    note: str = ""  # e.g. the camera chosen by cameras=best
    tasks: tuple[int, int] | None = None  # (tasks averaged, tasks of the suite) for suite means

    @property
    def marks(self) -> str:
        m = ""
        if self.required and self.ci.n < self.required:
            m += FEWER_SEEDS
        if self.tasks and self.tasks[0] < self.tasks[1]:
            m += FEWER_TASKS
        return m


def per_seed(samples: list[Sample], which: str, cameras: str) -> tuple[dict[int, float], str]:
    """Per-seed values of one (suite, task, backbone) over cameras; and the camera note.

    ``pool`` returns keys ``(camera, seed)`` flattened into distinct ints.
    """
    by_cam: dict[str, dict[int, float]] = defaultdict(dict)
    for s in samples:
        by_cam[s.camera][s.seed] = getattr(s, which)
    cams = sorted(by_cam)
    if len(cams) == 1 or cameras == "separate":
        return dict(by_cam[cams[0]]), ""
    if cameras == "pool":
        out = {}
        for i, c in enumerate(cams):
            for seed, v in by_cam[c].items():
                out[i * 1_000_000 + seed] = v
        return out, f"pooled {'+'.join(cams)}"
    if cameras == "best":
        best = max(cams, key=lambda c: np.mean(list(by_cam[c].values())))
        return dict(by_cam[best]), f"camera {best}"
    common = set.intersection(*(set(by_cam[c]) for c in cams))
    return {seed: float(np.mean([by_cam[c][seed] for c in cams])) for seed in sorted(common)}, \
        f"mean of {'+'.join(cams)}"


def cell_stats(samples: list[Sample], which: str, cameras: str, confidence: float) -> Cell:
    """The table cell of one (suite, task, backbone)."""
    vals, note = per_seed(samples, which, cameras)
    req = max((s.required or 0) for s in samples) or None
    if cameras == "pool" and req and note.startswith("pooled"):
        req *= len({s.camera for s in samples})
    return Cell(mean_ci(vals.values(), confidence), req, note)


def suite_tasks(suite: str) -> list[str] | None:
    """The suite's task list from its registered class (no simulator import), if known."""
    try:
        from evalkit.envs import get_suite_class

        return list(get_suite_class(suite).tasks)
    except Exception:  # an unknown or not importable suite: fall back to the tasks present
        return None


def mean_over_tasks(samples: list[Sample], which: str, cameras: str, confidence: float,
                    tasks: list[str] | None = None) -> Cell | None:
    """Per seed, the mean over tasks (each combined over cameras); CI over seeds with every task."""
    by_task: dict[str, list[Sample]] = defaultdict(list)
    for s in samples:
        by_task[s.task].append(s)
    if not by_task:
        return None
    per_task = {t: per_seed(ss, which, cameras)[0] for t, ss in by_task.items()}
    common = set.intersection(*(set(v) for v in per_task.values()))
    if not common:
        return None
    vals = [float(np.mean([per_task[t][seed] for t in per_task])) for seed in sorted(common)]
    total = len(tasks) if tasks else len(per_task)
    req = max((s.required or 0) for s in samples) or None
    return Cell(mean_ci(vals, confidence), req, tasks=(len(per_task), total))


# --------------------------------------------------------------------------- tables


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
        for which in ("highest", "final"):
            name = f"tasks_{group[0]}_g{gi}_{which}"
            header = ["suite", "task"] + backbones
            rows, long, bars = [], [], []
            for suite, task, cam in rows_keys:
                label = task + (f" [{cam}]" if cam else "")
                row = [suite, label]
                for b in backbones:
                    cs = [s for s in ss if (s.suite, s.task) == (suite, task) and s.backbone == b
                          and (not cam or s.camera == cam)]
                    cell = cell_stats(cs, which, opts.cameras, opts.confidence) if cs else None
                    row.append(fmt(cell))
                    if cell:
                        long.append(_long(name, f"{suite}/{label}", b, "ours", cell))
                        bars.append({"row": label, "series": f"{b} (ours)", "mean": cell.ci.mean,
                                     "err": cell.ci.half_width, "kind": "ours"})
                rows.append(row)
            title = (f"{which.capitalize()} {metric} per task ({'the best evaluation' if which == 'highest' else 'last evaluation'}), "
                     f"protocol {group[0]}")
            if any(s.inputs == "state" for s in ss):
                title += ": state oracle (the simulator's observation, no vision: a check of BC, not a backbone)"
            ylabel, bounded = metric_axis(metric)
            out.append(Table(name, title, header, rows, long, _group_notes(group, ss, opts), bars, ylabel, bounded))
    return out


# --------------------------------------------------------------------------- the paper's layouts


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
           "over seeds (paper text)", "none": "published without ±"}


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


def metric_axis(metric: str) -> tuple[str, bool]:
    """The y label of a plot of ``metric`` as tables show it, and whether its axis is 0-100."""
    if is_fraction_metric(metric):
        return f"{metric} (%)", True
    if metric == "score":  # DMC: return / 10, CortexBench's normalised score
        return "normalised score (0-100)", True
    return metric, False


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


def _task_rows_table(label: str, prs: list[PaperRow], ss: list[Sample], opts: ReportOptions) -> Table:
    """Rows: the paper's tasks; columns: the paper's methods, then ours and Δ (tab:franka)."""
    methods = list(dict.fromkeys(p.method for p in prs))
    tasks = list(dict.fromkeys(p.task for p in prs))
    pv = {(p.task, p.method): p for p in prs}
    cols = _our_columns(ss, methods, opts)
    header = ["Tasks"] + methods
    for b, m in cols:
        header += [f"{b} (ours)"] + ([f"Δ vs {m}"] if m else [])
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
    header = ["Tasks"] + methods
    for b, m in cols:
        header += [f"{b} (ours)"] + ([f"Δ vs {m}"] if m else [])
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


# --------------------------------------------------------------------------- rendering


def to_markdown(t: Table) -> str:
    """The table as GitHub Markdown, title above and notes below."""
    lines = [f"### {t.title}", "", "| " + " | ".join(t.header) + " |", "|" + "---|" * len(t.header)]
    lines += ["| " + " | ".join(r) + " |" for r in t.rows]
    lines += [""] + [f"- {n}" for n in t.notes]
    return "\n".join(lines) + "\n"


def _tex_escape(s: str) -> str:
    s = s.replace("\\", "\\textbackslash{}")
    for a, b in (("_", "\\_"), ("%", "\\%"), ("&", "\\&"), ("#", "\\#"), ("±", "$\\pm$"), ("Δ", "$\\Delta$"),
                 ("−", "-"), ("†", "$^\\dagger$"), ("‡", "$^\\ddagger$"), ("—", "--"), ("`", "")):
        s = s.replace(a, b)
    return s


def to_latex(t: Table) -> str:
    """The table as a LaTeX ``tabular`` (booktabs), notes as a footnote block."""
    cols = "l" * 1 + "c" * (len(t.header) - 1)
    out = ["% " + t.title, "\\begin{tabular}{" + cols + "}", "\\toprule",
           " & ".join(_tex_escape(h) for h in t.header) + " \\\\", "\\midrule"]
    out += [" & ".join(_tex_escape(c) for c in r) + " \\\\" for r in t.rows]
    out += ["\\bottomrule", "\\end{tabular}"]
    out += ["% " + n for n in t.notes]
    return "\n".join(out) + "\n"


def to_csv(rows: list[list[str]] | list[dict[str, Any]], header: list[str] | None = None) -> str:
    """CSV text of a displayed table (``header`` + rows) or of long-form dicts."""
    import io

    buf = io.StringIO()
    if rows and isinstance(rows[0], dict):
        w = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
        w.writeheader()
        w.writerows(rows)  # type: ignore[arg-type]
    else:
        w2 = csv.writer(buf, lineterminator="\n")
        if header:
            w2.writerow(header)
        w2.writerows(rows)
    return buf.getvalue()


def bar_plot(t: Table, path: Path) -> Path | None:
    """Grouped bars, one group per row (task or suite): the paper's methods with their published ±
    (hatched, light), then ours with their confidence intervals; each bar labelled with its value.

    Success rates (%) and DMC's normalised score are drawn on a 0-100 axis, whatever the values
    (a 0.0 bar is a 0.0 bar, not the middle of a -0.04..0.04 axis); other metrics on their own scale.
    """
    if not t.bars:
        return None
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        log.warning("bar plots need matplotlib: pip install 'evalkit[report]'")
        return None
    import io
    import textwrap

    rows = list(dict.fromkeys(b["row"] for b in t.bars))
    paper_series = list(dict.fromkeys(b["series"] for b in t.bars if b["kind"] == "paper"))
    our_series = list(dict.fromkeys(b["series"] for b in t.bars if b["kind"] != "paper"))
    colour = {s: plt.get_cmap("tab20")((2 * i + 1) % 20) for i, s in enumerate(paper_series)}
    colour.update({s: plt.get_cmap("Set1")(i % 9) for i, s in enumerate(our_series)})
    order = {s: i for i, s in enumerate(paper_series + our_series)}
    by_row = {r: sorted((b for b in t.bars if b["row"] == r), key=lambda b: order[b["series"]]) for r in rows}
    most = max(len(v) for v in by_row.values())
    width = 0.84 / most
    n_bars = sum(len(v) for v in by_row.values())
    fig, ax = plt.subplots(figsize=(min(18.0, max(7.0, 3.0 + 0.3 * n_bars + 0.4 * len(rows))), 5.0))

    def err(b: dict[str, Any]) -> float:
        e = b["err"]
        return 0.0 if e is None or (isinstance(e, float) and math.isnan(e)) else float(e)

    labelled: set[str] = set()
    for j, r in enumerate(rows):
        bs = by_row[r]
        for k, b in enumerate(bs):
            x = j + (k - (len(bs) - 1) / 2) * width
            paper = b["kind"] == "paper"
            ax.bar(x, b["mean"], width * 0.92, yerr=err(b) or None, capsize=2, color=colour[b["series"]],
                   edgecolor="0.45" if paper else "black", linewidth=0.5 if paper else 0.9,
                   hatch="///" if paper else None, error_kw={"elinewidth": 0.8, "ecolor": "0.2"},
                   label=None if b["series"] in labelled else b["series"])
            labelled.add(b["series"])
            ax.text(x, max(b["mean"], 0.0) + err(b) + (1.0 if t.bounded else 0.0), f"{b['mean']:.1f}",
                    ha="center", va="bottom", rotation=90, fontsize=6,
                    fontweight="normal" if paper else "bold")
    ax.set_xticks(range(len(rows)))
    ax.set_xticklabels(rows, rotation=20 if len(rows) > 4 else 0, ha="right" if len(rows) > 4 else "center",
                       fontsize=8)
    ax.set_xlim(-0.6, len(rows) - 0.4)
    if t.bounded:
        ax.set_ylim(0, max(112.0, max(b["mean"] + err(b) for b in t.bars) + 12.0))
        ax.set_yticks(range(0, 101, 20))
        ax.axhline(100, color="0.8", linewidth=0.6, zorder=0)
    else:
        lo = min(0.0, min(b["mean"] - err(b) for b in t.bars))
        hi = max(b["mean"] + err(b) for b in t.bars)
        ax.set_ylim(lo, hi + 0.15 * (hi - lo or 1.0))
    whiskers = "our CI over seeds" + (", the paper's published ±" if paper_series else "")
    ax.set_ylabel("\n".join(textwrap.wrap(t.ylabel or "value", 60)) + f"\n(bars: mean; whiskers: {whiskers})",
                  fontsize=8)
    ax.set_title("\n".join(textwrap.wrap(t.title, 110)), fontsize=8)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    ax.grid(axis="y", color="0.92", linewidth=0.6)
    ax.set_axisbelow(True)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())


def build_report(opts: ReportOptions) -> tuple[list[Table], list[str]]:
    """Every table of the report, and warnings."""
    samples, warnings = load_samples(opts)
    tables = per_task_tables(samples, opts)
    paper_dir = opts.paper_dir or (opts.results_dir / "paper" if (opts.results_dir / "paper").is_dir() else PAPER_DIR)
    if opts.tables != "none":
        paper = load_paper(paper_dir) if paper_dir.is_dir() else []
        if paper:
            tables += paper_tables(samples, paper, opts)
        else:
            warnings.append(f"no published numbers at {paper_dir} (paper=<dir>)")
    return tables, warnings


def write_report(tables: list[Table], opts: ReportOptions) -> list[Path]:
    """Write each table's files under ``opts.out``; returns the files."""
    if opts.out is None:
        return []
    files = []
    for t in tables:
        base = Path(opts.out) / t.name
        if "md" in opts.formats:
            files.append(atomic_write_bytes(base.with_suffix(".md"), to_markdown(t).encode()))
        if "latex" in opts.formats:
            files.append(atomic_write_bytes(base.with_suffix(".tex"), to_latex(t).encode()))
        if "csv" in opts.formats:
            files.append(atomic_write_bytes(base.with_suffix(".csv"), to_csv(t.rows, t.header).encode()))
            if t.long:
                files.append(atomic_write_bytes(Path(f"{base}.long.csv"), to_csv(t.long).encode()))
        if opts.plots:
            p = bar_plot(t, base.with_suffix(".png"))
            if p:
                files.append(p)
    return files


def main(argv: list[str]) -> int:
    """``python -m evalkit report [key=value ...]``: print Markdown, write the files."""
    if argv and argv[0] in ("help", "-h", "--help"):
        print(REPORT_HELP)
        return 0
    opts = parse_args(argv)
    tables, warnings = build_report(opts)
    for t in tables:
        print(to_markdown(t))
    for w in warnings:
        print(f"warning: {w}")
    files = write_report(tables, opts)
    if files:
        print(f"wrote {len(files)} file(s) under {opts.out}")
    return 0
