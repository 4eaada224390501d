"""Demonstrations made in worker processes: expert episodes recorded, and demo frames re-rendered.

Each of ``num_workers`` spawned processes builds the suite's environment (and, for recording,
its expert) once, then takes jobs one at a time: ``record`` one expert episode from a reset
seed (:func:`evalkit.demos.record_episode`), or ``render`` one stored episode's frames
(:func:`evalkit.demos.render_episode`). Jobs go to whichever worker is free; answers come back
in the order the jobs were given, so the caller sees exactly what a serial loop would: an
episode depends only on its seed (and its stored states), never on which worker or which
earlier episode shared the environment (``tests/test_demo_workers.py`` compares the stored
files byte for byte).

A worker that raises sends its error back, one that dies is noticed within a second; either
way the pool fails naming the worker and the job, and nothing is stored.
"""

from __future__ import annotations

import logging
import os
from collections import deque
from typing import Any, Iterable, Iterator

from evalkit.envs.base import Suite
from evalkit.demos import DemoNoise
from evalkit.errors import EvalkitError
from evalkit.render import RenderSettings
from evalkit.rollout_worker import die_with_parent, gl_threads_for, send_failure, stop_workers

log = logging.getLogger(__name__)

POLL_S = 1.0
"""How often a waiting main process checks that its workers are alive (seconds)."""


def _worker_main(conn: Any, suite_name: str, task: str, noise: DemoNoise, render: RenderSettings | None) -> None:
    """A worker: answer ``("record", seed)`` and ``("render", (seed, states, camera))`` until ``close``."""
    die_with_parent()
    try:
        from evalkit.api import quiet_unused_notices
        from evalkit.demos import Episode, record_episode, render_episode
        from evalkit.envs import make_suite

        quiet_unused_notices([suite_name])
        suite = make_suite(suite_name)
        env = expert = None
        conn.send(("ready", os.getpid()))
        while True:
            cmd, arg = conn.recv()
            if cmd == "close":
                break
            if env is None:  # one environment per worker: a recording one, or a rendering one
                env = suite.make_env(task, render=render if cmd == "render" else None)
            if cmd == "record":
                if expert is None:
                    expert = suite.make_expert(task)
                conn.send(("ok", record_episode(suite, env, expert, task, arg, noise=noise)))
            elif cmd == "render":
                seed, states, camera = arg
                ep = Episode(seed, states, states[:, :0], states[:, :0])
                conn.send(("ok", render_episode(env, ep, camera)))
        if env is not None:
            env.close()
    except (EOFError, KeyboardInterrupt):  # the main process went away
        pass
    except BaseException as exc:  # every failure goes back to the main process as one line
        send_failure(conn, exc)


class DemoWorkers:
    """``num_workers`` spawned processes that record or re-render the demos of one task.

    Args:
        suite, task: The task.
        num_workers: Processes (at least 1).
        noise: Execution noise of recorded episodes (a :class:`~evalkit.demos.DemoNoise`, or its ``sigma``).
        render: Render settings of re-rendered frames (``None``: the pool only records).
    """

    def __init__(self, suite: Suite, task: str, num_workers: int, noise: float | DemoNoise = 0.0,
                 render: RenderSettings | None = None):
        import multiprocessing as mp

        if num_workers < 1:
            raise EvalkitError(f"a demo pool needs at least one worker, got {num_workers}")
        self.suite, self.task = suite, task
        ctx = mp.get_context("spawn")  # a GL context or a simulator never crosses a fork
        self._workers: list[tuple[Any, Any]] = []
        try:
            with gl_threads_for(num_workers):
                for w in range(num_workers):
                    parent, child = ctx.Pipe()
                    proc = ctx.Process(target=_worker_main, name=f"evalkit-demos-{w}",
                                       daemon=not mp.current_process().daemon,
                                       args=(child, suite.name, task, DemoNoise.of(noise), render))
                    proc.start()
                    child.close()
                    self._workers.append((proc, parent))
            for w in range(num_workers):
                self._receive(w, "starting")
        except BaseException:
            self.close()
            raise

    def _describe(self, w: int) -> str:
        return f"demo worker {w} (pid {self._workers[w][0].pid}, {self.suite.name}/{self.task})"

    def _receive(self, w: int, doing: str) -> Any:
        proc, conn = self._workers[w]
        while not conn.poll(POLL_S):
            if not proc.is_alive():
                break
        try:
            msg = conn.recv()
        except (EOFError, ConnectionResetError):
            proc.join(5)
            raise EvalkitError(f"{self._describe(w)} died while {doing} (exit code {proc.exitcode}); "
                               "nothing was stored") from None
        if msg[0] == "error":
            raise EvalkitError(f"{self._describe(w)} failed while {doing}: {msg[1]}")
        return msg[1]

    def run(self, jobs: Iterable[tuple[str, Any]], describe: Any = str) -> Iterator[Any]:
        """The answers to ``jobs`` (``(command, argument)`` pairs), in the jobs' order.

        Jobs are taken from the iterable only as workers come free, so an endless iterable is
        fine: the caller stops when it has what it needs (answers to jobs still running are
        then dropped with the pool, :meth:`close`). ``describe(argument)`` names a job in errors.
        """
        from multiprocessing.connection import wait

        jobs = iter(jobs)
        idle = deque(range(len(self._workers)))
        running: dict[int, int] = {}  # worker -> job number
        args: dict[int, Any] = {}
        done: dict[int, Any] = {}
        given = next_out = 0
        exhausted = False
        while True:
            while idle and not exhausted:
                try:
                    cmd, arg = next(jobs)
                except StopIteration:
                    exhausted = True
                    break
                w = idle.popleft()
                try:
                    self._workers[w][1].send((cmd, arg))
                except (BrokenPipeError, ConnectionResetError, EOFError):
                    self._receive(w, f"{cmd} {describe(arg)}")  # raises naming the exit code
                running[w], args[given] = given, (cmd, arg)
                given += 1
            while next_out in done:
                yield done.pop(next_out)
                args.pop(next_out)
                next_out += 1
            if exhausted and not running:
                return
            ready = wait([self._workers[w][1] for w in running] + [self._workers[w][0].sentinel for w in running],
                         timeout=POLL_S)
            for w in list(running):
                proc, conn = self._workers[w]
                if conn in ready or proc.sentinel in ready:
                    job = running.pop(w)
                    cmd, arg = args[job]
                    done[job] = self._receive(w, f"{cmd} {describe(arg)}")
                    idle.append(w)

    def close(self) -> None:
        """Stop the workers; one still busy with a job nobody waits for is killed."""
        stop_workers(self._workers, wait_s=2)
        self._workers.clear()

    def __enter__(self) -> "DemoWorkers":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


class DemoFrames:
    """The frames of demo episodes for one camera, from the frame cache or re-rendered
    (:func:`evalkit.demos.episode_frames`): in this process, or by a pool of ``num_workers``
    workers that render the episodes of ``ahead`` in order, ahead of need, while the caller
    embeds. An episode not in ``ahead`` is rendered here. The frames are the same either way.

    Args:
        suite, task, camera, render: What is rendered.
        cache: Whether frames are read from and written to the frame cache.
        ahead: Episodes the caller will ask for, in that order (those that need rendering).
        num_workers: Processes (``0``: none; the pool is used only for two or more episodes).
    """

    def __init__(self, suite: Suite, task: str, camera: str, render: RenderSettings, cache: bool,
                 ahead: list[Any], num_workers: int, progress: bool = False):
        self.suite, self.task, self.camera, self.render, self.cache = suite, task, camera, render, cache
        self.progress = progress
        self._env: Any = None
        self._pool: DemoWorkers | None = None
        self._ahead = {id(ep): i for i, ep in enumerate(ahead)}
        self._done: dict[int, Any] = {}
        self._next = 0
        if num_workers >= 2 and len(ahead) >= 2:
            self._pool = DemoWorkers(suite, task, min(num_workers, len(ahead)), render=render)
            self._answers = self._pool.run((("render", (ep.seed, ep.states, camera)) for ep in ahead),
                                           describe=lambda a: f"demo frames of seed {a[0]}")

    def _rendered(self, ep: Any) -> Any:
        """The pool's frames of ``ep``, or ``None`` (``ep`` was not given to the pool)."""
        i = self._ahead.get(id(ep))
        if self._pool is None or i is None or i < self._next and i not in self._done:
            return None
        while i not in self._done:  # answers come in order; skipped episodes' frames are dropped
            self._done[self._next] = next(self._answers)
            self._next += 1
        frames = self._done.pop(i)
        for k in [k for k in self._done if k < i]:
            del self._done[k]
        return frames

    def __call__(self, ep: Any) -> Any:
        """The frames of ``ep``, ``uint8 [T, H, W, 3]``."""
        from evalkit.demos import episode_frames

        frames = self._rendered(ep)
        if frames is None and self._env is None:
            self._env = self.suite.make_env(self.task, render=self.render)
        return episode_frames(self.suite, self._env, self.task, self.camera, self.render, ep, cache=self.cache,
                              progress=self.progress, rendered=None if frames is None else (lambda: frames))

    def close(self) -> None:
        if self._pool is not None:
            self._pool.close()
            self._pool = None
        if self._env is not None:
            self._env.close()
            self._env = None

    def __enter__(self) -> "DemoFrames":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
