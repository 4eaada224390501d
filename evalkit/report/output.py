"""Writers (Markdown, LaTeX, CSV, PNG), the report as a whole, and the command."""

from __future__ import annotations

import csv
import logging
import math
from pathlib import Path
from typing import Any

from evalkit.errors import EvalkitError
from evalkit.fileio import atomic_write_bytes
from evalkit.report.probes import probe_tables
from evalkit.report.propagation import propagation_tables
from evalkit.report.options import PAPER_DIR, REPORT_HELP, ReportOptions, parse_args
from evalkit.report.samples import load_samples
from evalkit.report.tables import Table, per_task_tables
from evalkit.report.paper import load_paper, paper_tables

log = logging.getLogger(__name__)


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

    by_row, colour, has_paper = _bar_groups(t, plt)
    n_bars = sum(len(v) for v in by_row.values())
    fig, ax = plt.subplots(figsize=(min(18.0, max(7.0, 3.0 + 0.3 * n_bars + 0.4 * len(by_row))), 5.0))
    _draw_bars(ax, t, by_row, colour)
    _style_bar_axes(ax, t, list(by_row), has_paper)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())


def _bar_groups(t: Table, plt: Any) -> tuple[dict[str, list[dict[str, Any]]], dict[str, Any], bool]:
    """The bars of each row (rows in their first appearance's order; in a row, the paper's series first,
    then ours, each in its first appearance's order), each series' colour (the paper's from ``tab20``,
    ours from ``Set1``), and whether any bar is the paper's."""
    rows = list(dict.fromkeys(b["row"] for b in t.bars))
    paper_series = list(dict.fromkeys(b["series"] for b in t.bars if b["kind"] == "paper"))
    our_series = list(dict.fromkeys(b["series"] for b in t.bars if b["kind"] != "paper"))
    colour = {s: plt.get_cmap("tab20")((2 * i + 1) % 20) for i, s in enumerate(paper_series)}
    colour.update({s: plt.get_cmap("Set1")(i % 9) for i, s in enumerate(our_series)})
    order = {s: i for i, s in enumerate(paper_series + our_series)}
    by_row = {r: sorted((b for b in t.bars if b["row"] == r), key=lambda b: order[b["series"]]) for r in rows}
    return by_row, colour, bool(paper_series)


def _bar_err(b: dict[str, Any]) -> float:
    """A bar's whisker (0 for none or NaN)."""
    e = b["err"]
    return 0.0 if e is None or (isinstance(e, float) and math.isnan(e)) else float(e)


def _draw_bars(ax: Any, t: Table, by_row: dict[str, list[dict[str, Any]]], colour: dict[str, Any]) -> None:
    """Each row's bars side by side around its x position, each with its whisker and its value above;
    a series is labelled (for the legend) at its first bar."""
    width = 0.84 / max(len(v) for v in by_row.values())
    labelled: set[str] = set()
    for j, bs in enumerate(by_row.values()):
        for k, b in enumerate(bs):
            x = j + (k - (len(bs) - 1) / 2) * width
            paper = b["kind"] == "paper"
            ax.bar(x, b["mean"], width * 0.92, yerr=_bar_err(b) or None, capsize=2, color=colour[b["series"]],
                   edgecolor="0.45" if paper else "black", linewidth=0.5 if paper else 0.9,
                   hatch="///" if paper else None, error_kw={"elinewidth": 0.8, "ecolor": "0.2"},
                   label=None if b["series"] in labelled else b["series"])
            labelled.add(b["series"])
            ax.text(x, max(b["mean"], 0.0) + _bar_err(b) + (1.0 if t.bounded else 0.0), f"{b['mean']:.1f}",
                    ha="center", va="bottom", rotation=90, fontsize=6,
                    fontweight="normal" if paper else "bold")


def _style_bar_axes(ax: Any, t: Table, rows: list[str], has_paper: bool) -> None:
    """Row names on the x axis; the y axis 0-100 for a bounded metric, else fitted to the bars and
    whiskers; the axis label, title, legend (right of the plot) and grid."""
    import textwrap

    ax.set_xticks(range(len(rows)))
    ax.set_xticklabels(rows, rotation=20 if len(rows) > 4 else 0, ha="right" if len(rows) > 4 else "center",
                       fontsize=8)
    ax.set_xlim(-0.6, len(rows) - 0.4)
    if t.bounded:
        ax.set_ylim(0, max(112.0, max(b["mean"] + _bar_err(b) for b in t.bars) + 12.0))
        ax.set_yticks(range(0, 101, 20))
        ax.axhline(100, color="0.8", linewidth=0.6, zorder=0)
    else:
        lo = min(0.0, min(b["mean"] - _bar_err(b) for b in t.bars))
        hi = max(b["mean"] + _bar_err(b) for b in t.bars)
        ax.set_ylim(lo, hi + 0.15 * (hi - lo or 1.0))
    whiskers = "our CI over seeds" + (", the paper's published ±" if has_paper else "")
    ax.set_ylabel("\n".join(textwrap.wrap(t.ylabel or "value", 60)) + f"\n(bars: mean; whiskers: {whiskers})",
                  fontsize=8)
    ax.set_title("\n".join(textwrap.wrap(t.title, 110)), fontsize=8)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    ax.grid(axis="y", color="0.92", linewidth=0.6)
    ax.set_axisbelow(True)


def build_report(opts: ReportOptions) -> tuple[list[Table], list[str]]:
    """Every table of the report, and warnings (a results folder with probe or propagation records only
    reports those)."""
    probes, probe_warnings = probe_tables(opts)  # evalkit probe's records, beside the BC tables
    paper_dir = opts.paper_dir or (opts.results_dir / "paper" if (opts.results_dir / "paper").is_dir() else PAPER_DIR)
    paper = load_paper(paper_dir) if paper_dir.is_dir() else []
    props, prop_warnings = propagation_tables(opts, paper)  # evalkit propagate's records, the paper's table
    probes, probe_warnings = probes + props, probe_warnings + prop_warnings
    try:
        samples, warnings = load_samples(opts)
    except EvalkitError as exc:
        if not probes:
            raise
        return probes, [str(exc), *probe_warnings]
    tables = per_task_tables(samples, opts)
    if opts.tables != "none":
        if paper:
            tables += paper_tables(samples, paper, opts)
        else:
            warnings.append(f"no published numbers at {paper_dir} (paper=<dir>)")
    return tables + probes, warnings + probe_warnings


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
