"""Demos recorded and re-rendered by worker processes are the same as those made in this process:
the stored files byte for byte (kept and failed attempts, execution noise, a file extended), the
frames pixel for pixel; a worker that dies is named and nothing is stored."""

from __future__ import annotations

import os
import signal
import threading

import numpy as np
import pytest

from evalkit.demo_workers import DemoFrames, DemoWorkers
from evalkit.demos import DEMO_SEED_BASE, demo_path, demo_workers, ensure_demos, load_demos
from evalkit.envs import make_suite
from evalkit.errors import EvalkitError
from evalkit.render import RenderSettings

pytestmark = pytest.mark.sim

FIELDS = ("seeds", "episode_ends", "states", "actions", "proprio", "meta")


def _stored(path) -> dict[str, bytes]:
    with np.load(path) as z:
        return {k: (z[k].dtype.str, z[k].shape, z[k].tobytes()) for k in FIELDS}


def _record(home, monkeypatch, suite, task, steps, noise, num_workers, factor=None):
    """Record in a fresh EVALKIT_HOME; ``steps``: demo counts asked for one after another (a file extended)."""
    monkeypatch.setenv("EVALKIT_HOME", str(home))
    error = None
    for n in steps:
        try:
            ensure_demos(suite, task, n, max_attempts_factor=factor, progress=False, noise=noise,
                         num_workers=num_workers)
        except EvalkitError as exc:
            error = str(exc)
    name = suite.make_expert(task).name + (f"+noise{noise:g}" if noise else "")
    return _stored(demo_path(suite, task, name)), error


@pytest.mark.parametrize("task, steps, noise, factor", [
    ("sdoor_open", [3, 9], 0.05, None),  # noisy execution, a stored file extended; attempt 8 fails
    ("sdoor_open", [2], 0.0, None),  # the noise-free expert
    ("knob1_on", [4], 0.05, 1),  # the expert gives up: 2 of 4 attempts kept, an error, the file stored
])
def test_workers_store_the_same_demo_file_as_one_process(tmp_path, monkeypatch, task, steps, noise, factor):
    suite = make_suite("franka_kitchen")
    suite.check_available()
    serial, serial_error = _record(tmp_path / "serial", monkeypatch, suite, task, steps, noise, 0, factor)
    pooled, pooled_error = _record(tmp_path / "pooled", monkeypatch, suite, task, steps, noise, 2, factor)
    assert pooled == serial  # every array, dtype and shape, byte for byte
    assert pooled_error == serial_error
    assert (serial_error is not None) == (factor is not None)
    demos = load_demos(demo_path(suite, task, suite.make_expert(task).name + (f"+noise{noise:g}" if noise else "")))
    assert demos.attempts > len(demos.episodes) or not noise  # the noisy cases have failed attempts in them


def test_one_worker_records_in_this_process(monkeypatch):
    assert demo_workers(1, 10) == 0  # a single worker would only add its start-up
    assert demo_workers(0, 10) == 0
    assert demo_workers(2, 1) == 0  # one episode left: no pool
    assert demo_workers(2, 10) == 2


def test_frames_rendered_by_workers_equal_frames_rendered_here(tmp_path, monkeypatch, gl_backend):
    monkeypatch.setenv("EVALKIT_HOME", str(tmp_path))
    suite = make_suite("metaworld")
    suite.check_available()
    task = "button-press-topdown"
    demos = ensure_demos(suite, task, 3, progress=False, num_workers=0)
    for ep in demos.episodes:  # short episodes keep the test fast
        ep.states = ep.states[:12]
    render = RenderSettings(width=48, height=48, backend=gl_backend)
    camera = suite.default_camera
    with DemoFrames(suite, task, camera, render, False, [], 0) as here:
        expected = [here(ep) for ep in demos.episodes]
    # the pool renders episodes 0 and 2 ahead; episode 1 is asked for without having been given to it
    with DemoFrames(suite, task, camera, render, False, [demos.episodes[0], demos.episodes[2]], 2) as pooled:
        assert pooled._pool is not None
        got = [pooled(ep) for ep in demos.episodes]
    for e, g in zip(expected, got):
        assert g.dtype == np.uint8 and g.shape == (12, 48, 48, 3)
        np.testing.assert_array_equal(g, e)
    assert len({g.tobytes() for g in got}) == 3  # three different episodes


def test_a_demo_worker_that_dies_is_named(tmp_path, monkeypatch):
    monkeypatch.setenv("EVALKIT_HOME", str(tmp_path))
    suite = make_suite("franka_kitchen")
    suite.check_available()
    with DemoWorkers(suite, "light_on", 2) as pool:
        pids = [proc.pid for proc, _ in pool._workers]
        answers = pool.run((("record", DEMO_SEED_BASE + i) for i in range(1000)), describe=lambda s: f"seed {s}")
        assert next(answers).seed == DEMO_SEED_BASE
        threading.Timer(0.2, os.kill, (pids[1], signal.SIGKILL)).start()
        with pytest.raises(EvalkitError, match=r"demo worker 1 \(pid \d+, franka_kitchen/light_on\) died while "
                                               r"record seed \d+ \(exit code -9\); nothing was stored"):
            for _ in answers:
                pass
    assert not any(os.path.exists(f"/proc/{pid}") and open(f"/proc/{pid}/stat").read().split()[2] != "Z"
                   for pid in pids)  # the pool stopped both workers


@pytest.mark.slow
@pytest.mark.parametrize("suite_name, task", [
    ("metaworld", "hammer"), ("adroit", "pen"), ("dmc", "reacher_easy"), ("trifinger", "move_cube"),
])
def test_every_suites_experts_record_the_same_file_with_workers(tmp_path, monkeypatch, suite_name, task):
    """The planners and scripted experts of the other suites (minutes: Adroit's and DMC's plan online)."""
    suite = make_suite(suite_name)
    suite.check_available()
    serial, _ = _record(tmp_path / "serial", monkeypatch, suite, task, [3], 0.0, 0)
    pooled, _ = _record(tmp_path / "pooled", monkeypatch, suite, task, [3], 0.0, 2)
    assert pooled == serial


def test_an_interrupted_recording_keeps_what_it_stored_and_goes_on_from_there(tmp_path, monkeypatch):
    import evalkit.demos as demos_mod

    monkeypatch.setenv("EVALKIT_HOME", str(tmp_path / "stopped"))
    monkeypatch.setattr(demos_mod, "SAVE_EVERY_S", 0.0)  # store after every attempt
    suite = make_suite("franka_kitchen")
    suite.check_available()
    real, calls = demos_mod.record_episode, []

    def stopping(*args, **kwargs):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt  # a kill during the third episode
        return real(*args, **kwargs)

    monkeypatch.setattr(demos_mod, "record_episode", stopping)
    with pytest.raises(KeyboardInterrupt):
        ensure_demos(suite, "sdoor_open", 4, progress=False, num_workers=0)
    path = demo_path(suite, "sdoor_open", suite.make_expert("sdoor_open").name)
    assert len(load_demos(path).episodes) == 2  # the two finished episodes are on disk
    monkeypatch.setattr(demos_mod, "record_episode", real)
    resumed, _ = _record(tmp_path / "stopped", monkeypatch, suite, "sdoor_open", [4], 0.0, 0)
    straight, _ = _record(tmp_path / "straight", monkeypatch, suite, "sdoor_open", [4], 0.0, 0)
    assert resumed == straight


def test_workers_die_with_a_killed_main_process(tmp_path):
    """SIGKILL of the main process (nothing of it runs to clean up) stops its demo workers too, even in the
    middle of an episode (Adroit pen's planner: about a minute of work each, which a worker would
    otherwise finish before it finds the pipe closed)."""
    import subprocess
    import sys
    import time

    script = (
        "import sys, time\n"
        "from evalkit.demo_workers import DemoWorkers\n"
        "from evalkit.envs import make_suite\n"
        "pool = DemoWorkers(make_suite('adroit'), 'pen', 2)\n"
        "for i, (p, conn) in enumerate(pool._workers):\n"
        "    conn.send(('record', 1_000_000 + i))\n"
        "time.sleep(1)\n"
        "print(' '.join(str(p.pid) for p, _ in pool._workers), flush=True)\n"
        "time.sleep(600)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True,
                            env={**os.environ, "EVALKIT_HOME": str(tmp_path)})
    pids = [int(p) for p in proc.stdout.readline().split()]
    assert len(pids) == 2
    proc.kill()
    proc.wait()

    def alive(pid: int) -> bool:
        try:
            return open(f"/proc/{pid}/stat").read().split()[2] != "Z"
        except FileNotFoundError:
            return False

    deadline = time.time() + 10
    while any(alive(p) for p in pids) and time.time() < deadline:
        time.sleep(0.1)
    assert not any(alive(p) for p in pids)
