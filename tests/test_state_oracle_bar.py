"""The state oracle's known answer: behaviour cloning from the simulator's observation, at the
``paper`` protocol with the protocol's demos, reaches 0.8 x the expert's success on the four tasks
of the fidelity bar (README, "BC without vision"). Each is a full paper run (Franka Kitchen ~3 min,
MetaWorld longer), so they are ``slow``; seed 0, the README table's run."""

from __future__ import annotations

import pytest

import evalkit

BAR_TASKS = [("metaworld", "button-press-topdown"), ("metaworld", "drawer-open"),
             ("franka_kitchen", "light_on"), ("franka_kitchen", "sdoor_open")]


@pytest.mark.slow
@pytest.mark.sim
@pytest.mark.parametrize("suite,task", BAR_TASKS, ids=[t for _, t in BAR_TASKS])
def test_bc_from_state_reaches_four_fifths_of_the_expert(suite, task, tmp_path, monkeypatch):
    monkeypatch.setenv("EVALKIT_HOME", str(tmp_path / "home"))
    (rec,) = evalkit.evaluate("state", suite, task=task, protocol="paper", seed=0,
                              results_dir=str(tmp_path / "results"), progress=False)
    assert "inputs=state-oracle-" in rec["benchmark_id"] and rec["backbone"]["inputs"] == "state"
    expert = rec["demos"]["expert_success_rate"]
    assert expert >= 0.9, rec["demos"]
    highest = rec["highest"]["success"]
    assert highest >= 0.8 * expert, f"{suite}/{task}: BC from state {highest} < 0.8 x expert {expert}"
    # "highest" is one evaluation's metrics, the best by success
    assert highest == max(e["success"] for e in rec["evaluations"])
