"""``evalkit report`` against bad input and what its plots and notes show.

- A bad record (truncated JSON, a success rate outside [0, 1], a string where a number goes,
  NaN, no schema) is named and skipped with a warning; the rest is reported.
- The paper plots draw every published method with its ± beside ours, on a 0-100 axis.
- Notes never print an empty architecture label; TriFinger's ``scaled_success`` is a %.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from evalkit.errors import EvalkitError
from evalkit.records import check_record, read_records, record_path, write_record
from evalkit.report import ReportOptions, bar_plot, build_report, load_paper, main, PAPER_DIR

MW_TASKS = ("assembly", "bin-picking", "button-press-topdown", "drawer-open", "hammer")


def put(results: Path, suite: str, task: str, backbone: str, seed: int, highest: float, final: float | None = None,
        arch: str = "vit_small_patch16_224", protocol: str = "quick", metric: str = "success") -> Path:
    """One record in the real format (as tests/test_report.py writes them)."""
    final = highest if final is None else final
    cell = {"suite": suite, "task": task, "camera": "cam0", "backbone": backbone, "protocol": protocol, "seed": seed}
    rec = {
        "cell": cell, "benchmark_id": f"{suite}-sim1|cam=cam0|render=256x256|protocol={protocol}",
        "primary_metric": metric, "highest": {metric: highest}, "final": {metric: final},
        "evaluations": [{metric: final, "epochs": 1}, {metric: highest, "epochs": 2}], "highest_evaluation": 1,
        "backbone": {"name": backbone, "arch": arch, "weights_sha256": "0" * 64, "inputs": "pixels"},
        "policy": {"name": "mlp"},
        "config": {"protocol": {"name": protocol, "seeds": [0, 1, 2]}, "suite": {"name": suite, "protocols": {}}},
    }
    return write_record(record_path(results, cell), rec)


def edit(path: Path, change) -> Path:
    rec = json.loads(path.read_text())
    change(rec)
    path.write_text(json.dumps(rec))
    return path


def test_bad_records_are_named_and_skipped_and_the_rest_is_reported(tmp_path, capsys):
    for seed in range(3):
        put(tmp_path, "metaworld", "hammer", "tobo_vit_s16", seed, 0.5 + 0.1 * seed)
    bad = {}
    p = put(tmp_path, "metaworld", "hammer", "tobo_vit_s16", 3, 0.9)
    p.write_text(p.read_text()[:57])  # truncated mid-write
    bad["truncated"] = (p, "not readable JSON")
    p = put(tmp_path, "metaworld", "hammer", "tobo_vit_s16", 4, 0.9)
    bad["7.5"] = (edit(p, lambda r: r["highest"].update(success=7.5)), "'highest.success' is 7.5, outside [0, 1]")
    p = put(tmp_path, "metaworld", "hammer", "tobo_vit_s16", 5, 0.9)
    bad["string"] = (edit(p, lambda r: r["final"].update(success="high")), "'final.success' is 'high', not a number")
    p = put(tmp_path, "metaworld", "hammer", "tobo_vit_s16", 6, 0.9)
    bad["seed"] = (edit(p, lambda r: r["cell"].update(seed="abc")), "'cell.seed' is 'abc', not an integer")
    p = put(tmp_path, "metaworld", "hammer", "tobo_vit_s16", 7, 0.9)
    p.write_text(p.read_text().replace('"success": 0.9', '"success": NaN', 1))  # what json.dump wrote for nan
    bad["nan"] = (p, "not finite")
    p = put(tmp_path, "metaworld", "hammer", "tobo_vit_s16", 8, 0.9)
    bad["schema"] = (edit(p, lambda r: r.pop("schema")), "no 'schema'")
    p = put(tmp_path, "metaworld", "hammer", "tobo_vit_s16", 9, 0.9)
    bad["cell"] = (edit(p, lambda r: r.update(cell="hammer")), "'cell' is 'hammer', not an object")
    p = put(tmp_path, "metaworld", "hammer", "tobo_vit_s16", 10, 0.9)
    bad["evaluation"] = (edit(p, lambda r: r["evaluations"][1].update(success=4.0)),
                         "'evaluations[1].success' is 4.0, outside [0, 1]")

    tables, warnings = build_report(ReportOptions(results_dir=tmp_path, out=None, tables="none"))
    (t,) = [t for t in tables if t.name.endswith("highest")]
    assert t.rows == [["metaworld", "hammer", "60.0 ± 24.8 (n=3)"]], t.rows  # the three good seeds only
    for what, (path, reason) in bad.items():
        hits = [w for w in warnings if str(path) in w]
        assert len(hits) == 1 and reason in hits[0], (what, hits, warnings)
    assert main([f"results_dir={tmp_path}", "out=none", "tables=none"]) == 0
    out = capsys.readouterr().out
    assert all(f"warning: skipped record {path}" in out for path, _ in bad.values()), out
    assert "n=3" in out and "750" not in out and "400" not in out


def test_no_valid_record_is_one_error_naming_them(tmp_path):
    p = put(tmp_path, "metaworld", "hammer", "tobo_vit_s16", 0, 0.5)
    p.write_text("{")
    with pytest.raises(EvalkitError, match=r"no valid run record .*1 skipped.*" + p.name):
        build_report(ReportOptions(results_dir=tmp_path, out=None, tables="none"))


def test_check_record_accepts_real_records_and_names_what_is_wrong(tmp_path):
    p = put(tmp_path, "trifinger", "reach_cube", "tobo_vit_s16", 0, 0.5, metric="scaled_success")
    rec = json.loads(p.read_text())
    assert check_record(rec) == []
    assert check_record({**rec, "schema": 2}) == ["'schema' is 2; this evalkit reads schema 1"]
    assert check_record([1]) == ["the record is list, not an object"]
    assert check_record({k: v for k, v in rec.items() if k != "highest"}) == ["missing 'highest'"]
    assert check_record({**rec, "highest": {"scaled_success": 1.5}}) == \
        ["'highest.scaled_success' is 1.5, outside [0, 1] (a success rate)"]
    assert check_record({**rec, "highest": {"scaled_success": True}}) == \
        ["'highest.scaled_success' is True, not a number"]
    assert check_record({**rec, "highest": {"distance_cm": 3.0}}) == \
        ["'highest' has no 'scaled_success' (the primary metric)"]
    assert check_record({**rec, "final": {"scaled_success": math.inf}}) == \
        ["'final.scaled_success' is inf, not finite"]
    assert check_record({**rec, "highest_evaluation": 5}) == \
        ["'highest_evaluation' is 5, not an index of the 2 evaluations"]
    assert check_record({**rec, "backbone": {**rec["backbone"], "weights_sha256": 0}}) == \
        ["'backbone.weights_sha256' is 0, not a string"]
    assert check_record({**rec, "demos": {"expert_success_rate": 2}}) == \
        ["'demos.expert_success_rate' is 2, not a number in [0, 1]"]
    # metrics that are not success rates are finite numbers, not bounded by 1 (DMC's score, returns, cm)
    dmc = {**rec, "primary_metric": "score", "highest": {"score": 73.5, "return": 735.0},
           "final": {"score": 70.0, "return": 700.0}, "evaluations": [{"score": 73.5, "return": 735.0}],
           "highest_evaluation": 0}
    assert check_record(dmc) == []
    good, bad = read_records(tmp_path)
    assert [g[0] for g in good] == [p] and bad == []


def test_trifinger_scaled_success_is_a_percentage_in_tables(tmp_path):
    for seed in range(3):
        put(tmp_path, "trifinger", "reach_cube", "tobo_vit_s16", seed, 0.5, metric="scaled_success")
    tables, _ = build_report(ReportOptions(results_dir=tmp_path, out=None, tables="none"))
    (t,) = [t for t in tables if t.name.endswith("highest")]
    assert t.rows[0][2] == "50.0 ± 0.0 (n=3)", t.rows


def test_paper_notes_name_every_architecture(tmp_path):
    # tab:comp_robot_models has a method (Theia) whose architecture the paper does not state
    for seed in range(3):
        put(tmp_path, "metaworld", "hammer", "vc1_vit_l16", seed, 0.5, arch="vit_large_patch16_224")
    tables, _ = build_report(ReportOptions(results_dir=tmp_path, out=None, tables=["tab:comp_robot_models"]))
    notes = [n for t in tables if t.name.startswith("paper_comp_robot_models") for n in t.notes
             if n.startswith("The paper's numbers are for")]
    assert notes, [t.notes for t in tables]
    for n in notes:
        assert "for ," not in n and ", ," not in n, n
        assert n.startswith("The paper's numbers are for ResNet-50, ViT-B/16, ViT-S/16, an architecture not "
                            "stated for Theia; ours with another architecture: vc1_vit_l16 (ViT-L/16)"), n


def _plot_axes(t, path, monkeypatch):
    """Draw ``t``'s plot and return its matplotlib axes (kept from being closed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kept = []
    monkeypatch.setattr(plt, "close", lambda fig=None: kept.append(fig))
    assert bar_plot(t, path) == path and path.stat().st_size > 10_000
    (fig,) = kept
    return fig.axes[0]


def test_cortexbench_plot_draws_the_papers_methods_beside_ours_on_a_0_100_axis(tmp_path, monkeypatch):
    pytest.importorskip("matplotlib")
    for seed in range(3):  # a random backbone at 0.0, the case whose plot spanned -0.04..0.04
        for task in MW_TASKS:
            put(tmp_path, "metaworld", task, "random_vit_s16", seed, 0.0)
        for task in ("cheetah-run", "walker-stand"):
            put(tmp_path, "dmc", task, "random_vit_s16", seed, 20.0 + seed, metric="score")
    tables, _ = build_report(ReportOptions(results_dir=tmp_path, out=None, tables=["tab:cortexbench"]))
    (t,) = [t for t in tables if t.name.startswith("paper_cortexbench")]
    published = [p for p in load_paper(PAPER_DIR) if p.table == "tab:cortexbench"]
    methods = list(dict.fromkeys(p.method for p in published))
    assert len(methods) == 8
    for row, suite in (("MetaWorld", "metaworld"), ("DMC", "dmc")):  # one group per suite that we ran
        bars = [b for b in t.bars if b["row"] == row]
        paper = {b["series"]: (b["mean"], b["err"]) for b in bars if b["kind"] == "paper"}
        assert paper == {f"{p.method} (paper)": (p.value, p.pm) for p in published if p.suite == suite}
        assert [b["series"] for b in bars if b["kind"] == "ours"] == ["random_vit_s16 (ours)"]
    assert {b["row"] for b in t.bars} == {"MetaWorld", "DMC"}
    assert t.bounded and "normalized score: DMC" in t.ylabel and "highest success (%)" in t.ylabel
    ax = _plot_axes(t, tmp_path / "cortexbench.png", monkeypatch)
    lo, hi = ax.get_ylim()
    assert lo == 0 and 100 <= hi <= 115 and list(ax.get_yticks())[-1] == 100
    assert len(ax.patches) == 2 * 8 + 2  # every published method in both groups, and ours
    assert [x.get_text() for x in ax.get_xticklabels()] == ["MetaWorld", "DMC"]
    assert "ToBo (paper)" in [x.get_text() for x in ax.get_legend().get_texts()]


def test_task_plots_are_on_a_0_100_axis_with_the_papers_methods(tmp_path, monkeypatch):
    pytest.importorskip("matplotlib")
    kitchen = ("knob1_on", "light_on", "sdoor_open", "ldoor_open", "micro_open")
    for seed in range(4):
        for task in kitchen:
            put(tmp_path, "franka_kitchen", task, "tobo_vit_s16", seed, 0.0, protocol="paper")
    tables, _ = build_report(ReportOptions(results_dir=tmp_path, out=None, tables=["tab:franka", "tab:scale_franka"]))
    (franka,) = [t for t in tables if t.name.startswith("paper_franka")]
    ax = _plot_axes(franka, tmp_path / "franka.png", monkeypatch)
    assert ax.get_ylim()[0] == 0 and ax.get_ylim()[1] >= 100
    assert len(ax.patches) == 5 * (8 + 1)  # 5 tasks x (8 published methods + ours)
    knob = {b["series"]: b for b in franka.bars if b["row"] == "Knob1 on"}
    assert (knob["ToBo (paper)"]["mean"], knob["ToBo (paper)"]["err"]) == (57.0, 2.0)
    (scale,) = [t for t in tables if t.name.startswith("paper_scale_franka")]
    series = {b["series"] for b in scale.bars if b["kind"] == "paper"}
    assert {"ViT-B/16 ToBo (paper)", "ViT-L/16 MAE (paper)"} <= series and len(series) == 8
    per_task = [t for t in tables if t.name.startswith("tasks_") and t.name.endswith("highest")]
    monkeypatch.undo()
    ax = _plot_axes(per_task[0], tmp_path / "tasks.png", monkeypatch)
    assert ax.get_ylim()[0] == 0 and ax.get_ylim()[1] >= 100 and "success (%)" in ax.get_ylabel()
