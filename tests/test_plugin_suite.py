"""A separately installed package becomes a suite, with its own protocol data: no edit to evalkit,
no YAML in evalkit.

The example package ``examples/evalkit-example-suite`` (``point_reach``: a MuJoCo point mass,
its PD expert, and its values for the ``paper`` and ``quick`` protocols) is installed for real
into a temporary folder only the subprocesses below see; they find it through its
``evalkit.suites`` entry point. A quick cell runs through the command line, for the state
oracle and for a vision backbone that renders the plug-in's camera, and ``evalkit report``
reports the records.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from evalkit.envs import list_suites
from plugin_helpers import install_example, run

pytestmark = pytest.mark.sim


@pytest.fixture(scope="module")
def plugin(tmp_path_factory) -> dict[str, Path]:
    return install_example("evalkit-example-suite", tmp_path_factory.mktemp("plugin_suite"))


def records(results: Path) -> dict[str, dict]:
    """``<task>/<camera>/<backbone>`` -> record, for every record under ``results``."""
    out = {}
    for path in sorted((results / "runs").glob("*.json")):
        rec = json.loads(path.read_text())
        out[f"{rec['cell']['task']}/{rec['cell']['camera']}/{rec['cell']['backbone']}"] = rec
    return out


def test_the_plugin_suite_is_listed_with_its_protocol_data(plugin):
    assert "point_reach" not in list_suites()  # this process does not have the package on its path
    out = run(["-m", "evalkit", "list"], plugin).stdout
    assert "point_reach  (from evalkit_example_suite; metrics: success, distance)" in out, out
    assert "tasks:   near, far" in out and "metaworld" in out  # the built-ins are still there
    code = ("import json; from evalkit.arguments import suite_node; from evalkit.config import resolve_protocol; "
            "from omegaconf import OmegaConf; from importlib import resources; "
            "paper = OmegaConf.create(resources.files('evalkit.conf').joinpath('protocol/paper.yaml').read_text()); "
            "node = suite_node('point_reach'); "
            "print(json.dumps([node['policy'], resolve_protocol(paper, node, task='near').demos, "
            "resolve_protocol(paper, node, task='far').demos, resolve_protocol(paper, node).eval.episodes]))")
    assert json.loads(run(["-c", code], plugin).stdout) == ["cortexbench", 20, 40, 20]


def test_a_quick_cell_of_the_plugin_suite_runs_and_is_reported(plugin, gl_backend):
    results = plugin["root"] / "results"
    common = ["protocol=quick", f"results_dir={results}", "progress=false", f"render.backend={gl_backend}"]
    run(["-m", "evalkit", "run", "backbone=state", "suite=point_reach", *common], plugin)
    # A vision backbone renders the plug-in's camera; an override of the suite's own protocol data
    run(["-m", "evalkit", "run", "backbone=tiny_test", "backbone.weights=random", "suite=point_reach", "task=near",
         "suite.protocols.quick.demos=3", *common], plugin)
    recs = records(results)
    assert sorted(recs) == ["far/none/state", "near/none/state", "near/top/tiny_test"]
    for key, rec in recs.items():
        # the plug-in's quick values (4 demos, 4 episodes, 4 epochs with evaluations after 2 and 4)
        assert rec["protocol"]["demos"] == (3 if key.endswith("tiny_test") else 4), key
        assert rec["protocol"]["eval"]["episodes"] == 4 and rec["protocol"]["train"]["length"] == 4
        assert [e["epochs"] for e in rec["evaluations"]] == [2, 4]
        assert rec["benchmark_id"].startswith("point-reach-v1-mujoco")
        assert rec["demos"]["expert"] == "point-reach-pd-v1" and rec["demos"]["n"] == rec["protocol"]["demos"]
        assert rec["config"]["suite"]["name"] == "point_reach"
        best = max(rec["evaluations"], key=lambda e: e["success"])  # the first of equals
        assert rec["highest"] == {"success": best["success"], "distance": best["distance"]}
    assert recs["near/top/tiny_test"]["render"]["width"] == 64  # the plug-in's quick render_size
    run(["-m", "evalkit", "report", f"results_dir={results}", "format=md"], plugin)
    text = "\n".join(p.read_text() for p in sorted((results / "report").glob("*.md")))
    for key, rec in recs.items():
        task, _, backbone = key.split("/")
        row = f"| point_reach | {task} | {100 * rec['highest']['success']:.1f} (n=1)"
        assert row in text, (key, text[:3000])
