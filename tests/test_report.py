"""``evalkit report``: grouping, marks, camera options, the paper's numbers beside ours.

Most tests use records written here in the records' real format; one builds the report
from records written by tiny real runs (the shrunk MetaWorld config).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from evalkit.records import record_path, write_record
from evalkit.report import PAPER_DIR, ReportOptions, build_report, load_paper, main, parse_args, to_latex
from evalkit.stats import mean_ci
from sweep_helpers import SHRUNK, records, run_evalkit, shared_home

KITCHEN = ("knob1_on", "light_on", "sdoor_open", "ldoor_open", "micro_open")


def put(results: Path, suite: str, task: str, backbone: str, seed: int, highest: float, final: float,
        camera: str = "cam0", protocol: str = "paper", bench: str = "sim1", seeds: list[int] | None = None,
        arch: str = "vit_small_patch16_224", inputs: str = "pixels", demos: dict | None = None) -> None:
    cell = {"suite": suite, "task": task, "camera": camera, "backbone": backbone, "protocol": protocol, "seed": seed}
    bid = f"{suite}-{bench}|cam={camera}|render=256x256|protocol={protocol}"
    if inputs == "state":
        bid = f"{suite}-{bench}|cam=none|render=none|protocol={protocol}|inputs=state-oracle-v4"
    rec = {
        "cell": cell, "benchmark_id": bid,
        "primary_metric": "success", "highest": {"success": highest}, "final": {"success": final},
        "evaluations": [], "backbone": {"name": backbone, "arch": arch, "weights_sha256": "0" * 64, "inputs": inputs},
        "policy": {"name": "r3m"}, **({"demos": demos} if demos else {}),
        "config": {"protocol": {"name": protocol, "seeds": seeds if seeds is not None else [0, 1, 2, 3]},
                   "suite": {"name": suite, "protocols": {}}},
    }
    write_record(record_path(results, {**cell, "bench": bench}), rec)


def table(tables, prefix: str, which: str = ""):
    hits = [t for t in tables if t.name.startswith(prefix) and t.name.endswith(which)]
    assert hits, [t.name for t in tables]
    return hits


def test_published_numbers_are_transcribed_with_their_labels():
    rows = load_paper(PAPER_DIR)
    labels = {r.table for r in rows}
    assert {"tab:franka", "tab:cortexbench", "tab:scale_franka", "tab:ablation_num_bottleneck",
            "tab:ablation_temp_diff", "tab:ablation_use_temp_diff", "tab:ablation_multi_frame"} <= labels
    for path in PAPER_DIR.glob("*.csv"):  # each file names its table label
        with open(path) as f:
            file_labels = {r["table"] for r in csv.DictReader(f)}
        assert all(lab.replace("tab:", "tab_").startswith(path.stem) for lab in file_labels), path
    v = {(r.table, r.arch, r.method, r.task): (r.value, r.pm) for r in rows}
    # spot checks against tobo-paper.tex (the full transcription was checked by script)
    assert v[("tab:franka", "ViT-S/16", "ToBo", "Knob1 on")] == (57.0, 2.0)
    assert v[("tab:franka", "ViT-S/16", "CropMAE", "Light on")] == (54.0, 11.2)
    assert v[("tab:cortexbench", "ViT-S/16", "ToBo", "MetaWorld")] == (87.8, 4.6)
    assert v[("tab:cortexbench", "ViT-S/16", "RSP", "DMC")] == (61.6, 3.4)
    assert v[("tab:scale_franka", "ViT-L/16", "SiamMAE", "Micro open")] == (22.0, 0.0)
    assert v[("tab:ablation_num_bottleneck", "ViT-B/16", "ToBo (8 bottleneck tokens)", "Micro open")] == (9.3, None)
    assert len([r for r in rows if r.table == "tab:franka"]) == 5 * 8
    assert len([r for r in rows if r.table == "tab:cortexbench"]) == 4 * 8


def test_per_task_ci_marks_and_groups(tmp_path):
    vals = [0.5, 0.6, 0.55, 0.65]
    for seed, v in enumerate(vals):
        put(tmp_path, "franka_kitchen", "knob1_on", "tobo_vit_s16", seed, v, v - 0.1)
    for seed, v in enumerate(vals[:2]):  # two of four seeds: marked
        put(tmp_path, "franka_kitchen", "knob1_on", "mae_vit_s16", seed, v, v)
    put(tmp_path, "franka_kitchen", "knob1_on", "tobo_vit_s16", 0, 0.99, 0.99, bench="sim2")  # another benchmark
    put(tmp_path, "franka_kitchen", "knob1_on", "tobo_vit_s16", 0, 0.01, 0.01, protocol="quick")  # another protocol
    tables, _ = build_report(ReportOptions(results_dir=tmp_path, tables="none", out=None))
    names = sorted({t.name.rsplit("_", 1)[0] for t in tables})
    assert len(names) == 3, names  # paper/sim1, paper/sim2, quick/sim1: never averaged together
    (main_t,) = [t for t in tables if t.name.endswith("highest") and any("sim1" in n and "protocol=paper" in n
                                                                       for n in t.notes)]
    ci = mean_ci([100 * v for v in vals])
    row = main_t.rows[0]
    cells = dict(zip(main_t.header, row))
    assert cells["tobo_vit_s16"] == f"{ci.mean:.1f} ± {ci.half_width:.1f} (n=4)"
    assert cells["mae_vit_s16"].endswith("(n=2)†")
    final_t = [t for t in tables if t.name == main_t.name.replace("highest", "final")][0]
    assert dict(zip(final_t.header, final_t.rows[0]))["tobo_vit_s16"].startswith(f"{ci.mean - 10:.1f} ±")


def test_camera_options_and_paper_layout(tmp_path):
    for seed in range(4):
        for task in KITCHEN:
            put(tmp_path, "franka_kitchen", task, "tobo_vit_s16", seed, 0.5 + 0.02 * seed, 0.4, camera="left_cap2")
            put(tmp_path, "franka_kitchen", task, "tobo_vit_s16", seed, 0.7 + 0.02 * seed, 0.4, camera="right_cap2")
    opts = ReportOptions(results_dir=tmp_path, out=None, tables=["tab:franka"])
    tables, _ = build_report(opts)
    (paper_t,) = table(tables, "paper_franka")
    knob = dict(zip(paper_t.header, paper_t.rows[0]))
    assert knob["Tasks"] == "Knob1 on" and knob["ToBo"] == "57.0 ± 2.0"
    mean = mean_ci([100 * (0.6 + 0.02 * s) for s in range(4)])
    assert knob["tobo_vit_s16 (ours)"] == f"{mean.mean:.1f} ± {mean.half_width:.1f} (n=4)"
    assert knob["Δ vs ToBo"] == f"{mean.mean - 57.0:+.1f}"
    assert any("cameras=mean" in n for n in paper_t.notes)
    for mode, expect in (("pool", "(n=8)"), ("best", "[camera right_cap2]")):
        tables, _ = build_report(ReportOptions(results_dir=tmp_path, out=None, tables=["tab:franka"], cameras=mode))
        knob = dict(zip(table(tables, "paper_franka")[0].header, table(tables, "paper_franka")[0].rows[0]))
        assert expect in knob["tobo_vit_s16 (ours)"], (mode, knob)
        assert any(f"cameras={mode}" in n for n in table(tables, "paper_franka")[0].notes)
    tables, _ = build_report(ReportOptions(results_dir=tmp_path, out=None, tables="none", cameras="separate"))
    assert any("[left_cap2]" in r[1] for r in table(tables, "tasks", "highest")[0].rows)
    tex = to_latex(table(build_report(opts)[0], "paper_franka")[0])
    assert "\\begin{tabular}" in tex and "tobo\\_vit\\_s16" in tex and "$\\pm$" in tex


def test_state_oracle_is_never_in_a_table_of_vision_backbones(tmp_path):
    for seed in range(4):
        for task in KITCHEN:
            put(tmp_path, "franka_kitchen", task, "tobo_vit_s16", seed, 0.5, 0.4, camera="left_cap2")
            put(tmp_path, "franka_kitchen", task, "state", seed, 0.9, 0.9, camera="none", arch="state-oracle",
                inputs="state")
    tables, _ = build_report(ReportOptions(results_dir=tmp_path, out=None, tables=["tab:franka"]))
    (paper_t,) = table(tables, "paper_franka")
    assert not any("state" in h for h in paper_t.header)  # the paper's table: vision backbones only
    task_tables = [t for t in tables if t.name.startswith("tasks_")]
    oracle = [t for t in task_tables if any(h == "state" for h in t.header)]
    assert oracle and all(t.header[2:] == ["state"] and "state oracle" in t.title for t in oracle)
    assert all("state" not in t.header for t in task_tables if t not in oracle)


def test_a_task_whose_expert_is_below_the_bar_gets_a_footnote(tmp_path):
    low = {"expert": "kitchen-dls-v6-plan2", "expert_success_rate": 0.7576, "expert_note": "out of reach"}
    for seed in range(4):
        for task in KITCHEN:
            demos = low if task == "ldoor_open" else {"expert": "kitchen-dls-v6-plan2", "expert_success_rate": 1.0}
            put(tmp_path, "franka_kitchen", task, "tobo_vit_s16", seed, 0.5, 0.4, camera="left_cap2", demos=demos)
    tables, _ = build_report(ReportOptions(results_dir=tmp_path, out=None, tables=["tab:franka"]))
    note = ("franka_kitchen/ldoor_open: its demos come from an expert (kitchen-dls-v6-plan2) that succeeded on 76% "
            "of its demo attempts (out of reach).")
    for t in [table(tables, "paper_franka")[0], *table(tables, "tasks", "highest")]:
        assert note in t.notes and sum("its demos come from an expert" in n for n in t.notes) == 1


def test_report_takes_highest_as_one_evaluation_of_old_records(tmp_path):
    # a record written before "highest" named its evaluation took each metric's maximum on its own; the
    # report picks the evaluation with the best primary metric and reads every metric from it
    put(tmp_path, "trifinger", "reach_cube", "tobo_vit_s16", 0, 0.9, 0.4)
    (path,) = (tmp_path / "runs").glob("*.json")
    rec = json.loads(path.read_text())
    rec.update(primary_metric="scaled_success", highest={"scaled_success": 0.526, "distance_cm": 8.91},
               final={"scaled_success": 0.4, "distance_cm": 8.91},
               evaluations=[{"scaled_success": 0.526, "distance_cm": 7.46},
                            {"scaled_success": 0.4, "distance_cm": 8.91}])
    path.write_text(json.dumps(rec))
    tables, _ = build_report(ReportOptions(results_dir=tmp_path, out=None, tables="none", metric="distance_cm"))
    (t,) = table(tables, "tasks", "highest")
    assert t.rows[0][2].startswith("7.5 "), t.rows  # evaluation 0's 7.46 cm, not the worst one (8.91)


def test_filters_and_cli_files(tmp_path, capsys):
    for seed in range(2):
        put(tmp_path, "franka_kitchen", "knob1_on", "tobo_vit_s16", seed, 0.5, 0.5)
        put(tmp_path, "franka_kitchen", "light_on", "mae_vit_s16", seed, 0.5, 0.5)
    tables, _ = build_report(parse_args([f"results_dir={tmp_path}", "backbone=mae_vit_s16", "tables=none"]))
    assert all("tobo_vit_s16" not in t.header for t in tables)
    assert main([f"results_dir={tmp_path}", "task=knob1_on", f"out={tmp_path / 'rep'}"]) == 0
    out = capsys.readouterr().out
    assert "Knob1 on" in out and "57.0 ± 2.0" in out and "light_on" not in out
    files = {p.suffix for p in (tmp_path / "rep").iterdir()}
    assert {".md", ".tex", ".csv", ".png"} <= files
    with pytest.raises(Exception, match="unknown key 'nope'"):
        parse_args(["nope=1"])


@pytest.mark.sim
def test_report_from_tiny_real_runs(tmp_path, tmp_path_factory, gl_backend):
    home = shared_home(tmp_path_factory)
    res = tmp_path / "res"
    out = run_evalkit("run", "-m", *SHRUNK, "seed=0,1", f"results_dir={res}", home=home, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    assert len(records(res)) == 2
    rep = run_evalkit("report", f"results_dir={res}", "map=tiny_test:ToBo", home=home, cwd=tmp_path)
    assert rep.returncode == 0, rep.stderr[-3000:]
    text = rep.stdout
    # per-task tables, highest and final, n shown and marked: quick asks for 3 seeds, 2 ran
    assert "Highest success per task" in text and "Final success per task" in text
    assert "(n=2)†" in text
    # the CortexBench layout: MetaWorld row, published numbers beside ours, and the difference
    line = next(ln for ln in text.splitlines() if ln.startswith("| MetaWorld |"))
    cells = [c.strip() for c in line.strip("|").split("|")]
    header = next(ln for ln in text.splitlines() if ln.startswith("| Tasks | SimCLR"))
    cols = [c.strip() for c in header.strip("|").split("|")]
    row = dict(zip(cols, cells))
    assert row["ToBo"] == "87.8 ± 4.6" and row["RSP"] == "84.5 ± 6.6"
    recs = [json.loads(p.read_text()) for p in records(res)]
    ours = mean_ci([100 * r["highest"]["success"] for r in recs])
    assert row["tiny_test (ours)"].startswith(f"{ours.mean:.1f}") and "‡" in row["tiny_test (ours)"]  # 1 of 5 tasks
    assert row["Δ vs ToBo"] == f"{ours.mean - 87.8:+.1f}"
    assert "protocol=quick(" in text  # the benchmark id is stated
    assert (res / "report" / "paper_cortexbench_quick_p0.png").exists()
    assert (res / "report" / "paper_cortexbench_quick_p0.tex").exists()


def test_required_seeds_come_from_the_record_not_todays_configs():
    from evalkit.report import required_seeds

    cell = {"suite": "metaworld", "task": "assembly", "camera": "top_cap2", "backbone": "mae", "protocol": "paper",
            "seed": 0}
    carried = {"cell": cell, "protocol": {"name": "paper", "seeds": [7, 8]}, "config": {}}
    assert required_seeds(carried) == 2  # the record's own list, whatever the installed paper.yaml says
    old = {"cell": cell, "config": {}}  # a record from before records carried their seeds
    assert required_seeds(old) == 5  # the installed paper protocol's five


def test_records_carry_the_protocols_seed_list():
    from omegaconf import OmegaConf

    from evalkit.arguments import compose_config
    from evalkit.config import resolve_protocol

    cfg = compose_config(["backbone=tiny_test", "suite=franka_kitchen", "protocol=paper"])
    proto = resolve_protocol(cfg.protocol, cfg.suite)
    assert proto.seeds == [0, 1000, 2000, 3000] and "seeds" not in proto.as_dict()  # not part of the cell's identity
    assert resolve_protocol(cfg.protocol, cfg.suite, ["seeds=[1,2]"]).seeds == [1, 2]
    assert resolve_protocol(OmegaConf.create({"name": "x"}), None).seeds is None
