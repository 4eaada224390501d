"""Verified cache entries, garbage kept out of records, and progress lines without a terminal."""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from evalkit.entries import (NonFiniteError, load_checked, require_finite, save_checked_npy, save_checked_npz,
                             sidecar_path)
from evalkit.progress import LogProgress, progress
import forked_cli

ROOT = Path(__file__).resolve().parent.parent
SHRUNK = ["backbone=tiny_test", "suite=metaworld", "task=button-press-topdown", "protocol=quick", "protocol.demos=1",
          "protocol.eval.episodes=1", "protocol.train.length=1", "protocol.train.eval_every=1",
          "protocol.train.eval_offset=0", "protocol.eval.max_steps=20", "protocol.demo_max_steps=50", "render.width=32", "render.height=32"]


def _bad_entries(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if ".bad-" in p.name and not p.name.endswith(".sha256"))


def test_a_checked_entry_reads_back_and_every_kind_of_damage_is_moved_aside(tmp_path, caplog):
    a = np.arange(12, dtype=np.float32).reshape(3, 4)
    path = tmp_path / "e.npy"
    save_checked_npy(path, a)
    np.testing.assert_array_equal(load_checked(path), a)
    damages = {
        "truncated": lambda b: b[:-5],
        "garbled": lambda b: b[:-4] + bytes(x ^ 0xFF for x in b[-4:]),
    }
    for name, damage in damages.items():
        save_checked_npy(path, a)
        path.write_bytes(damage(path.read_bytes()))
        with caplog.at_level(logging.WARNING, logger="evalkit.entries"):
            assert load_checked(path) is None, name
        assert not path.exists() and "checksum mismatch" in caplog.text and str(path) in caplog.text
        caplog.clear()
    save_checked_npy(path, np.array([1.0, np.nan], dtype=np.float32))  # a cache entry filled with NaN
    assert load_checked(path) is None and not path.exists()
    save_checked_npy(path, a)
    sidecar_path(path).unlink()  # an entry without its checksum is not trusted
    assert load_checked(path) is None
    assert len(_bad_entries(tmp_path)) == 4  # kept for a look, never used
    assert load_checked(tmp_path / "missing.npy") is None


def test_a_demo_file_from_before_checksums_is_adopted_only_if_it_reads_back(tmp_path):
    path = tmp_path / "d.npz"
    np.savez_compressed(path, x=np.arange(5.0))  # an older evalkit's file: no sidecar
    assert list(load_checked(path, kind="npz", adopt=True)) == ["x"] and sidecar_path(path).exists()
    assert load_checked(path, kind="npz")["x"].tolist() == [0, 1, 2, 3, 4]
    save_checked_npz(path, x=np.arange(5.0))
    sidecar_path(path).unlink()
    path.write_bytes(path.read_bytes()[:40])  # truncated: not adopted
    assert load_checked(path, kind="npz", adopt=True) is None and not path.exists()


def test_require_finite_names_the_source():
    require_finite(np.ones(3), "x")
    require_finite(np.array([1, 2], dtype=np.int64), "ints are always finite")
    with pytest.raises(NonFiniteError, match=r"embeddings of demo 3: 1 of 2 values are NaN or inf; no record"):
        require_finite(np.array([1.0, np.inf]), "embeddings of demo 3")


@pytest.mark.sim
def test_bad_cache_entries_are_recomputed_and_the_run_says_so(tmp_path, gl_backend):
    # A garbled demo file, frame entry and embedding entry: each is named, moved aside and made again, and
    # the rerun's record has the same metrics as the first run's
    home, res = tmp_path / "home", tmp_path / "res"
    env = {**os.environ, "EVALKIT_HOME": str(home)}

    def run(*extra):
        out = forked_cli.run(["run", *SHRUNK, f"render.backend={gl_backend}", f"results_dir={res}", *extra],
                             cwd=tmp_path, env=env)
        assert out.returncode == 0, out.stderr[-3000:]
        (rec,) = [json.loads(p.read_text()) for p in (res / "runs").glob("*.json")]
        return out, rec

    _, first = run()
    entries = [next((home / sub).rglob(pattern)) for sub, pattern in
               (("demos", "*.npz"), ("frames", "*.npy"), ("embeddings", "*.npy"))]
    for p in entries:
        data = bytearray(p.read_bytes())
        data[len(data) // 2] ^= 0xFF
        p.write_bytes(bytes(data))
    out, again = run("force=true")
    for p in entries:
        assert f"bad cache entry {p}" in out.stdout + out.stderr
        assert _bad_entries(p.parent)
    assert again["evaluations"][0]["episodes"] == first["evaluations"][0]["episodes"]
    assert again["highest"] == first["highest"]


@pytest.mark.sim
def test_nan_weights_fail_the_run_naming_the_weights_and_write_no_record(tmp_path, gl_backend):
    import torch

    from evalkit import create_backbone

    net = create_backbone("tiny_test", weights="random")
    sd = {k: torch.full_like(v, float("nan")) for k, v in net.net.state_dict().items()}
    weights = tmp_path / "nan.pth"
    torch.save({"model": sd}, weights)
    res = tmp_path / "res"
    out = forked_cli.run(["run", *SHRUNK, f"backbone.weights={weights}", f"render.backend={gl_backend}",
                          f"results_dir={res}"], cwd=tmp_path, env={**os.environ, "EVALKIT_HOME": str(tmp_path / "home")})
    assert out.returncode != 0
    err = [ln for ln in out.stderr.splitlines() if ln.startswith("evalkit: error")]
    assert err and "NaN or inf" in err[-1] and str(weights) in err[-1], out.stderr[-2000:]
    assert not list((res / "runs").glob("*.json")) if (res / "runs").exists() else True


def test_progress_without_a_terminal_logs_start_periodic_and_end_lines(caplog):
    with caplog.at_level(logging.INFO, logger="evalkit.progress"):
        bar = progress(total=4, desc="rollouts x", unit="step", enabled=False)
        assert isinstance(bar, LogProgress)
        bar.every_s = 0.0  # every update is due
        bar.update(2)
        bar.set_postfix(loss="0.1")
        bar.close()
        for _ in progress(range(3), desc="demo embeddings", unit="episode", enabled=False):
            pass
    lines = caplog.messages
    assert lines[0] == "rollouts x: started (4 step)"
    assert lines[1].startswith("rollouts x: 2/4 step in ") and "step/s" in lines[1] and "left" in lines[1]
    assert lines[2].startswith("rollouts x: done, 2/4 step") and "loss=0.1" in lines[2]
    assert lines[3] == "demo embeddings: started (3 episode)" and lines[4].startswith("demo embeddings: done, 3/3")


@pytest.mark.sim
def test_a_run_without_a_terminal_prints_its_phases(tmp_path, gl_backend):
    out = subprocess.run([sys.executable, "-m", "evalkit", "run", *SHRUNK, f"render.backend={gl_backend}",
                          f"results_dir={tmp_path / 'res'}"], capture_output=True, text=True, cwd=tmp_path,
                         env={**os.environ, "EVALKIT_HOME": str(tmp_path / "home")}, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    text = out.stdout + out.stderr
    for phase in ("demos metaworld/button-press-topdown", "demo embeddings button-press-topdown [top_cap2]",
                  "train", "rollouts button-press-topdown epoch 1"):
        assert f"{phase}: started" in text and f"{phase}: done" in text, (phase, text[-3000:])


def _kill_and_rerun(tmp_path: Path, gl_backend: str, iterations: int, seed: int) -> None:
    """Kill a tiny cell with SIGKILL at random moments; each rerun must end with the uninterrupted record."""
    import random
    import signal
    import time

    def cmd(res: Path) -> list[str]:
        return ["run", *SHRUNK, f"render.backend={gl_backend}", f"results_dir={res}"]

    def metrics(res: Path) -> tuple:
        (rec,) = [json.loads(p.read_text()) for p in (res / "runs").glob("*.json")]
        return rec["benchmark_id"], rec["highest"], rec["final"], rec["evaluations"]

    ref_home = tmp_path / "ref-home"
    forked_cli.start()  # the reference is timed without the zygote's own start
    t0 = time.perf_counter()
    out = forked_cli.run(cmd(tmp_path / "ref"), cwd=tmp_path, env={**os.environ, "EVALKIT_HOME": str(ref_home)})
    assert out.returncode == 0, out.stderr[-3000:]
    duration = time.perf_counter() - t0
    reference = metrics(tmp_path / "ref")
    rng = random.Random(seed)
    landed = 0
    for i in range(iterations):
        home, res = tmp_path / f"home{i}", tmp_path / f"res{i}"
        env = {**os.environ, "EVALKIT_HOME": str(home)}
        proc = forked_cli.popen(cmd(res), cwd=tmp_path, env=env)  # a session of its own
        # Kill i falls in the i-th of `iterations` equal parts of 10%-100% of the reference's duration:
        # anywhere (demos, frames, embeddings, training, the record), and early kills land for sure.
        time.sleep(rng.uniform(0.1 + 0.9 * i / iterations, 0.1 + 0.9 * (i + 1) / iterations) * duration)
        landed += proc.killpg(signal.SIGKILL)  # False if the run ended first: the rerun must then change nothing
        proc.wait(timeout=60)
        again = forked_cli.run(cmd(res), cwd=tmp_path, env=env)
        assert again.returncode == 0, again.stderr[-3000:]
        assert metrics(res) == reference, f"kill {i} changed the record"
        leftovers = [p for p in [*home.rglob("*.tmp"), *res.rglob("*.tmp")]]
        assert not leftovers, leftovers  # the killed run's temporary files are cleaned up by the rerun
    assert landed, "every run ended before its kill: nothing was tested"


@pytest.mark.sim
def test_sigkill_at_random_points_of_a_cell_then_rerun_gives_the_same_record(tmp_path, gl_backend):
    _kill_and_rerun(tmp_path, gl_backend, iterations=2, seed=0)


@pytest.mark.sim
@pytest.mark.slow
def test_many_sigkills_of_a_cell(tmp_path, gl_backend):
    _kill_and_rerun(tmp_path, gl_backend, iterations=10, seed=1)
