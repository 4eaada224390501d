"""Report options: the ``key=value`` arguments of ``evalkit report`` and where the paper's numbers are."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from importlib.resources.abc import Traversable


from evalkit.errors import EvalkitError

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
    here = Path(__file__).resolve().parent.parent / "published"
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
