"""Seed sweeps: ``seeds=protocol``, crash clean-up, shared caches, and resume after SIGKILL."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest
from omegaconf import OmegaConf

from evalkit.errors import EvalkitError
from evalkit.sweep import clean_stale_tmp, expand_seeds, protocol_seeds, seed_skipped
from sweep_helpers import SHRUNK, load, records, run_evalkit, shared_home, start_evalkit


def _seed_arg(argv: list[str]) -> str:
    (tok,) = [t for t in argv if t.startswith("seed=")]
    return tok


def test_seeds_protocol_expands_to_the_protocols_list():
    from evalkit.arguments import register_configs

    register_configs()
    argv = expand_seeds(["backbone=tiny_test", "protocol=paper", "seeds=protocol"])
    assert argv[0] == "-m" and _seed_arg(argv) == "seed=12345,23451,34512,45123,51234"  # CortexBench: RSP's 5
    assert "seeds=protocol" in argv  # kept: each job checks its own protocol's list
    assert _seed_arg(expand_seeds(["-m", "protocol=quick", "seeds=protocol"])) == "seed=0,1000,2000"
    assert _seed_arg(expand_seeds(["protocol=paper,quick", "seeds=protocol"])) == \
        "seed=12345,23451,34512,45123,51234,0,1000,2000"  # the union; each job skips the other protocol's
    assert _seed_arg(expand_seeds(["seeds=protocol", "protocol.seeds=[7,8]"])) == "seed=7,8"
    assert expand_seeds(["backbone=tiny_test"]) == ["backbone=tiny_test"]
    with pytest.raises(EvalkitError, match="either seeds=protocol or seed="):
        expand_seeds(["seeds=protocol", "seed=1"])
    with pytest.raises(EvalkitError, match="seeds= takes 'protocol'"):
        expand_seeds(["seeds=3"])


def test_suite_section_seeds_win_and_other_seeds_are_skipped():
    protocol = OmegaConf.create({"name": "paper", "seeds": [0, 1, 2, 3, 4]})
    kitchen = OmegaConf.create({"name": "franka_kitchen", "protocols": {"paper": {"seeds": [0, 1, 2, 3]}}})
    assert protocol_seeds(protocol, kitchen) == [0, 1, 2, 3]
    assert protocol_seeds(protocol, OmegaConf.create({"name": "metaworld", "protocols": {}})) == [0, 1, 2, 3, 4]
    assert protocol_seeds(protocol, kitchen, ["seeds=[5]"]) == [5]
    cfg = OmegaConf.create({"seeds": "protocol", "seed": 4, "protocol": protocol, "suite": kitchen})
    assert "not among franka_kitchen's paper protocol seeds [0, 1, 2, 3]" in seed_skipped(cfg)
    cfg.seed = 3
    assert seed_skipped(cfg) is None
    cfg.seeds = None
    cfg.seed = 4
    assert seed_skipped(cfg) is None  # an explicit seed= sweep runs every seed asked for
    with pytest.raises(EvalkitError, match="names no seeds"):
        protocol_seeds(OmegaConf.create({"name": "x"}), None)


def test_clean_stale_tmp_removes_only_orphans(tmp_path):
    import fcntl
    import subprocess
    import sys

    from evalkit.fileio import host_tag

    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()  # a writer that has exited: its pid is free
    orphan = tmp_path / "runs" / f".evalkit-tmp-{gone.pid}@{host_tag()}+abc+a.json.tmp"
    held = tmp_path / "deep" / "er" / ".evalkit-tmp-1@other-host+def+b.npy.tmp"
    young = tmp_path / f".evalkit-tmp-{gone.pid}@{host_tag()}+ghi+c.npy.tmp"
    for p in (orphan, held, young):
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(b"partial")
    old = time.time() - 60
    os.utime(orphan, (old, old))
    os.utime(held, (old, old))
    with open(held, "rb") as f:  # a live writer holds its temporary file locked
        fcntl.flock(f.fileno(), fcntl.LOCK_EX)
        removed = clean_stale_tmp([tmp_path])
    assert removed == [orphan] and not orphan.exists() and held.exists() and young.exists()


WORKER = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    import numpy as np
    from evalkit.backbones import create_backbone
    from evalkit.cache import EmbeddingCache
    from evalkit.demos import Episode
    from evalkit.render import RenderSettings

    class Suite:
        name = "stub"
        def benchmark_tag(self):
            return "stub-1"

    root, counter = Path(sys.argv[1]), Path(sys.argv[2])
    ep = Episode(7, np.zeros((6, 3)), np.zeros((6, 2), np.float32), np.zeros((6, 1), np.float32))

    arrivals = counter.with_name("arrived.txt")

    def frames():
        with open(counter, "a") as f:
            f.write("computed\\n")
        deadline = time.time() + 120  # hold the entry until the other worker has asked for it too
        while arrivals.read_text().count("arrived") < 2 and time.time() < deadline:
            time.sleep(0.02)
        time.sleep(0.3)  # it is now waiting on the entry's lock
        with open(counter, "a") as f:
            f.write(f"done {arrivals.read_text().count('arrived')}\\n")
        return np.random.default_rng(0).integers(0, 255, (6, 32, 32, 3), dtype=np.uint8)

    cache = EmbeddingCache(root)
    with open(arrivals, "a") as f:
        f.write("arrived\\n")
    emb = cache.get_or_compute(create_backbone("tiny_test"), Suite(), "t", "c", RenderSettings(), ep, frames)
    print(f"{emb.shape} {float(emb.sum()):.6f} hits={cache.stats.hits}")
""")


def test_parallel_workers_share_the_embedding_cache(tmp_path):
    script = tmp_path / "worker.py"
    script.write_text(WORKER)
    counter = tmp_path / "count.txt"
    procs = [subprocess.Popen([sys.executable, str(script), str(tmp_path / "cache"), str(counter)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    outs = [p.communicate(timeout=300) for p in procs]
    for p, (out, err) in zip(procs, outs):
        assert p.returncode == 0, err[-2000:]
    log = counter.read_text()
    assert log.count("computed") == 1  # one worker computed, the other waited and read
    assert "done 2" in log  # the other had asked for the entry before it was written: they overlapped
    lines = sorted(o.strip() for o, _ in outs)
    assert lines[0].split()[:2] == lines[1].split()[:2] and {ln.split()[-1] for ln in lines} == {"hits=0", "hits=1"}
    assert not list((tmp_path / "cache").rglob("*.tmp"))


@pytest.mark.sim
def test_sweep_resumes_after_sigkill(tmp_path, tmp_path_factory, gl_backend):
    home = shared_home(tmp_path_factory)
    res = tmp_path / "res"
    args = ["run", "-m", *SHRUNK, "seed=0,1", f"results_dir={res}"]
    proc = start_evalkit(*args, home=home, cwd=tmp_path)
    running = res / "runs" / ".running"
    try:
        deadline = time.time() + 400  # the second cell has started (its marker is there): stop, then kill
        while not (running.is_dir() and list(running.glob("*seed1__*.json"))) and time.time() < deadline \
                and proc.poll() is None:
            time.sleep(0.01)
        proc.killpg(signal.SIGSTOP)
        assert list(running.glob("*seed1__*.json")), "the second cell never started"
        proc.killpg(signal.SIGKILL)  # the sweep dies while it runs the second cell
    finally:
        if proc.poll() is None:
            proc.killpg(signal.SIGKILL)
        proc.wait(timeout=60)
    (first,) = records(res)
    first_bytes = first.read_bytes()
    assert load(first)["cell"]["seed"] == 0

    again = run_evalkit(*args[:], home=home, cwd=tmp_path)
    assert again.returncode == 0, again.stderr[-3000:]
    assert "seed 0 quick: " in again.stdout and "(reused record)" in again.stdout
    recs = records(res)
    assert len(recs) == 2 and first in recs and first.read_bytes() == first_bytes  # kept, not redone
    cells = sorted((load(p)["cell"]["seed"], load(p)["cell"]["backbone"], load(p)["cell"]["task"]) for p in recs)
    assert cells == [(0, "tiny_test", "button-press-topdown"), (1, "tiny_test", "button-press-topdown")]
    for p in recs:
        rec = load(p)
        assert rec["evaluations"] and rec["highest"]["success"] >= rec["final"]["success"]
    assert not list(res.rglob("*.tmp")) and not list(home.rglob("*.tmp"))

    third = run_evalkit(*args, home=home, cwd=tmp_path)  # a finished sweep started again does nothing new
    assert third.returncode == 0 and third.stdout.count("(reused record)") == 2
    assert len(records(res)) == 2
