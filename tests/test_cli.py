"""The command line, end to end: names, errors, and a shrunk quick run on MetaWorld."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

import forked_cli

SHRUNK = [
    "backbone=tiny_test", "suite=metaworld", "task=button-press-topdown", "protocol=quick",
    "protocol.demos=1", "protocol.eval.episodes=1", "protocol.train.length=2", "protocol.train.eval_every=1",
    "protocol.train.eval_offset=0", "protocol.eval.max_steps=20", "protocol.demo_max_steps=50", "render.width=64", "render.height=64",
]


def evalkit(*args: str, home: Path, cwd: Path, env: dict | None = None) -> subprocess.CompletedProcess:
    """``python -m evalkit <args>`` in a process of its own (:mod:`forked_cli`), its output captured."""
    e = {**os.environ, "EVALKIT_HOME": str(home), **(env or {})}
    return forked_cli.run(list(args), cwd=cwd, env=e)


def records(results: Path) -> list[Path]:
    runs = results / "runs"
    return sorted(runs.glob("*.json")) if runs.exists() else []


def test_list(tmp_path, capsys, monkeypatch):
    from evalkit.cli import main

    monkeypatch.setenv("EVALKIT_HOME", str(tmp_path))
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    for word in ("random_vit_s16", "tiny_test", "metaworld", "button-press-topdown", "top_cap2", "paper", "quick"):
        assert word in out


@pytest.mark.parametrize("override, words", [
    ("backbone=nope", ["unknown backbone 'nope'", "random_vit_s16"]),
    ("suite=nope", ["unknown suite 'nope'", "metaworld"]),
    ("protocol=nope", ["unknown protocol 'nope'", "paper, quick"]),
    ("suite=metaworld task=nope", ["unknown metaworld task 'nope'", "drawer-open"]),
    ("suite=metaworld camera=nope", ["unknown metaworld camera 'nope'", "top_cap2"]),
])
def test_unknown_names_are_one_line_errors(tmp_path, override, words, capsys, monkeypatch):
    from evalkit.cli import main  # in this process: the names are checked before Hydra or a simulator

    monkeypatch.setenv("EVALKIT_HOME", str(tmp_path))
    assert main(["run", *override.split(), f"results_dir={tmp_path / 'res'}"]) == 2
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    for w in words:
        assert w in lines[0]
    assert not records(tmp_path / "res")


def test_missing_weights_file(tmp_path):
    # A process of its own: an error raised inside Hydra's job cannot be tested in this process, since the job
    # points logging at pytest's captured streams, and every later test of the worker then fails.
    out = evalkit("run", *SHRUNK, "backbone=vit_s16", f"backbone.weights={tmp_path}/none.pth",
                  f"results_dir={tmp_path / 'res'}", home=tmp_path, cwd=tmp_path)
    assert out.returncode == 2
    assert "weights file not found" in out.stderr and len(out.stderr.strip().splitlines()) == 1
    assert not [p for p in tmp_path.rglob("*") if p.is_file()]  # nothing written: no record, cache or log


def test_missing_simulator_extra(tmp_path):
    # A package named metaworld that fails to import stands in for an absent extra.
    shadow = tmp_path / "shadow" / "metaworld"
    shadow.mkdir(parents=True)
    (shadow / "__init__.py").write_text("raise ImportError(\"No module named 'metaworld'\")\n")
    env = {"PYTHONPATH": f"{shadow.parent}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    out = evalkit("run", *SHRUNK, f"results_dir={tmp_path / 'res'}", home=tmp_path, cwd=tmp_path, env=env)
    assert out.returncode != 0
    assert "pip install 'evalkit[metaworld]'" in out.stderr and len(out.stderr.strip().splitlines()) == 1
    assert not records(tmp_path / "res")


def test_no_working_gl_backend(tmp_path):
    # An EGL vendor list that names no driver: what a machine without Mesa's EGL looks like.
    env = {"MUJOCO_GL": "egl", "__EGL_VENDOR_LIBRARY_FILENAMES": str(tmp_path / "no-such-vendor.json")}
    out = evalkit("run", *SHRUNK, "render.backend=egl", f"results_dir={tmp_path / 'res'}", home=tmp_path,
                  cwd=tmp_path, env=env)
    assert out.returncode != 0
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "no working GL backend 'egl'" in lines[0] and "apt-get install" in lines[0], out.stderr
    assert not records(tmp_path / "res")


@pytest.mark.sim
def test_quick_run_end_to_end_and_reuse(tmp_path, gl_backend):
    res = tmp_path / "res"
    first = evalkit("run", *SHRUNK, f"results_dir={res}", home=tmp_path / "home", cwd=tmp_path)
    assert first.returncode == 0, first.stderr[-3000:]
    (path,) = records(res)
    rec = json.loads(path.read_text())
    assert rec["cell"] == {"suite": "metaworld", "task": "button-press-topdown", "camera": "top_cap2",
                           "backbone": "tiny_test", "protocol": "quick", "seed": 0}
    assert [e["epoch"] for e in rec["evaluations"]] == [1, 2]
    assert set(rec["highest"]) == {"success", "success_any"} and set(rec["final"]) == {"success", "success_any"}
    assert rec["final"]["success"] == rec["evaluations"][-1]["success"]
    assert rec["protocol"]["differences_from_paper"]["demos"] == 1
    assert "protocol=quick(" in rec["benchmark_id"] and "render=64x64-nosh-norefl-ms0" in rec["benchmark_id"]
    assert "eval.max_steps=20" in rec["benchmark_id"]  # episodes cut short: not the protocol's numbers
    assert "demo_max_steps=50" in rec["benchmark_id"] and rec["demos"]["steps"] == 50  # so are the demos
    assert {ep["steps"] for e in rec["evaluations"] for ep in e["episodes"]} == {20}
    assert rec["demos"]["expert"] == "metaworld-scripted-v3"
    assert rec["benchmark_id"].endswith("|demos=metaworld-scripted-v3")  # who made the demos
    assert len(rec["backbone"]["weights_sha256"]) == 64
    assert rec["embedding_cache"]["computed"] == 1
    for phase in ("render", "embed", "train", "rollout"):
        assert phase in rec["seconds"]
    assert rec["versions"]["metaworld"] == "3.1.1" and "git_sha" in rec
    assert "reused" not in first.stdout and "new record" in first.stdout

    again = evalkit("run", *SHRUNK, f"results_dir={res}", home=tmp_path / "home", cwd=tmp_path)
    assert again.returncode == 0 and "reused record" in again.stdout
    assert records(res) == [path] and json.loads(path.read_text()) == rec

    # Another seed trains a new policy on the cached demo embeddings: nothing is re-embedded.
    seed1 = evalkit("run", *SHRUNK, "seed=1", f"results_dir={res}", home=tmp_path / "home", cwd=tmp_path)
    assert seed1.returncode == 0, seed1.stderr[-3000:]
    (new,) = [p for p in records(res) if p != path]
    rec1 = json.loads(new.read_text())
    assert rec1["embedding_cache"] == {"hits": 1, "computed": 0, "frames_embedded": 0}
    assert not list(res.rglob("*.tmp")) and not list((tmp_path / "home").rglob("*.tmp"))


@pytest.mark.parametrize("args", [["list"], ["run", "backbone=nope"]])
def test_a_forked_command_is_the_command(tmp_path, args):
    # The tests' forked commands (forked_cli) print, and exit with, what `python -m evalkit` does.
    env = {**os.environ, "EVALKIT_HOME": str(tmp_path)}
    real = subprocess.run([sys.executable, "-m", "evalkit", *args], capture_output=True, text=True, cwd=tmp_path,
                          env=env, timeout=600)
    forked = forked_cli.run(args, cwd=tmp_path, env=env)
    assert (forked.returncode, forked.stdout, forked.stderr) == (real.returncode, real.stdout, real.stderr)
    assert forked.returncode == (0 if args == ["list"] else 2)
    ended = forked_cli.popen(args, cwd=tmp_path, env=env)
    ended.wait(timeout=600)
    assert ended.killpg(signal.SIGKILL) is False  # signalling a command that ended is no error, as with Popen
