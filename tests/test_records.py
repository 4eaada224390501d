"""Run records: atomic writes, stable cell ids, summaries."""

from __future__ import annotations

import os

import pytest

from evalkit.fileio import atomic_write_json
from evalkit.records import cell_id, iter_records, record_path, summarise, write_record


def test_atomic_write_leaves_nothing_on_failure(tmp_path, monkeypatch):
    target = tmp_path / "runs" / "r.json"

    def boom(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError):
        atomic_write_json(target, {"a": 1})
    monkeypatch.undo()
    assert not target.exists()
    assert list((tmp_path / "runs").iterdir()) == []


def test_write_record_and_iterate(tmp_path):
    cell = {"suite": "s", "task": "t", "camera": "c", "backbone": "b", "protocol": "quick", "seed": 0}
    path = record_path(tmp_path, cell)
    write_record(path, {"cell": cell, "highest": {"success": 0.5}})
    assert [p.name for p in (tmp_path / "runs").iterdir()] == [path.name]
    (recs,) = iter_records(tmp_path)
    assert recs["highest"] == {"success": 0.5} and recs["schema"] == 1 and "created" in recs


def test_cell_id_is_stable_and_distinguishes_seeds():
    cell = {"suite": "s", "task": "t", "camera": "c", "backbone": "b", "protocol": "quick", "seed": 0}
    assert cell_id(cell) == cell_id(dict(cell))
    assert cell_id(cell) != cell_id({**cell, "seed": 1})
    assert cell_id(cell).startswith("s__t__c__b__quick__seed0__")


def test_highest_is_one_evaluation_selected_by_the_primary_metric():
    # 'highest' is the evaluation with the best primary metric, every metric taken from it: never
    # each metric's own maximum (here x's maximum 1.0 belongs to evaluation 0, not to the best one)
    evals = [{"success": 0.2, "x": 1.0}, {"success": 0.6, "x": 0.0}, {"success": 0.4, "x": 0.5}]
    highest, final, i = summarise(evals, ["success", "x"])
    assert i == 1 and highest == {"success": 0.6, "x": 0.0} and final == {"success": 0.4, "x": 0.5}
    # a tie goes to the earlier evaluation, as the original loops keep a running best
    tie = [{"success": 0.5, "x": 1.0}, {"success": 0.5, "x": 2.0}]
    assert summarise(tie, ["success", "x"]) == ({"success": 0.5, "x": 1.0}, {"success": 0.5, "x": 2.0}, 0)
    # TriFinger's case: the best scaled_success comes with its own distance, not the worst distance
    tri = [{"scaled_success": 0.526, "distance_cm": 7.46}, {"scaled_success": 0.40, "distance_cm": 8.91}]
    highest, _, i = summarise(tri, ["scaled_success", "distance_cm"], lower_is_better=["distance_cm"])
    assert i == 0 and highest == {"scaled_success": 0.526, "distance_cm": 7.46}
    # a lower-is-better primary metric is minimised, never maximised
    highest, _, i = summarise(tri, ["distance_cm", "scaled_success"], lower_is_better=["distance_cm"])
    assert i == 0 and highest["distance_cm"] == 7.46
    assert summarise([], ["success"]) == ({}, {}, None)


def test_benchmark_id_names_the_expert_that_made_the_demos(tmp_path, monkeypatch):
    # A record trained on one expert's demos is never reused for (or averaged with) runs on another
    # expert's: the expert's name is part of the benchmark id and so of the record's identity.
    pytest.importorskip("metaworld")
    from importlib import resources

    from omegaconf import OmegaConf

    from evalkit import create_backbone, make_suite
    from evalkit.config import resolve_protocol
    from evalkit.policies.bc import BCPolicyConfig
    from evalkit.policies.experts.metaworld import MetaWorldScriptedExpert
    from evalkit.render import RenderSettings
    from evalkit.runner import CellSpec

    protocol = resolve_protocol(OmegaConf.create(resources.files("evalkit.conf").joinpath("protocol/quick.yaml")
                                                 .read_text()), None)
    backbone = create_backbone("tiny_test", weights="random")

    def spec(**kw):
        return CellSpec(suite=make_suite("metaworld"), task="button-press-topdown", camera="top_cap2",
                        backbone=backbone, protocol=protocol, reference_protocol=None, policy=BCPolicyConfig(),
                        policy_name="mjrl", render=RenderSettings(), seed=0, results_dir=tmp_path, **kw)

    first = spec()
    assert first.bench_id.endswith("|demos=metaworld-scripted-v3")
    assert first.cell()["benchmark_id"] == first.bench_id
    monkeypatch.setattr(MetaWorldScriptedExpert, "name", "metaworld-scripted-v3-changed")
    changed = spec()
    assert changed.bench_id == first.bench_id.replace("|demos=metaworld-scripted-v3",
                                                      "|demos=metaworld-scripted-v3-changed")
    assert record_path(tmp_path, changed.cell()) != record_path(tmp_path, first.cell())
    external = spec(demos_path=tmp_path)
    assert external.bench_id.endswith("|demos=external") and "scripted" not in external.bench_id
