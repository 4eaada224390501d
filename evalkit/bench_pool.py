"""``python -m evalkit bench pool``: evalkit's rollout pool (:class:`evalkit.workers.WorkerEnvs`) against
Gymnasium's ``AsyncVectorEnv(shared_memory=True)``, measured side by side in one run.

Every variant steps the same task, camera, resolution and number of environments, from the same
seeds (``seed + j`` for environment ``j``), with the same fixed actions (seeded uniform draws in the
task's action box, one ``[envs, action_dim]`` array per step), and does the same work per
environment in its timed loop: ``steps`` simulation steps and ``steps`` renders. Start-up (spawning
the processes, importing the simulator, building the environments, the reset and its first frames,
which build the GL contexts) is timed apart; env-steps/s are over the stepping loop alone.

- ``WorkerEnvs``: ``workers`` spawned processes, each stepping a contiguous share of the
  environments and rendering into one shared-memory block; per step the calls
  :class:`evalkit.rollout.Evaluator` makes, ``inputs(alive)`` (the frames, a copy out of the shared
  memory, and the proprioception) then ``step(alive, actions, more=True, stop_on_done=False)``.
  ``more=True`` at every step, so the last step renders too, as Gymnasium's does (the Evaluator
  leaves the frame after an episode's last step unrendered).
- ``AsyncVectorEnv``: over evalkit's own Gymnasium envs (:mod:`evalkit.gym_env`,
  ``gymnasium.make(env_id, camera=, width=, height=)``), ``shared_memory=True``, the ``spawn``
  context (as WorkerEnvs: no GL context or simulator crosses a fork) and autoreset off (as
  ``stop_on_done=False``: every environment steps on). AsyncVectorEnv runs one env per process,
  so at equal process count each of its ``workers`` processes holds one :class:`ChunkEnv`: the
  process's ``envs / workers`` Gymnasium envs in a ``SyncVectorEnv`` (stepped one after another,
  as a WorkerEnvs worker steps its share), exposed as one ``gymnasium.Env`` whose spaces are the
  batched ones, so the frames still come back through AsyncVectorEnv's shared memory. Per step
  ``step(actions)``, whose observations (frames and proprioception) are a copy (``copy=True``).
  Also, unless ``per_env=false``, AsyncVectorEnv as documented: one process per environment
  (with ``envs == workers`` that is the equal-count variant itself, plain envs, no ChunkEnv). On a
  task with a goal image the Gymnasium envs' observations carry it at every step (WorkerEnvs sends
  it once per episode): a cost of the Gymnasium interface that this benchmark counts.
- ``LocalEnvs`` (unless ``local=false``): the environments in this process, one after another.

The frames after the reset and after the last step are compared across the variants: identical
frames say the variants stepped the same episodes (a difference is printed as a warning).
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass
from typing import Any, Optional

import gymnasium
import numpy as np

from evalkit.errors import ValueRangeError


TIE = 0.05
"""A pool / async ratio within this of 1 is called a tie: one run's timing noise on a shared machine."""
TIE_NOTE = "; within 5%: a tie at one run's precision (rerun on an idle machine, or with more steps)"


@dataclass
class PoolArgs:
    """``bench pool``'s ``key=value`` arguments (read with ``run``'s grammar)."""

    suite: str = "metaworld"
    task: str = "button-press-topdown"
    camera: Optional[str] = None  # None: the suite's default camera
    envs: int = 10
    workers: int = 2
    steps: int = 50
    width: int = 224
    height: int = 224
    backend: str = "egl"
    seed: int = 0
    per_env: bool = True  # also AsyncVectorEnv with one process per environment
    local: bool = True  # also LocalEnvs, in this process


@dataclass
class PoolFigures:
    """One variant's measurement: seconds of start-up and of the stepping loop, and its frames
    (``uint8 [envs, H, W, 3]``) after the reset and after the last step."""

    name: str
    label: str
    processes: int
    per_process: int
    startup_s: float
    loop_s: float
    env_steps: int
    first: np.ndarray
    last: np.ndarray

    @property
    def rate(self) -> float:
        return self.env_steps / self.loop_s


def fixed_actions(spec: Any, envs: int, steps: int, seed: int) -> np.ndarray:
    """``float32 [steps, envs, action_dim]``: seeded uniform draws in the task's action box."""
    low = np.broadcast_to(np.asarray(spec.action_low, dtype=np.float64), (spec.action_dim,))
    high = np.broadcast_to(np.asarray(spec.action_high, dtype=np.float64), (spec.action_dim,))
    rng = np.random.default_rng(seed)
    return rng.uniform(low, high, size=(steps, envs, spec.action_dim)).astype(np.float32)


def measure_evalkit(suite: Any, task: str, camera: str, render: Any, seeds: list[int], actions: np.ndarray,
                    workers: int) -> PoolFigures:
    """evalkit's pool (``workers`` processes; ``0``: :class:`LocalEnvs` in this process) stepped with
    the Evaluator's calls."""
    from evalkit.workers import LocalEnvs, WorkerEnvs

    proprio = bool(suite.task_spec(task).proprio_dim)
    alive = list(range(len(seeds)))
    t0 = time.perf_counter()
    envs = (WorkerEnvs(suite, task, render, camera, proprio, len(seeds), workers) if workers
            else LocalEnvs(suite, task, render, camera, proprio))
    try:
        envs.reset(seeds)
        first = envs.inputs(alive).pixels  # LocalEnvs renders here (and builds its GL contexts)
        t1 = time.perf_counter()
        for acts in actions:
            envs.inputs(alive)
            envs.step(alive, acts, more=True, stop_on_done=False)
        t2 = time.perf_counter()
        last = envs.inputs(alive).pixels
    finally:
        envs.close()
    if workers:
        label, per = "evalkit WorkerEnvs (shared-memory frames)", len(seeds) // workers
    else:
        label, per = "evalkit LocalEnvs (this process)", len(seeds)
    return PoolFigures("WorkerEnvs" if workers else "LocalEnvs", label, workers, per, t1 - t0, t2 - t1,
                       actions.shape[0] * len(seeds), first, last)


def _make(eid: str, kwargs: dict[str, Any]) -> Any:
    """``gymnasium.make(eid, **kwargs)`` (a module-level function: it pickles by reference)."""
    return gymnasium.make(eid, **kwargs)


def _unmasked(info: dict[str, Any]) -> dict[str, Any]:
    """A SyncVectorEnv's infos without their ``_<key>`` masks: AsyncVectorEnv batches the infos of its
    sub-envs again, adding its own ``_<key>`` masks, which would collide with these."""
    return {k: _unmasked(v) if isinstance(v, dict) else v for k, v in info.items() if not k.startswith("_")}


class ChunkEnv(gymnasium.Env):
    """One AsyncVectorEnv process's share of the pool, environments ``indices`` (each made with
    ``gymnasium.make(eid, **kwargs)``), as one ``gymnasium.Env``: a ``SyncVectorEnv`` of them
    (autoreset off, stepped one after another) whose batched spaces are this env's spaces
    (``pixels`` ``uint8 [k, H, W, 3]``, ``proprio`` ``[k, P]``, actions ``[k, action_dim]``), so
    AsyncVectorEnv's shared memory carries all ``k`` frames."""

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, eid: str, kwargs: dict[str, Any], indices: list[int]):
        from gymnasium.vector import AutoresetMode, SyncVectorEnv

        self.indices = list(indices)
        self.envs = SyncVectorEnv([functools.partial(_make, eid, kwargs) for _ in self.indices], copy=False,
                                  autoreset_mode=AutoresetMode.DISABLED)
        self.observation_space, self.action_space = self.envs.observation_space, self.envs.action_space

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict]:
        """Reset env ``i`` to ``options["seeds"][indices[i]]`` (the pool's seed list; none: drawn)."""
        super().reset(seed=seed)
        seeds = [int(options["seeds"][j]) for j in self.indices] if options and "seeds" in options else None
        obs, info = self.envs.reset(seed=seeds)
        return obs, _unmasked(info)

    def step(self, action: np.ndarray) -> tuple[Any, Any, Any, Any, dict]:
        """Step env ``i`` with ``action[i]``: the batched observations, rewards, ends and infos."""
        obs, reward, terminated, truncated, info = self.envs.step(action)
        return obs, reward, terminated, truncated, _unmasked(info)

    def close(self) -> None:
        self.envs.close()


def measure_async(suite_name: str, task: str, camera: str, width: int, height: int, seeds: list[int],
                  actions: np.ndarray, processes: int) -> PoolFigures:
    """``gymnasium.vector.AsyncVectorEnv(shared_memory=True)`` over evalkit's Gymnasium envs in
    ``processes`` processes (``len(seeds)`` of them: one env each; fewer: a :class:`ChunkEnv` each)."""
    from gymnasium.vector import AsyncVectorEnv, AutoresetMode

    from evalkit.gym_env import env_id

    n = len(seeds)
    per = n // processes
    eid, kwargs = f"evalkit.gym_env:{env_id(suite_name, task)}", {"camera": camera, "width": width, "height": height}
    fns = [functools.partial(_make, eid, kwargs) if per == 1 else
           functools.partial(ChunkEnv, eid, kwargs, list(range(w * per, (w + 1) * per))) for w in range(processes)]
    t0 = time.perf_counter()
    vec = AsyncVectorEnv(fns, shared_memory=True, context="spawn", autoreset_mode=AutoresetMode.DISABLED)
    try:
        obs, _ = vec.reset(seed=list(seeds)) if per == 1 else vec.reset(options={"seeds": list(seeds)})
        first = obs["pixels"].reshape(n, height, width, 3)
        t1 = time.perf_counter()
        for acts in actions:
            obs, *_ = vec.step(acts.reshape(vec.action_space.shape))
        t2 = time.perf_counter()
        last = obs["pixels"].reshape(n, height, width, 3)
    except BaseException:
        vec.close(terminate=True)  # a call may be pending: a plain close would wait for it
        raise
    vec.close()
    label = ("gymnasium AsyncVectorEnv(shared_memory=True), one env per process" if per == 1 else
             f"gymnasium AsyncVectorEnv(shared_memory=True), a ChunkEnv of {per} envs per process")
    return PoolFigures("AsyncVectorEnv", label, processes, per, t1 - t0, t2 - t1, actions.shape[0] * n,
                       first, last)


def _check(opts: PoolArgs, horizon: int | None = None) -> None:
    """Range checks of the arguments (``horizon``: the task's, once known)."""
    for key, low in (("envs", 1), ("workers", 1), ("steps", 1), ("width", 1), ("height", 1), ("seed", 0)):
        if getattr(opts, key) < low:
            raise ValueRangeError(key, getattr(opts, key), f"an integer >= {low}")
    if opts.workers > opts.envs or opts.envs % opts.workers:
        raise ValueRangeError("workers", opts.workers, f"a divisor of envs={opts.envs} (AsyncVectorEnv's "
                              "processes hold equal shares: every sub-env has the same spaces)")
    if horizon is not None and opts.steps > horizon:
        raise ValueRangeError("steps", opts.steps, f"at most the task's horizon, {horizon}")


def measure_all(opts: PoolArgs) -> tuple[list[PoolFigures], str, str]:
    """Every variant of ``opts``, one after the other: the figures (WorkerEnvs first, then
    AsyncVectorEnv at equal process count), the task and the camera."""
    from evalkit.envs import make_suite
    from evalkit.render import RenderSettings, check_gl

    _check(opts)
    render = RenderSettings(width=opts.width, height=opts.height, backend=opts.backend)
    check_gl(render)  # selects the GL backend (for the workers too): before anything imports MuJoCo
    suite = make_suite(opts.suite)
    suite.check_available()
    task = suite.check_task(opts.task)
    spec = suite.task_spec(task)
    _check(opts, spec.horizon)
    camera = suite.check_camera(opts.camera) if opts.camera else suite.default_camera
    seeds = [opts.seed + j for j in range(opts.envs)]
    actions = fixed_actions(spec, opts.envs, opts.steps, opts.seed)
    rows = [measure_evalkit(suite, task, camera, render, seeds, actions, opts.workers),
            measure_async(suite.name, task, camera, opts.width, opts.height, seeds, actions, opts.workers)]
    if opts.per_env and opts.envs != opts.workers:
        rows.append(measure_async(suite.name, task, camera, opts.width, opts.height, seeds, actions, opts.envs))
    if opts.local:
        rows.append(measure_evalkit(suite, task, camera, render, seeds, actions, 0))
    return rows, task, camera


def same_frames(rows: list[PoolFigures]) -> list[str]:
    """One line: whether every variant's frames after the reset and after the last step equal the first's."""
    base = rows[0]
    bad = []
    for r in rows[1:]:
        for when, a, b in (("after the reset", base.first, r.first), ("after the last step", base.last, r.last)):
            if a.shape != b.shape or not np.array_equal(a, b):
                diff = int((a != b).reshape(a.shape[0], -1).any(axis=1).sum()) if a.shape == b.shape else a.shape[0]
                bad.append(f"{r.label}: {diff} of {a.shape[0]} envs' frames {when}")
    if not bad:
        return [f"frames after the reset and after the last step: identical in every variant "
                f"({base.first.shape[0]} envs, frame std {float(base.last.std()):.1f})"]
    return ["WARNING: frames differ from evalkit WorkerEnvs's (not the same episodes): " + "; ".join(bad)]


def _processes(n: int) -> str:
    return "this process" if n == 0 else f"{n} process" + ("es" if n > 1 else "")


def bench_pool(args: list[str]) -> list[str]:
    """Measure evalkit's pool against AsyncVectorEnv (``args``: :class:`PoolArgs` as ``key=value``);
    the lines to print."""
    from evalkit.arguments import parse_key_values

    opts = parse_key_values(args, PoolArgs, "bench pool")
    rows, task, camera = measure_all(opts)
    return report(opts, rows, task, camera)


def report(opts: PoolArgs, rows: list[PoolFigures], task: str, camera: str) -> list[str]:
    """The lines of :func:`measure_all`'s figures: the table, the frame check, the ratios, the verdict."""
    pool, equal = rows[0], rows[1]
    lines = [f"pool benchmark: {opts.suite}/{task}, camera {camera}, {opts.width}x{opts.height}, "
             f"{opts.envs} envs x {opts.steps} steps, seeded uniform actions (seed {opts.seed}); env-steps/s of "
             "the stepping loop (step + render + frames back to this process), start-up timed apart", "",
             "| pool | processes | envs per process | start-up s | loop s | env-steps/s | x WorkerEnvs |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r.label} | {r.processes} | {r.per_process} | {r.startup_s:.2f} | {r.loop_s:.2f} | "
                     f"{r.rate:.2f} | {r.rate / pool.rate:.2f} |")
    lines += ["", *same_frames(rows)]
    for r in rows[1:]:
        share = f"{r.per_process} env{'s' if r.per_process > 1 else ''}" + (" each" if r.processes else "")
        lines.append(f"WorkerEnvs ({_processes(pool.processes)}) / {r.name} ({_processes(r.processes)}, {share}): "
                     f"{pool.rate / r.rate:.2f}x")
    ratio = pool.rate / equal.rate
    winner = "evalkit's WorkerEnvs" if ratio >= 1 else "Gymnasium's AsyncVectorEnv(shared_memory=True)"
    lines.append(f"faster at equal process count ({_processes(opts.workers)}): {winner}, "
                 f"{max(pool.rate, equal.rate):.2f} against {min(pool.rate, equal.rate):.2f} env-steps/s "
                 f"(pool / async {ratio:.2f}x)" + (TIE_NOTE if abs(round(ratio, 2) - 1) < TIE else ""))
    return lines
