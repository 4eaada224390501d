"""``evalkit.evaluate``: the command line's run, from Python, with no CLI involved."""

from __future__ import annotations

import pytest

import evalkit
from evalkit.errors import UnknownKeyError, ValueRangeError
from sweep_helpers import SHRUNK, load, records, run_evalkit, shared_home

PROTOCOL = {"name": "quick", "demos": 1, "demo_max_steps": 50, "eval": {"episodes": 1, "max_steps": 20},
            "train": {"length": 1, "eval_every": 1, "eval_offset": 0}}
SETTINGS = dict(protocol=PROTOCOL, render={"width": 64, "height": 64}, progress=False)


def test_bad_settings_are_one_error_before_any_work(tmp_path):
    with pytest.raises(UnknownKeyError, match="protocl"):
        evalkit.evaluate("tiny_test", "metaworld", overrides=["protocl=quick"], results_dir=str(tmp_path / "r"))
    with pytest.raises(ValueRangeError, match="protocol.demos"):
        evalkit.evaluate("tiny_test", "metaworld", protocol={"name": "quick", "demos": 0},
                         results_dir=str(tmp_path / "r"))
    assert not (tmp_path / "r").exists()


@pytest.mark.sim
def test_evaluate_runs_a_quick_cell_as_the_command_line_does(tmp_path, tmp_path_factory, monkeypatch, gl_backend):
    home = shared_home(tmp_path_factory)
    monkeypatch.setenv("EVALKIT_HOME", str(home))
    ours = tmp_path / "api"
    (rec,) = evalkit.evaluate("tiny_test", "metaworld", task="button-press-topdown", results_dir=str(ours),
                              **SETTINGS)
    assert not rec.get("_reused")
    (path,) = records(ours)
    written = load(path)
    assert rec["benchmark_id"] == written["benchmark_id"] and rec["highest"] == written["highest"]
    assert written["cell"] == {"suite": "metaworld", "task": "button-press-topdown", "camera": "top_cap2",
                               "backbone": "tiny_test", "protocol": "quick", "seed": 0}

    cli = tmp_path / "cli"  # the same settings on the command line: the same cell, id and numbers
    out = run_evalkit("run", *SHRUNK, f"results_dir={cli}", "progress=false", home=home, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    (cli_path,) = records(cli)
    assert cli_path.name == path.name
    theirs = load(cli_path)
    for key in ("cell", "benchmark_id", "highest", "final", "evaluations", "protocol", "policy"):
        assert theirs[key] == written[key], key

    (again,) = evalkit.evaluate("tiny_test", "metaworld", task="button-press-topdown", results_dir=str(ours),
                                **SETTINGS)
    assert again["_reused"] and again["benchmark_id"] == rec["benchmark_id"]
