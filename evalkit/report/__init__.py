"""``python -m evalkit report``: tables and plots from run records, beside the paper's numbers.

Modules: :mod:`~evalkit.report.options` (arguments, published numbers' folder),
:mod:`~evalkit.report.samples` (records to per-seed cells), :mod:`~evalkit.report.tables` (our
tables), :mod:`~evalkit.report.paper` (the paper's layouts), :mod:`~evalkit.report.probes` (the
probe table from ``evalkit probe``'s records), :mod:`~evalkit.report.propagation` (the paper's
label-propagation table from ``evalkit propagate``'s records), :mod:`~evalkit.report.output`
(writers and the command).

Everything is computed from the records under ``<results_dir>/runs``, ``<results_dir>/probes`` and
``<results_dir>/propagation`` (never from logs).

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

from evalkit.report.options import (  # noqa: F401
    CAMERA_MODES, FEWER_SEEDS, FEWER_TASKS, PAPER_DIR, PAPER_ORDER, REPORT_HELP, ReportOptions, parse_args)
from evalkit.report.samples import (  # noqa: F401
    Cell, Sample, arch_label, cell_stats, load_samples, mean_over_tasks, per_seed, required_seeds, suite_tasks)
from evalkit.report.tables import (  # noqa: F401
    EXPERT_BAR, Table, expert_notes, fmt, fmt_diff, fmt_paper, metric_axis, per_task_tables)
from evalkit.report.paper import (  # noqa: F401
    PM_NOTE, PaperRow, load_paper, method_of, paper_archs, paper_axis, paper_tables, with_paper_bars)
from evalkit.report.output import (  # noqa: F401
    bar_plot, build_report, main, to_csv, to_latex, to_markdown, write_report)
