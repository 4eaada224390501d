"""The same settings give the same record: a record written by evalkit at commit 5fa688f (before
the refactors of the "one house" issue), kept as a fixture, against one written now.

Everything a number depends on must be equal: the cell (so the record file name), the
benchmark id, every evaluation and episode, the training losses, "highest" and "final", the
policy, the protocol and the demos. Only what says when, where and how fast may differ.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import evalkit
from sweep_helpers import shared_home

FIXTURE = Path(__file__).parent / "fixtures" / "record_5fa688f_metaworld_tiny_quick.json"
PROTOCOL = {"name": "quick", "demos": 1, "eval": {"episodes": 2}, "train": {"length": 2, "eval_every": 1,
                                                                           "eval_offset": 0}}
VARIES = {"created", "git_sha", "seconds", "memory", "config", "embedding_cache", "versions"}
"""When, which commit, how fast, how much memory, where (paths), whether the cache was warm, package versions."""


@pytest.mark.sim
def test_a_record_of_5fa688f_is_written_again_identically(tmp_path, tmp_path_factory, monkeypatch, gl_backend):
    import torch

    monkeypatch.setenv("EVALKIT_HOME", str(shared_home(tmp_path_factory)))
    before = json.loads(FIXTURE.read_text())
    threads = torch.get_num_threads()
    torch.set_num_threads(2)  # the fixture's: another thread count sums floats in another order (returns differ ~1e-7)
    try:
        (now,) = evalkit.evaluate("tiny_test", "metaworld", task="button-press-topdown", protocol=PROTOCOL,
                                  render={"width": 64, "height": 64}, results_dir=str(tmp_path), progress=False)
    finally:
        torch.set_num_threads(threads)
    assert Path(now["_path"]).stem.endswith("b133b5dadf")  # the cell hash of the fixture's file name
    now = json.loads(Path(now["_path"]).read_text())  # as written
    assert 100 < now["memory"]["peak_rss_mib"] < 64 * 1024  # the run's peak resident memory is recorded
    assert now["config"]["suite"] == before["config"]["suite"]  # the suite's node, now made from its class
    for key in sorted(set(before) | set(now)):
        if key in VARIES:
            continue
        a, b = before.get(key), now.get(key)
        if key == "backbone":
            a, b = {**a, "precision_choice": None}, {**b, "precision_choice": None}  # a timing probe
        elif key == "protocol":
            b = {k: v for k, v in b.items() if k != "seeds"}  # records carry their seed list since
        elif key == "demos":
            a, b = {**a, "file": None}, {**b, "file": None}  # under this test's EVALKIT_HOME
        assert a == b, key
