"""The same settings give the same record: a record written by evalkit at commit 5fa688f (before
the refactors of the "one house" issue), kept as a fixture, against one written now.

Everything a number depends on must be equal: the cell (so the record file name), the
benchmark id, every evaluation and episode, the training losses, "highest" and "final", the
policy, the protocol and the demos. Only what says when, where and how fast may differ.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

import forked_cli
from sweep_helpers import shared_home

FIXTURE = Path(__file__).parent / "fixtures" / "record_5fa688f_metaworld_tiny_quick.json"
ARGS = ("backbone=tiny_test", "suite=metaworld", "task=button-press-topdown", "protocol=quick", "protocol.demos=1",
        "protocol.eval.episodes=2", "protocol.train.length=2", "protocol.train.eval_every=1",
        "protocol.train.eval_offset=0", "render.width=64", "render.height=64")
VARIES = {"created", "git_sha", "seconds", "memory", "config", "embedding_cache", "versions", "machine"}
"""When, which commit, how fast, how much memory, where (paths), whether the cache was warm, package versions,
which CPU and how many threads (the fixture's are replayed: see below)."""


@pytest.mark.sim
def test_a_record_of_5fa688f_is_written_again_identically(tmp_path, tmp_path_factory, gl_backend):
    before = json.loads(FIXTURE.read_text())
    env = {**os.environ, "EVALKIT_HOME": str(shared_home(tmp_path_factory)),
           # the fixture's 2 threads: another thread count sums floats in another order (returns differ ~1e-7)
           "OMP_NUM_THREADS": "2",
           # The fixture was written on an AVX2 CPU. oneDNN picks its kernels by the CPU's instruction
           # set, and on an AVX-512 CPU its fp32 kernels sum in another order (returns differ ~1e-9).
           # Capped at AVX2 it runs the fixture's kernels (bitwise, checked on an AVX-512 CPU with
           # native bf16), and precision=auto then finds bf16 slow and chooses fp32, as there.
           "ONEDNN_MAX_CPU_ISA": "AVX2"}
    out = forked_cli.run(["run", *ARGS, f"render.backend={gl_backend}", f"results_dir={tmp_path}"], cwd=tmp_path,
                         env=env)
    assert out.returncode == 0, out.stderr[-3000:]
    (path,) = (tmp_path / "runs").glob("*.json")
    assert path.stem.endswith("b133b5dadf"), path.name  # the cell hash of the fixture's file name
    now = json.loads(path.read_text())  # as written
    assert now["machine"]["torch_threads"] == 2 and now["machine"]["onednn_max_cpu_isa"] == "AVX2", now["machine"]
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
