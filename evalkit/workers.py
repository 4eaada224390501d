"""The environments of a rollout: stepped in this process, or in worker processes.

Both kinds give :class:`evalkit.rollout.Evaluator` the same four calls, so the rollout loop
is written once: :meth:`reset` a batch of episodes, read the policy's :meth:`inputs` (frames
from the camera, or the state oracle's observations, and the proprioception) of the episodes
still running, :meth:`step` them with the policy's actions, and the :meth:`goal_frames` of
goal-conditioned tasks.

:class:`LocalEnvs` steps and renders in this process, one environment after another.
:class:`WorkerEnvs` gives each of ``num_workers`` spawned processes a contiguous share of the
environments: a worker steps its environments and renders their next frames right after the
step, into one shared-memory block (``multiprocessing.shared_memory``: frames are not pickled),
while the main process embeds one batch per step on the backbone's device and runs the policy.
Environment ``j`` sees the same seeds, in the same order, whichever kind steps it, and every
value read from it is a function of its simulator state, so both kinds give the same episodes
(``tests/test_workers.py`` compares the records).

A worker (:mod:`evalkit.rollout_worker`) that raises sends its error back (the cell fails naming
the worker and the error); a worker that dies (killed, out of memory) is noticed within a second,
and the cell fails naming it and its exit code. Either way no record is written.
"""

from __future__ import annotations

import logging
import os
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from evalkit.envs.base import StepResult, Suite, TaskEnv
from evalkit.errors import EvalkitError
from evalkit.render import RenderSettings
from evalkit.rollout_worker import gl_threads_for, read_inputs, stop_workers, worker_main

log = logging.getLogger(__name__)

POLL_S = 1.0
"""How often a waiting main process checks that its workers are alive (seconds)."""
START_TIMEOUT_S = 300.0
"""How long a worker may take to import its simulator and build its environments."""


def usable_cores() -> int:
    """CPU cores this process may run on (its affinity mask, else the machine's count)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def can_spawn() -> bool:
    """Whether this process can start spawned workers: its multiprocessing start method is one of
    Python's own. A joblib (loky) sweep's worker has ``loky``, which a spawned child cannot set up;
    there the environments are stepped in the job's own process (the launcher runs jobs in parallel)."""
    return _start_method() in (None, "fork", "spawn", "forkserver")


def _start_method() -> str | None:
    import multiprocessing as mp

    return mp.get_start_method(allow_none=True)


def resolve_num_workers(num_workers: int | None, num_envs: int) -> int:
    """Worker processes for ``num_envs`` environments: ``None`` (auto) is one per usable core, at
    most one per environment, and none where that leaves one (a single worker steps the
    environments one after another, as this process would, and only adds its start-up); ``0``
    steps them in this process, as does a process that cannot spawn workers (:func:`can_spawn`)."""
    wanted = usable_cores() if num_workers is None else int(num_workers)
    if wanted > 0 and not can_spawn():
        log.info("rollouts in this process: its multiprocessing start method (%s) cannot spawn workers",
                 _start_method())
        return 0
    workers = max(0, min(wanted, num_envs))
    return 0 if num_workers is None and workers == 1 else workers


@dataclass
class Inputs:
    """What the policy sees of the running episodes: ``pixels`` ``uint8 [N, H, W, 3]`` (or the
    state oracle's ``observations`` ``float64 [N, D]``) and ``proprio`` ``float32 [N, P]``."""

    pixels: np.ndarray | None
    observations: np.ndarray | None
    proprio: np.ndarray | None


class LocalEnvs:
    """Environments stepped and rendered in this process.

    Args:
        suite, task, render: What :meth:`Suite.make_env` gets.
        camera: The camera frames come from; ``None`` for the state oracle (observations).
        proprio: Whether the task has proprioception.
    """

    def __init__(self, suite: Suite, task: str, render: RenderSettings, camera: str | None, proprio: bool):
        self.suite, self.task, self.render, self.camera, self.proprio = suite, task, render, camera, proprio
        self.envs: list[TaskEnv] = []
        self.times = {"sim": 0.0, "render": 0.0}

    def reset(self, seeds: list[int]) -> None:
        """Start episode ``i`` on environment ``i`` (made on first use)."""
        while len(self.envs) < len(seeds):
            self.envs.append(self.suite.make_env(self.task, render=self.render))
        t0 = time.perf_counter()
        for env, seed in zip(self.envs, seeds):
            env.reset(seed)
        self.times["sim"] += time.perf_counter() - t0

    def goal_frames(self, n: int) -> np.ndarray:
        """The goal images of the first ``n`` episodes, ``uint8 [n, H, W, 3]``."""
        t0 = time.perf_counter()
        out = np.stack([env.goal_frame(self.camera) for env in self.envs[:n]])
        self.times["render"] += time.perf_counter() - t0
        return out

    def inputs(self, alive: list[int]) -> Inputs:
        """Frames (or observations) and proprioception of the episodes ``alive``, now."""
        t0 = time.perf_counter()
        reads = [read_inputs(self.envs[j], self.camera, self.proprio) for j in alive]
        self.times["render"] += time.perf_counter() - t0
        return _inputs(reads)

    def step(self, alive: list[int], actions: np.ndarray, more: bool, stop_on_done: bool) -> list[StepResult]:
        """Step episode ``alive[i]`` with ``actions[i]`` (``more``, ``stop_on_done``: see :class:`WorkerEnvs`)."""
        t0 = time.perf_counter()
        out = [self.envs[j].step(a) for j, a in zip(alive, actions)]
        self.times["sim"] += time.perf_counter() - t0
        return out

    def close(self) -> None:
        for env in self.envs:
            env.close()
        self.envs.clear()


def _stack(rows: Any) -> np.ndarray | None:
    """The rows stacked, or ``None`` where there are none (no frames, no observation, no proprio)."""
    rows = list(rows)
    return np.stack(rows) if rows and rows[0] is not None else None


def _inputs(reads: list[tuple[Any, Any, Any]]) -> Inputs:
    return Inputs(pixels=_stack(r[0] for r in reads), observations=_stack(r[1] for r in reads),
                  proprio=_stack(r[2] for r in reads))


class WorkerEnvs:
    """Environments stepped and rendered in ``num_workers`` spawned processes.

    Args:
        suite, task, render, camera, proprio: as :class:`LocalEnvs`.
        num_envs: Environments (the most episodes stepped together).
        num_workers: Processes; environment ``j`` lives in worker ``j * num_workers // num_envs``.
    """

    def __init__(self, suite: Suite, task: str, render: RenderSettings, camera: str | None, proprio: bool,
                 num_envs: int, num_workers: int):
        import multiprocessing as mp
        from multiprocessing import shared_memory

        self.suite, self.task, self.camera = suite, task, camera
        self.num_envs = num_envs
        self.times = {"sim": 0.0, "render": 0.0}
        self._broken = False
        self._shm = None
        self._frames: np.ndarray | None = None
        self._inputs: dict[int, tuple[Any, Any]] = {}
        shape = (num_envs, render.height, render.width, 3)
        if camera is not None:
            self._shm = shared_memory.SharedMemory(create=True, size=int(np.prod(shape)))
            self._frames = np.ndarray(shape, dtype=np.uint8, buffer=self._shm.buf)
        ctx = mp.get_context("spawn")  # a GL context or a simulator never crosses a fork
        self._owner: dict[int, int] = {}
        self._workers: list[tuple[Any, Any, list[int]]] = []
        try:
            with gl_threads_for(num_workers):
                for w in range(num_workers):
                    indices = [j for j in range(num_envs) if j * num_workers // num_envs == w]
                    parent, child = ctx.Pipe()
                    # daemonic: stopped with this process; a daemonic process (a pool's worker) may not
                    # have daemonic children, and there the pipes closing stops them instead
                    proc = ctx.Process(target=worker_main, name=f"evalkit-rollout-{w}",
                                       daemon=not mp.current_process().daemon,
                                       args=(child, suite.name, task, render, camera, proprio, indices,
                                             self._shm.name if self._shm else None, shape))
                    proc.start()
                    child.close()
                    self._workers.append((proc, parent, indices))
                    self._owner.update({j: w for j in indices})
            for w in range(num_workers):
                self._receive(w, timeout=START_TIMEOUT_S, doing="starting")
        except BaseException:
            self.close()
            raise

    def _describe(self, w: int) -> str:
        proc, _, indices = self._workers[w]
        return (f"rollout worker {w} (pid {proc.pid}, {self.suite.name}/{self.task} environments "
                f"{indices[0]}-{indices[-1]})")

    def _died(self, w: int, doing: str) -> EvalkitError:
        proc = self._workers[w][0]
        proc.join(5)
        return EvalkitError(f"{self._describe(w)} died while {doing} (exit code {proc.exitcode}); "
                            "the cell failed and writes no record")

    def _send(self, w: int, msg: tuple[str, Any], doing: str) -> None:
        try:
            self._workers[w][1].send(msg)
        except (BrokenPipeError, ConnectionResetError, EOFError):
            raise self._died(w, doing) from None

    def _receive(self, w: int, timeout: float | None = None, doing: str = "stepping") -> Any:
        proc, conn, _ = self._workers[w]
        waited = 0.0
        while not conn.poll(POLL_S):
            waited += POLL_S
            if not proc.is_alive():
                raise self._died(w, doing)
            if timeout is not None and waited >= timeout:
                raise EvalkitError(f"{self._describe(w)} did not answer within {timeout:.0f} s while {doing}")
        try:
            msg = conn.recv()
        except (EOFError, ConnectionResetError):
            raise self._died(w, doing) from None
        if msg[0] == "error":
            raise EvalkitError(f"{self._describe(w)} failed while {doing}: {msg[1]}")
        return msg[1]

    def _ask(self, per_worker: dict[int, Any], cmd: str, doing: str) -> dict[int, Any]:
        if self._broken:
            raise EvalkitError(f"{self.suite.name}/{self.task}: a rollout worker failed earlier; make a new pool")
        out: dict[int, Any] = {}
        try:
            for w, arg in per_worker.items():
                self._send(w, (cmd, arg), doing)
            for w in per_worker:
                out.update(self._receive(w, doing=doing))
        except BaseException:
            self._broken = True  # answers may be left unread: the pool can only be closed now
            raise
        return out

    def _split(self, items: dict[int, Any]) -> dict[int, dict[int, Any]]:
        per: dict[int, dict[int, Any]] = {}
        for j, v in items.items():
            per.setdefault(self._owner[j], {})[j] = v
        return per

    def reset(self, seeds: list[int]) -> None:
        if len(seeds) > self.num_envs:
            raise EvalkitError(f"{len(seeds)} episodes at once, but the workers hold {self.num_envs} environments")
        self._inputs = self._ask(self._split(dict(enumerate(seeds))), "reset", "resetting")

    def goal_frames(self, n: int) -> np.ndarray:
        got = self._ask(self._split({j: None for j in range(n)}), "goal", "rendering goal images")
        return np.stack([got[j] for j in range(n)])

    def inputs(self, alive: list[int]) -> Inputs:
        pixels = self._frames[alive] if self._frames is not None else None  # fancy indexing: a copy
        return Inputs(pixels=pixels, observations=_stack(self._inputs[j][0] for j in alive),
                      proprio=_stack(self._inputs[j][1] for j in alive))

    def step(self, alive: list[int], actions: np.ndarray, more: bool, stop_on_done: bool) -> list[StepResult]:
        """Step episode ``alive[i]`` with ``actions[i]``; each worker then renders the next frame of
        every episode that goes on (``more``: a next step exists; with ``stop_on_done`` an episode
        whose step says ``done`` does not go on)."""
        per = {w: (acts, more, stop_on_done) for w, acts in
               self._split({j: np.asarray(a) for j, a in zip(alive, actions)}).items()}
        got = self._ask(per, "step", "stepping")
        for j, (_, read) in got.items():
            if read is not None:
                self._inputs[j] = read
        return [got[j][0] for j in alive]

    def collect_times(self) -> None:
        """Set :attr:`times` to the workers' seconds of simulation and rendering, summed over the
        workers (left as it is after a worker failed: the cell fails anyway)."""
        if self._broken or not self._workers:
            return
        got = [self._ask({w: None}, "times", "reporting times") for w in range(len(self._workers))]
        self.times = {k: sum(g[k] for g in got) for k in ("sim", "render")}

    def close(self) -> None:
        """Stop the workers and free the shared memory."""
        stop_workers(((proc, conn) for proc, conn, _ in self._workers), wait_s=10)
        self._workers.clear()
        if self._shm is not None:
            self._frames = None
            self._shm.close()
            self._shm.unlink()
            self._shm = None
