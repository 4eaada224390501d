"""Fault injection for evalkit's writers: a full disk (a file-size limit) and SIGKILL at random points.

Each fault runs in a subprocess, so the test process keeps its limits and survives.
"""

from __future__ import annotations

import functools
import json
import os
import random
import signal
import subprocess
import sys
import textwrap
import threading
import time
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}


def _python(code: str, *args: str, fsize: int | None = None, timeout: float = 60) -> subprocess.CompletedProcess:
    """Run ``code`` in a fresh interpreter, with a file-size limit of ``fsize`` bytes (a full disk) if given."""
    def limit():
        if fsize is not None:
            import resource

            resource.setrlimit(resource.RLIMIT_FSIZE, (fsize, fsize))

    return subprocess.run([sys.executable, "-c", textwrap.dedent(code), *args], capture_output=True, text=True,
                          timeout=timeout, preexec_fn=limit, env=ENV)


def _evalkit_tmp(folder: Path) -> list[Path]:
    return sorted(p for p in folder.rglob(".evalkit-tmp-*"))


# ---- disk full ------------------------------------------------------------------------------------


def test_disk_full_gives_a_named_error_and_leaves_no_partial_entry(tmp_path):
    import numpy as np

    from evalkit.fileio import atomic_save_npy, atomic_write_json

    record, entry = tmp_path / "runs" / "r.json", tmp_path / "emb" / "e.npy"
    atomic_write_json(record, {"v": "old"})
    atomic_save_npy(entry, np.zeros(4, np.float32))
    p = _python("""
        import sys
        import numpy as np
        from evalkit.fileio import WriteError, atomic_save_npy, atomic_write_json
        record, entry, new = sys.argv[1:]
        for write in (lambda: atomic_write_json(record, {"v": "x" * 200_000}),
                      lambda: atomic_save_npy(entry, np.ones((256, 256), np.float32)),
                      lambda: atomic_save_npy(new, np.ones((256, 256), np.float32))):
            try:
                write()
            except WriteError as exc:  # an EvalkitError: the CLI prints it in one line
                print(exc)
            else:
                raise SystemExit("the write passed the file-size limit")
    """, str(record), str(entry), str(tmp_path / "emb" / "new.npy"), fsize=64 * 1024)
    assert p.returncode == 0, p.stderr
    lines = p.stdout.strip().splitlines()
    assert len(lines) == 3, p.stdout
    for line, path in zip(lines, (record, entry, tmp_path / "emb" / "new.npy")):
        assert line.startswith(f"cannot write {path}: the file size limit is exceeded; nothing was written"), line
    assert json.loads(record.read_text()) == {"v": "old"}  # the old complete versions are untouched
    assert np.load(entry).tolist() == [0.0] * 4
    assert not (tmp_path / "emb" / "new.npy").exists() and _evalkit_tmp(tmp_path) == []


class _QuietHandler(SimpleHTTPRequestHandler):
    def log_message(self, *args):
        pass


def test_disk_full_during_a_download_is_a_write_error_not_unreachable(tmp_path):
    served = tmp_path / "served"
    served.mkdir()
    (served / "big.pth").write_bytes(os.urandom(300_000))
    srv = ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(_QuietHandler, directory=str(served)))
    thread = threading.Thread(target=srv.serve_forever, kwargs={"poll_interval": 0.02}, daemon=True)  # quick shutdown
    thread.start()
    try:
        url = f"http://127.0.0.1:{srv.server_address[1]}/big.pth"
        home = tmp_path / "home"
        p = _python("""
            import os, sys
            os.environ["EVALKIT_HOME"] = sys.argv[2]
            os.environ.pop("EVALKIT_OFFLINE", None)
            from evalkit.backbones.sources import local_path, resolve_weights
            from evalkit.fileio import WriteError
            try:
                resolve_weights(sys.argv[1])
            except WriteError as exc:
                print(exc)
            print(local_path(sys.argv[1]))
        """, url, str(home), fsize=100_000)
    finally:
        srv.shutdown()
        srv.server_close()
        thread.join(timeout=5)
    assert p.returncode == 0, p.stderr
    msg, dest = p.stdout.strip().splitlines()
    assert msg.startswith(f"cannot write {dest}: the file size limit is exceeded"), msg  # before: "unreachable"
    assert not Path(dest).exists() and _evalkit_tmp(home) == [] and not list(home.rglob("*.part"))


# ---- SIGKILL of a writer ---------------------------------------------------------------------------

WRITER = """
    import hashlib, os, random, sys
    import numpy as np
    from evalkit.fileio import atomic_save_npy, atomic_write_json
    folder = sys.argv[1]
    start = int(sys.argv[2])
    rng = random.Random(os.getpid())
    i = start
    while True:
        i += 1
        payload = "%d:" % i + "x" * rng.randrange(1, 3_000_000)
        atomic_write_json(f"{folder}/record.json",
                          {"i": i, "sha": hashlib.sha256(payload.encode()).hexdigest(), "payload": payload})
        atomic_save_npy(f"{folder}/entry.npy", np.full(rng.randrange(1, 500_000), i, np.int64))
        if i == start + 1:
            open(f"{folder}/started", "w").close()
"""


def _check_complete(folder: Path, last: int) -> int:
    """Both files are complete versions, no older than the last seen; returns the record's counter."""
    import hashlib

    import numpy as np

    rec = json.loads((folder / "record.json").read_text())  # a partial file would not parse
    assert hashlib.sha256(rec["payload"].encode()).hexdigest() == rec["sha"]
    assert rec["payload"].startswith(f"{rec['i']}:") and rec["i"] >= last
    arr = np.load(folder / "entry.npy")
    assert arr.size >= 1 and (arr == arr[0]).all() and arr[0] >= last - 1
    return int(rec["i"])


def _kill_loop(tmp_path: Path, kills: int, seed: int) -> int:
    from evalkit.fileio import atomic_save_npy, atomic_write_json, host_tag
    from evalkit.sweep import clean_stale_tmp

    import numpy as np

    folder = tmp_path / "cache"
    folder.mkdir()
    atomic_write_json(folder / "record.json", {"i": 0, "sha": __import__("hashlib").sha256(b"0:").hexdigest(),
                                               "payload": "0:"})
    atomic_save_npy(folder / "entry.npy", np.zeros(1, np.int64))
    users = [folder / ".thesis.tmp", folder / ".record.json.x1y2.tmp", folder / "notes.tmp"]
    for u in users:
        u.write_text("the user's")
        os.utime(u, (time.time() - 3600,) * 2)
    rng = random.Random(seed)
    last, orphans_seen = 0, 0
    for _ in range(kills):
        started = folder / "started"
        started.unlink(missing_ok=True)
        proc = subprocess.Popen([sys.executable, "-c", textwrap.dedent(WRITER), str(folder), str(last)], env=ENV)
        deadline = time.time() + 60
        while not started.exists() and proc.poll() is None and time.time() < deadline:
            time.sleep(0.01)
        assert proc.poll() is None, "the writer died by itself"
        time.sleep(rng.uniform(0.0, 0.4))  # a random point of the write loop
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        last = _check_complete(folder, last)
        orphans = _evalkit_tmp(folder)
        assert all(f"-{proc.pid}@{host_tag()}+" in p.name for p in orphans), orphans  # only the killed writer's
        orphans_seen += len(orphans)
        removed = clean_stale_tmp([folder], min_age_s=0.0)
        assert sorted(removed) == orphans and _evalkit_tmp(folder) == []
        assert all(u.read_text() == "the user's" for u in users)
    assert last > 0
    return orphans_seen


def test_sigkill_of_a_writer_leaves_old_or_new_complete_files(tmp_path):
    _kill_loop(tmp_path, kills=6, seed=0)


@pytest.mark.slow
def test_sigkill_of_a_writer_many_times(tmp_path):
    assert _kill_loop(tmp_path, kills=60, seed=1) > 0  # some kills landed mid-write and left an orphan


def test_a_live_writers_tmp_file_is_not_removed(tmp_path):
    """clean_stale_tmp, run while a writer is in the middle of a write, leaves its file alone."""
    from evalkit.sweep import clean_stale_tmp

    proc = subprocess.Popen([sys.executable, "-c", textwrap.dedent("""
        import sys, time
        from pathlib import Path
        from evalkit import fileio
        real = fileio.os.replace
        def slow_replace(src, dst):
            Path(sys.argv[1], "writing").touch()
            time.sleep(30)
            return real(src, dst)
        fileio.os.replace = slow_replace
        fileio.atomic_write_bytes(Path(sys.argv[1], "entry.bin"), b"x" * 1000)
    """), str(tmp_path)], env=ENV)
    try:
        deadline = time.time() + 60
        while not (tmp_path / "writing").exists() and time.time() < deadline:
            time.sleep(0.01)
        tmps = _evalkit_tmp(tmp_path)
        assert len(tmps) == 1
        old = time.time() - 3600
        os.utime(tmps[0], (old, old))
        assert clean_stale_tmp([tmp_path], min_age_s=0.0) == [] and tmps[0].exists()
    finally:
        proc.kill()
        proc.wait()
    assert clean_stale_tmp([tmp_path], min_age_s=0.0) == tmps  # now its writer is gone
