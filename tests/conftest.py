"""Shared pytest helpers: a headless GL default and a skip for tests that need GL.

``MUJOCO_GL`` must be set before anything imports MuJoCo, so it is set here, at the top of
the first module pytest imports (``setdefault``: a backend chosen by the caller wins).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

# Test processes run side by side (pytest-xdist, `-n` in pyproject.toml). Each then computes with
# its share of the cores, and so do the evalkit processes it starts (they inherit the variables):
# more BLAS/OpenMP threads than cores spin against each other and run many times slower, and Mesa's
# llvmpipe (LP_NUM_THREADS) renders with a thread per core by default (the pixels do not depend on it).
if os.environ.get("PYTEST_XDIST_WORKER_COUNT") and "OMP_NUM_THREADS" not in os.environ:
    _share = max(1, (len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1)
                 // int(os.environ["PYTEST_XDIST_WORKER_COUNT"]))
    os.environ["OMP_NUM_THREADS"] = str(_share)
    os.environ.setdefault("LP_NUM_THREADS", str(_share))
    if "torch" in __import__("sys").modules:  # already imported: its pool is sized already
        __import__("torch").set_num_threads(_share)

import pytest  # noqa: E402


@pytest.fixture(scope="session", autouse=True)
def _subprocess_tmpdir(tmp_path_factory):
    """The processes the tests start keep their temporary files under the session's base temp,
    not the machine's ``/tmp``: some are killed on purpose (the SIGKILL tests), and a killed
    process leaves behind what its libraries made at import (wandb, which timm imports, makes two
    temporary directories)."""
    old = os.environ.get("TMPDIR")
    os.environ["TMPDIR"] = str(tmp_path_factory.mktemp("subprocess-tmp"))
    yield
    if old is None:
        os.environ.pop("TMPDIR", None)
    else:
        os.environ["TMPDIR"] = old


@pytest.fixture(scope="session")
def gl_backend() -> str:
    """The working GL backend (``MUJOCO_GL``); skips the test if it cannot render."""
    from evalkit.errors import GLBackendError
    from evalkit.render import RenderSettings, check_gl

    backend = os.environ.get("MUJOCO_GL", "egl")
    try:
        check_gl(RenderSettings(backend=backend))
    except GLBackendError as exc:
        pytest.skip(f"headless rendering unavailable: {exc}")
    return backend


@pytest.fixture
def suite_env():
    """``suite_env(suite, task, render)``: ``suite.make_env(task, render)``, closed after the test."""
    envs = []

    def _make(suite, task: str, render=None):
        env = suite.make_env(task, render)
        envs.append(env)
        return env

    yield _make
    for env in envs:
        env.close()


@pytest.fixture
def server(tmp_path):
    """A real HTTP server on 127.0.0.1 serving ``tmp_path/served``; yields (folder, base URL).

    It normalises ``..`` in request paths, as a hub could not be trusted to.
    """
    import functools
    import threading
    from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer

    class QuietHandler(SimpleHTTPRequestHandler):
        def log_message(self, *args):  # keep pytest output clean
            pass

    served = tmp_path / "served"
    served.mkdir()
    srv = ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(QuietHandler, directory=str(served)))
    thread = threading.Thread(target=srv.serve_forever, kwargs={"poll_interval": 0.02}, daemon=True)  # quick shutdown
    thread.start()
    try:
        yield served, f"http://127.0.0.1:{srv.server_address[1]}"
    finally:
        srv.shutdown()
        srv.server_close()
        thread.join(timeout=5)
