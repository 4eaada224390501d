"""Report options: the ``key=value`` arguments of ``evalkit report`` and where the paper's numbers are."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, List, Optional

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

Values are read as for run (Hydra's grammar): a,b or [a,b] is a list; quote a value that holds
'=' or a space (benchmark='cam=top').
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


@dataclass
class ReportArgs:
    """The ``key=value`` arguments of ``evalkit report`` as typed on the command line (see
    :data:`REPORT_HELP`), read with ``run``'s grammar (:func:`evalkit.arguments.parse_key_values`)."""

    results_dir: str = "./results"
    backbone: Optional[List[str]] = None
    suite: Optional[List[str]] = None
    task: Optional[List[str]] = None
    protocol: Optional[List[str]] = None
    benchmark: Optional[List[str]] = None
    metric: Optional[str] = None
    cameras: str = "mean"
    map: List[str] = field(default_factory=list)
    confidence: float = 0.95
    tables: List[str] = field(default_factory=lambda: ["auto"])
    format: List[str] = field(default_factory=lambda: ["md", "latex", "csv"])
    out: Optional[str] = None
    plots: bool = True
    paper: Optional[str] = None


def parse_args(argv: list[str]) -> ReportOptions:
    """``key=value`` arguments -> :class:`ReportOptions`.

    Raises:
        EvalkitError: for an unknown key or a bad value (one line).
    """
    from evalkit.arguments import parse_key_values

    a = parse_key_values(argv, ReportArgs, "report")
    if a.cameras not in CAMERA_MODES:
        raise EvalkitError(f"unknown cameras '{a.cameras}'; choose one of: {', '.join(CAMERA_MODES)}")
    mapping = {}
    for pair in a.map:
        if ":" not in str(pair):
            raise EvalkitError(f"map= takes <backbone>:<Method> pairs, got {pair!r}")
        b, m = str(pair).split(":", 1)
        mapping[b] = m
    if not 0 < a.confidence < 1:
        raise EvalkitError(f"confidence must lie in (0, 1), got {a.confidence}")
    bad = [f for f in a.format if f not in ("md", "latex", "csv")]
    if bad:
        raise EvalkitError(f"unknown format '{bad[0]}'; choose from: md, latex, csv")
    tables: list[str] | str = a.tables[0] if len(a.tables) == 1 and a.tables[0] in ("auto", "all", "none") \
        else [str(t) for t in a.tables]
    given_out = any(tok.lstrip("+").startswith("out=") for tok in argv)
    no_out = given_out and a.out in (None, "none", "")
    opts = ReportOptions(
        results_dir=Path(a.results_dir), backbone=_names(a.backbone), suite=_names(a.suite), task=_names(a.task),
        protocol=_names(a.protocol), benchmark=_names(a.benchmark), metric=a.metric or None, cameras=a.cameras,
        mapping=mapping, confidence=float(a.confidence), tables=tables,
        formats=() if no_out else tuple(str(f) for f in a.format), out=None if no_out else Path(a.out) if a.out else None,
        plots=False if no_out else bool(a.plots), paper_dir=Path(a.paper) if a.paper else None)
    if opts.out is None and not no_out:
        opts.out = opts.results_dir / "report"
    return opts


def _names(values: list | None) -> list[str] | None:
    """A filter's names as strings (``seed``-like numbers typed bare stay names); ``None``: no filter."""
    return None if values is None else [str(v) for v in values if str(v)]
