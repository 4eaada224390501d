"""A rollout worker process (:class:`evalkit.workers.WorkerEnvs` starts them): it builds its share of
the environments and answers the main process's commands (``reset``, ``goal``, ``step``, ``times``,
``close``), writing each frame it renders into the shared memory; and :func:`read_inputs`, what is
read of an environment after each reset and step, here and in :class:`evalkit.workers.LocalEnvs`.
"""

from __future__ import annotations

import os
import time
import traceback
from contextlib import contextmanager
from typing import Any, Iterable, Iterator

import numpy as np

from evalkit.envs.base import StepResult, TaskEnv
from evalkit.render import RenderSettings


_WORKER_PEAK_KIB = 0
"""The largest peak resident size (KiB) seen of this process's worker processes so far."""


def note_worker_peak(pid: int) -> None:
    """Keep worker ``pid``'s peak resident size (``VmHWM`` in ``/proc/<pid>/status``), read by its
    pool just before the worker is told to stop (Linux; elsewhere nothing is kept)."""
    global _WORKER_PEAK_KIB
    try:
        with open(f"/proc/{int(pid)}/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    _WORKER_PEAK_KIB = max(_WORKER_PEAK_KIB, int(line.split()[1]))
                    return
    except (OSError, ValueError):
        return


def stop_workers(workers: Iterable[tuple[Any, Any]], wait_s: float) -> None:
    """Stop pool workers, each a ``(process, connection)``: note its memory peak, ask it to close,
    wait up to ``wait_s`` seconds, kill one still running (busy with a job nobody waits for), and
    close the connections."""
    workers = list(workers)
    for proc, conn in workers:
        note_worker_peak(proc.pid)  # the record's memory figures
        try:
            if proc.is_alive():
                conn.send(("close", None))
        except (BrokenPipeError, OSError):
            pass
    for proc, conn in workers:
        proc.join(wait_s)
        if proc.is_alive():
            proc.kill()
            proc.join(5)
        conn.close()


@contextmanager
def gl_threads_for(num_workers: int) -> Iterator[None]:
    """Start worker processes inside this block: each gets ``cores // num_workers`` (at least 1)
    threads of Mesa's llvmpipe rasteriser (``LP_NUM_THREADS``, read when a process makes its first
    GL context; a value the user set is kept).

    One worker per core, each with llvmpipe's default of a thread per core, puts more render
    threads than cores on the machine; the frames are the same bit for bit either way.
    """
    from evalkit.workers import usable_cores  # here: evalkit.workers imports this module

    if "LP_NUM_THREADS" in os.environ:
        yield
        return
    os.environ["LP_NUM_THREADS"] = str(max(1, usable_cores() // max(1, num_workers)))
    try:
        yield  # a spawned process takes the environment at its start
    finally:
        os.environ.pop("LP_NUM_THREADS", None)


def worker_peak_rss_mib() -> float:
    """The largest peak resident size (MiB) of this process's rollout and demo workers so far (0: none)."""
    return round(_WORKER_PEAK_KIB / 1024, 1)


def read_inputs(env: TaskEnv, camera: str | None, proprio: bool
                ) -> tuple[np.ndarray | None, np.ndarray | None, np.ndarray | None]:
    """(frame, observation, proprioception) of ``env`` now; ``camera=None``: the observation instead of a frame."""
    frame = env.render(camera) if camera is not None else None
    obs = None if camera is not None else np.asarray(env.observation(), dtype=np.float64)
    return frame, obs, (env.proprio() if proprio else None)


def worker_main(conn: Any, suite_name: str, task: str, render: RenderSettings, camera: str | None,
                 proprio: bool, indices: list[int], shm_name: str | None, frame_shape: tuple[int, ...]) -> None:
    """A worker: build the environments ``indices``, then answer the main process's commands."""
    die_with_parent()
    from multiprocessing import shared_memory

    shm = None
    try:
        from evalkit.api import quiet_unused_notices
        from evalkit.envs import make_suite

        quiet_unused_notices([suite_name])  # as the main process: no other suite's import-time notice
        suite = make_suite(suite_name)
        envs = {j: suite.make_env(task, render=render) for j in indices}
        frames = None
        if shm_name is not None:
            shm = shared_memory.SharedMemory(name=shm_name)
            frames = np.ndarray(frame_shape, dtype=np.uint8, buffer=shm.buf)
        conn.send(("ready", os.getpid()))
        _WorkerServer(envs, camera, proprio, frames).serve(conn)
        for env in envs.values():
            env.close()
    except (EOFError, KeyboardInterrupt):  # the main process went away
        pass
    except BaseException as exc:  # every failure goes back to the main process as one line
        send_failure(conn, exc)
    finally:
        if shm is not None:
            shm.close()


class _WorkerServer:
    """A worker's environments (``envs`` by index; ``camera``, ``proprio`` as :class:`LocalEnvs`) and its
    answers to the main process's commands; a read writes environment ``j``'s frame to ``frames[j]``
    (the shared memory, ``uint8 [num_envs, H, W, 3]``; ``None`` without a camera)."""

    def __init__(self, envs: dict[int, TaskEnv], camera: str | None, proprio: bool, frames: np.ndarray | None):
        self.envs, self.camera, self.proprio, self.frames = envs, camera, proprio, frames
        self.times = {"sim": 0.0, "render": 0.0}

    def serve(self, conn: Any) -> None:
        """Answer ``reset``, ``goal``, ``step`` and ``times`` until ``close``."""
        while True:
            cmd, arg = conn.recv()
            if cmd == "close":
                break
            if cmd == "reset":  # {j: seed}
                conn.send(("ok", self.reset(arg)))
            elif cmd == "goal":  # [j]
                conn.send(("ok", {j: self.envs[j].goal_frame(self.camera) for j in arg}))
            elif cmd == "step":  # ({j: action}, more, stop_on_done)
                actions, more, stop_on_done = arg
                conn.send(("ok", self.step(actions, more, stop_on_done)))
            elif cmd == "times":
                conn.send(("ok", dict(self.times)))

    def read(self, j: int) -> tuple[Any, Any]:
        """Environment ``j``'s (observation, proprioception); its frame goes to the shared memory."""
        t0 = time.perf_counter()
        frame, obs, prop = read_inputs(self.envs[j], self.camera, self.proprio)
        if frame is not None:
            self.frames[j] = frame
        self.times["render"] += time.perf_counter() - t0
        return obs, prop

    def reset(self, seeds: dict[int, int]) -> dict[int, tuple[Any, Any]]:
        """Reset environment ``j`` to ``seeds[j]``, then read the first inputs of each."""
        t0 = time.perf_counter()
        for j, seed in seeds.items():
            self.envs[j].reset(seed)
        self.times["sim"] += time.perf_counter() - t0
        return {j: self.read(j) for j in seeds}

    def step(self, actions: dict[int, np.ndarray], more: bool, stop_on_done: bool
             ) -> dict[int, tuple[StepResult, tuple[Any, Any] | None]]:
        """Step environment ``j`` with ``actions[j]``; each step's result and, where the episode runs on
        (``more`` steps, and not done under ``stop_on_done``), the next inputs."""
        out = {}
        for j, action in actions.items():
            t0 = time.perf_counter()
            result = self.envs[j].step(action)
            self.times["sim"] += time.perf_counter() - t0
            running = more and not (stop_on_done and result.done)
            out[j] = (result, self.read(j) if running else None)
        return out


def send_failure(conn: Any, exc: BaseException) -> None:
    """Send a worker's failure to the main process: ``("error", "<Type>: <first line>", traceback)``
    (nothing if the main process is gone)."""
    try:
        text = str(exc).strip().splitlines()
        conn.send(("error", f"{type(exc).__name__}: {text[0] if text else ''}", traceback.format_exc()))
    except (BrokenPipeError, EOFError, OSError):
        pass


def die_with_parent() -> None:
    """Ask Linux to kill this worker when the process that started it dies (``PR_SET_PDEATHSIG``):
    a main process killed with SIGKILL or SIGTERM leaves no worker computing on. Elsewhere a no-op:
    there a worker stops at its next read of the closed pipe."""
    import ctypes
    import signal
    import sys

    if not sys.platform.startswith("linux"):
        return
    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL))  # 1: PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
