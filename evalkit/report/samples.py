"""Records to samples, and samples to per-seed cells with confidence intervals."""

from __future__ import annotations

import logging
import re
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from evalkit.errors import EvalkitError
from evalkit.fileio import stable_hash
from evalkit.records import best_evaluation, is_fraction_metric, read_records
from evalkit.stats import MeanCI, mean_ci
from evalkit.report.options import FEWER_SEEDS, FEWER_TASKS, ReportOptions

log = logging.getLogger(__name__)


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


def per_seed(samples: list[Sample], summary: str, cameras: str) -> tuple[dict[int, float], str]:
    """Per-seed values of one (suite, task, backbone) over cameras; and the camera note.

    ``summary`` is the record's summary a value comes from: ``"highest"`` or ``"final"``.

    ``pool`` returns keys ``(camera, seed)`` flattened into distinct ints.
    """
    by_cam: dict[str, dict[int, float]] = defaultdict(dict)
    for s in samples:
        by_cam[s.camera][s.seed] = getattr(s, summary)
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


def cell_stats(samples: list[Sample], summary: str, cameras: str, confidence: float) -> Cell:
    """The table cell of one (suite, task, backbone) from the records' ``summary`` (highest or final)."""
    vals, note = per_seed(samples, summary, cameras)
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


def mean_over_tasks(samples: list[Sample], summary: str, cameras: str, confidence: float,
                    tasks: list[str] | None = None) -> Cell | None:
    """Per seed, the mean over tasks (each combined over cameras); CI over seeds with every task."""
    by_task: dict[str, list[Sample]] = defaultdict(list)
    for s in samples:
        by_task[s.task].append(s)
    if not by_task:
        return None
    per_task = {t: per_seed(ss, summary, cameras)[0] for t, ss in by_task.items()}
    common = set.intersection(*(set(v) for v in per_task.values()))
    if not common:
        return None
    vals = [float(np.mean([per_task[t][seed] for t in per_task])) for seed in sorted(common)]
    total = len(tasks) if tasks else len(per_task)
    req = max((s.required or 0) for s in samples) or None
    return Cell(mean_ci(vals, confidence), req, tasks=(len(per_task), total))


# --------------------------------------------------------------------------- tables
