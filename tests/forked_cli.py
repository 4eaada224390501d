"""``python -m evalkit ...`` for the tests, in a fresh process that starts with torch, timm and
Hydra already imported.

A command started with :func:`run` or :func:`popen` is a process of its own, as a subprocess
is: it has its own working directory, environment, session (process group), standard output
and error, exit code, and its own children. It is forked from a *zygote*, one per test process:
an interpreter that has imported the third-party libraries every run imports (torch, timm,
Hydra: 4-5 s of CPU a process on the 2-core machine the suite is timed on) and nothing else. No
evalkit module and no simulator is imported before the fork, so what reads the environment at
import (``MUJOCO_GL``, ``EVALKIT_HOME``, ``PYTHONPATH`` for plug-ins) reads the command's own.
What the preloaded libraries size at import from the zygote's environment (the test process's)
are their thread pools; torch's is set again from the command's ``OMP_NUM_THREADS``.

The child then runs ``evalkit.cli.main`` as ``python -m evalkit`` would: ``sys.argv``, the
``__main__`` module (``evalkit.__main__``, which spawned workers re-import), the temporary
directory, the signal dispositions, and at its end the wait for its threads and the ``atexit``
functions. Tests of what a fresh interpreter imports, of the installed script, of a plug-in
installed as a user installs it, and one plain run (``test_entries``) start real subprocesses.
"""

from __future__ import annotations

import atexit
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

PRELOAD = ("torch", "torch.optim", "timm", "hydra", "omegaconf", "numpy", "yaml")
"""Imported by the zygote before any fork: libraries that read nothing of a command's environment
at import. Simulators (``MUJOCO_GL``) and evalkit itself are imported by each command."""


class ForkedProcess:
    """A forked command, with the parts of :class:`subprocess.Popen` the tests use."""

    def __init__(self, pid: int, out: Path, err: Path, rc: Path):
        self.pid, self._out, self._err, self._rc = pid, out, err, rc
        self.returncode: int | None = None

    def poll(self) -> int | None:
        if self.returncode is None:
            # The child writes its exit code as its last act, then exits; without one it was killed
            # by a signal (reported as -9, whichever it was).
            if self._rc.exists():
                end = time.monotonic() + 5  # os._exit follows at once (a reused pid is not waited on)
                while _alive(self.pid) and time.monotonic() < end:
                    time.sleep(0.005)
                self.returncode = int(self._rc.read_text())
            elif not _alive(self.pid):
                self.returncode = int(self._rc.read_text()) if self._rc.exists() else -9
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        end = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            if end is not None and time.monotonic() > end:
                raise subprocess.TimeoutExpired(["evalkit"], timeout)
            time.sleep(0.02)
        return self.returncode

    def killpg(self, sig: int = signal.SIGKILL) -> bool:
        """Send ``sig`` to the command's process group, as ``os.killpg(proc.pid, sig)``; False when
        the command had ended already. (A subprocess that ended stays a zombie until it is waited
        on, so killpg on it succeeds; a forked command is reaped by the zygote at once.)"""
        try:
            os.killpg(self.pid, sig)
        except ProcessLookupError:
            if self.poll() is None:
                raise
            return False
        return True

    def outputs(self) -> tuple[str, str]:
        """What the command wrote to its standard output and error so far."""
        return self._out.read_text(errors="replace"), self._err.read_text(errors="replace")

    def communicate(self, timeout: float | None = None) -> tuple[str, str]:
        """Wait for the command to end; its standard output and error."""
        self.wait(timeout)
        return self.outputs()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


_LOCK = threading.Lock()
_ZYGOTE: subprocess.Popen | None = None


def _zygote() -> subprocess.Popen:
    global _ZYGOTE
    if _ZYGOTE is None or _ZYGOTE.poll() is not None:
        _ZYGOTE = subprocess.Popen([sys.executable, __file__], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                   text=True, env={**os.environ, "PYTHONPATH": ""}, cwd="/")
        assert _ZYGOTE.stdout.readline().strip() == "ready"
    return _ZYGOTE


def start() -> None:
    """Start this test process's zygote now (a few seconds of imports, once), so that a command
    timed after it is timed alone."""
    with _LOCK:
        _zygote()


def popen(args: list[str], *, cwd: str | os.PathLike, env: dict[str, str],
          outputs: str | os.PathLike | None = None) -> ForkedProcess:
    """Start ``python -m evalkit *args`` in a new session (as ``start_new_session=True``); its
    stdout, stderr and exit code go to files named after ``outputs`` (default: a new temporary
    folder, removed when the test process exits)."""
    if outputs is None:
        folder = tempfile.mkdtemp(prefix="forked-cli-")
        atexit.register(shutil.rmtree, folder, ignore_errors=True)  # read until the test ends; then gone
        outputs = Path(folder) / "cmd"
    base = Path(outputs)
    out, err, rc = (base.with_name(base.name + ext) for ext in (".stdout", ".stderr", ".rc"))
    rc.unlink(missing_ok=True)
    request = {"args": [str(a) for a in args], "cwd": str(cwd), "env": dict(env), "stdout": str(out),
               "stderr": str(err), "rc": str(rc)}
    with _LOCK:
        z = _zygote()
        z.stdin.write(json.dumps(request) + "\n")
        z.stdin.flush()
        pid = int(z.stdout.readline())
    return ForkedProcess(pid, out, err, rc)


def run(args: list[str], *, cwd: str | os.PathLike, env: dict[str, str], timeout: float = 600
        ) -> subprocess.CompletedProcess:
    """Like ``subprocess.run([sys.executable, "-m", "evalkit", *args], capture_output=True, text=True)``."""
    with tempfile.TemporaryDirectory(prefix="forked-cli-") as d:
        proc = popen(args, cwd=cwd, env=env, outputs=Path(d) / "cmd")
        try:
            code = proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.killpg(signal.SIGKILL)
            raise
        stdout, stderr = proc.outputs()
    return subprocess.CompletedProcess(["evalkit", *args], code, stdout, stderr)


# ---- the zygote ------------------------------------------------------------------------------


def _child(req: dict, started: int) -> None:
    """In the forked process: become ``python -m evalkit <args>`` and never return."""
    import importlib

    signal.signal(signal.SIGCHLD, signal.SIG_DFL)  # the zygote ignores it to reap its children
    os.setsid()
    os.write(started, b"1")  # its session exists: the caller may signal the group from now on
    os.close(started)
    null = os.open(os.devnull, os.O_RDONLY)
    os.dup2(null, 0)
    for fd, path in ((1, req["stdout"]), (2, req["stderr"])):
        f = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        os.dup2(f, fd)
        os.close(f)
    sys.stdin = open(0, closefd=False)  # noqa: SIM115
    os.chdir(req["cwd"])
    os.environ.clear()
    os.environ.update(req["env"])
    tempfile.tempdir = None  # TMPDIR is the command's
    import torch  # its threads were sized at import, from the zygote's OMP_NUM_THREADS

    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS") or len(os.sched_getaffinity(0))))
    extra = [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]
    sys.path[:0] = [os.getcwd(), *(os.path.abspath(p) for p in extra)]  # as `python -m` puts them
    main_mod = importlib.import_module("evalkit.__main__")
    sys.modules["__main__"] = main_mod
    sys.argv = [main_mod.__file__, *req["args"]]
    code = 1
    try:
        code = main_mod.main()
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
        if not isinstance(exc.code, (int, type(None))):
            print(exc.code, file=sys.stderr)
    except BaseException:  # noqa: BLE001 - as the interpreter does: the traceback, exit code 1
        import traceback

        traceback.print_exc()
        code = 1
    finally:
        try:  # what the interpreter's finalisation does: join threads (and their atexit hooks), then atexit
            threading._shutdown()
            atexit._run_exitfuncs()
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            Path(req["rc"] + ".part").write_text(str(code or 0))
            os.rename(req["rc"] + ".part", req["rc"])  # whole, or not there
            os._exit(code or 0)


def _serve() -> None:
    import importlib

    for name in PRELOAD:
        importlib.import_module(name)
    signal.signal(signal.SIGCHLD, signal.SIG_IGN)  # children are reaped by the kernel
    print("ready", flush=True)
    for line in sys.stdin:
        req = json.loads(line)
        r, w = os.pipe()
        pid = os.fork()
        if pid == 0:
            os.close(r)
            _child(req, w)
        os.close(w)
        os.read(r, 1)
        os.close(r)
        print(pid, flush=True)


if __name__ == "__main__":
    sys.path.pop(0)  # this file's folder: the commands import what an installed evalkit sees
    _serve()
