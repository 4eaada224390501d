"""Demonstrations: recorded by a suite's expert, stored as simulator states, re-rendered on demand.

A demo file holds, for each kept episode, its reset seed and per step the full simulator
state (before the action), the action, and the proprioception: small and exact. Frames for
any camera and resolution are re-rendered from those states (``reset(seed)`` then
``set_state``) and cached on disk per episode.

Episodes are attempted with seeds ``DEMO_SEED_BASE + i`` in order, so the first ``n``
kept episodes of a larger file are exactly the episodes of a smaller one.
"""

from __future__ import annotations

import contextlib
import hashlib
import itertools
import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np
from tqdm.auto import tqdm

from evalkit.progress import progress as progress_bar

from evalkit.envs.base import Suite
from evalkit.errors import EvalkitError
from evalkit.entries import load_checked, move_aside, save_checked_npy, save_checked_npz
from evalkit.fileio import file_lock, stable_hash
from evalkit.paths import inside, subdir
from evalkit.render import RenderSettings

log = logging.getLogger(__name__)

DEMO_SEED_BASE = 1_000_000
"""Demo episodes use seeds from here on; evaluation episodes use seeds below it (``seed + j``, or
``seed + epoch + j``: :meth:`evalkit.config.EvalConfig.episode_seeds`), so none replays a demo's start."""


@dataclass
class Episode:
    """One demonstration episode.

    Attributes:
        seed: The reset seed that reproduces its start.
        states: ``float64 [T, S]`` simulator state before each action.
        actions: ``float32 [T, A]``.
        proprio: ``float32 [T, P]``.
        metrics: The suite's episode metrics.
    """

    seed: int
    states: np.ndarray
    actions: np.ndarray
    proprio: np.ndarray
    metrics: dict[str, float] = field(default_factory=dict)

    def fingerprint(self) -> str:
        """sha256 of the episode's seed, states and actions: what cache entries key on."""
        h = hashlib.sha256()
        h.update(str(self.seed).encode())
        h.update(np.ascontiguousarray(self.states).tobytes())
        h.update(np.ascontiguousarray(self.actions).tobytes())
        return h.hexdigest()


@dataclass
class DemoSet:
    """The demonstrations of one task.

    Attributes:
        suite: Suite name.
        task: Task name.
        expert: The expert's name.
        tag: The suite's benchmark tag when recorded (simulator versions).
        episodes: Kept episodes.
        attempts: Episodes the expert attempted to get these.
        path: The file they were loaded from.
    """

    suite: str
    task: str
    expert: str
    tag: str
    episodes: list[Episode]
    attempts: int
    path: Path | None = None

    @property
    def success_rate(self) -> float:
        """Kept episodes over attempted episodes (the expert's success rate)."""
        return len(self.episodes) / max(self.attempts, 1)

    def head(self, n: int) -> "DemoSet":
        """The first ``n`` episodes (and the attempts it took to get them)."""
        if n > len(self.episodes):
            raise EvalkitError(f"{self.task}: {len(self.episodes)} demos stored, {n} asked for")
        eps = self.episodes[:n]
        attempts = (eps[-1].seed - DEMO_SEED_BASE + 1) if eps else 0
        return DemoSet(self.suite, self.task, self.expert, self.tag, eps, attempts, self.path)

    def first_steps(self, k: int | None) -> "DemoSet":
        """Every episode cut to its first ``k`` steps (``protocol.demo_max_steps``; ``None``: whole).

        Attempts and metrics stay those of the whole recorded episodes: which demos are kept does
        not change, only how much of each the policy learns from.
        """
        if k is None:
            return self
        eps = [Episode(e.seed, e.states[:k], e.actions[:k], e.proprio[:k], dict(e.metrics)) for e in self.episodes]
        return DemoSet(self.suite, self.task, self.expert, self.tag, eps, self.attempts, self.path)

    def summary(self) -> dict[str, Any]:
        """What a run record says about its demos."""
        return {
            "n": len(self.episodes),
            "attempts": self.attempts,
            "expert": self.expert,
            "expert_success_rate": round(self.success_rate, 4),
            "seeds": [e.seed for e in self.episodes],
            "steps": int(sum(len(e.actions) for e in self.episodes)),
            "file": str(self.path) if self.path else None,
        }


SAVE_EVERY_S = 60.0
"""While recording, the demos so far are stored at least this often (seconds): a stored file's first
``n`` episodes are what a longer recording keeps, so an interrupted recording goes on from there."""

NOISE_STREAM = 0x6E6F6973
"""Second word of the execution-noise generator's seed, ``default_rng([episode seed, NOISE_STREAM])``:
the noise of an episode depends only on its seed, and is independent of the env's own draws."""


@dataclass(frozen=True)
class DemoNoise:
    """The execution noise of recorded demos (``protocol.demo_noise`` and ``protocol.demo_noise_corr``).

    Every action entry gets its own stationary AR(1) process of standard deviation ``sigma``:
    ``n_0 = sigma e_0`` and ``n_t = corr n_(t-1) + sqrt(1 - corr^2) sigma e_t``, with ``e`` standard
    normal from ``default_rng([episode seed, NOISE_STREAM])``. ``corr = 0``: independent draws per
    step (``n_t = sigma e_t``); ``corr`` near 1: slow drifts, which push the arm off the expert's
    path for several steps at a time, as a policy's own errors do.
    """

    sigma: float = 0.0
    corr: float = 0.0

    def __post_init__(self) -> None:
        if self.sigma < 0:
            raise EvalkitError(f"demo noise must be >= 0, got {self.sigma}")
        if not 0 <= self.corr < 1:
            raise EvalkitError(f"demo noise correlation must be in [0, 1), got {self.corr}")

    def __bool__(self) -> bool:
        return self.sigma > 0

    @classmethod
    def of(cls, noise: float | DemoNoise) -> DemoNoise:
        """``noise`` as a :class:`DemoNoise` (a number: independent noise of that ``sigma``)."""
        return noise if isinstance(noise, DemoNoise) else cls(float(noise))

    @classmethod
    def from_protocol(cls, protocol: Any) -> DemoNoise:
        """The noise a protocol asks for (``demo_noise``, ``demo_noise_corr``)."""
        return cls(float(protocol.demo_noise), float(protocol.demo_noise_corr))

    @property
    def suffix(self) -> str:
        """What the demos' name gets: ``""``, ``+noise<sigma>``, or ``+noise<sigma>corr<corr>``."""
        if not self:
            return ""
        return f"+noise{self.sigma:g}" + (f"corr{self.corr:g}" if self.corr else "")

    def stream(self, seed: int) -> Callable[[tuple[int, ...]], np.ndarray]:
        """A function returning the episode's noise of each step in turn (``float64``, of the shape it
        is given: the action's)."""
        rng = np.random.default_rng([int(seed), NOISE_STREAM])
        sigma, corr = self.sigma, self.corr
        prev: np.ndarray | None = None

        def draw(shape: tuple[int, ...]) -> np.ndarray:
            nonlocal prev
            e = sigma * rng.standard_normal(shape)
            if corr and prev is not None:
                e = corr * prev + np.sqrt(1.0 - corr * corr) * e
            prev = e
            return e

        return draw


def demo_expert_name(expert_name: str, noise: float | DemoNoise = 0.0) -> str:
    """The name demos are stored and recorded under: the expert's, plus the noise's
    :attr:`DemoNoise.suffix` (``+noise<sigma>``, ``+noise<sigma>corr<corr>``)."""
    return expert_name + DemoNoise.of(noise).suffix


def demo_path(suite: Suite, task: str, expert_name: str) -> Path:
    """Where the demos of ``task`` live under ``EVALKIT_HOME``."""
    return inside(subdir("demos", suite.name, suite.benchmark_tag(), task), f"{expert_name}.npz", what="demo file")


def save_demos(demos: DemoSet, path: Path) -> Path:
    """Store a demo set as one ``.npz`` (concatenated arrays + episode ends), atomically."""
    eps = demos.episodes
    meta = {"suite": demos.suite, "task": demos.task, "expert": demos.expert, "tag": demos.tag,
            "attempts": demos.attempts, "metrics": [e.metrics for e in eps], "format": 1}
    save_checked_npz(
        path,
        compressed=True,
        seeds=np.array([e.seed for e in eps], dtype=np.int64),
        episode_ends=np.cumsum([len(e.actions) for e in eps]).astype(np.int64),
        states=np.concatenate([e.states for e in eps]) if eps else np.zeros((0, 0)),
        actions=np.concatenate([e.actions for e in eps]) if eps else np.zeros((0, 0), np.float32),
        proprio=np.concatenate([e.proprio for e in eps]) if eps else np.zeros((0, 0), np.float32),
        meta=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8),
    )
    demos.path = path
    return path


def load_demos(path: Path) -> DemoSet | None:
    """Read a demo file written by :func:`save_demos`, verified (:func:`evalkit.entries.load_checked`).

    Returns ``None`` when the file is missing, or bad (truncated, garbled, non-finite values,
    inconsistent episode ends): a bad file is named in a warning and moved aside, and the
    demos are recorded again.
    """
    z = load_checked(path, kind="npz", adopt=True)
    if z is None:
        return None
    try:
        meta = json.loads(z["meta"].tobytes().decode())
        ends = z["episode_ends"]
        starts = np.concatenate([[0], ends[:-1]]).astype(np.int64)
        n = len(z["actions"])
        if (len(ends) != len(z["seeds"]) or len(meta["metrics"]) != len(ends) or (len(ends) and ends[-1] != n)
                or len(z["states"]) != n or len(z["proprio"]) != n or np.any(np.diff(ends) < 0)):
            raise ValueError("episode ends do not match the arrays")
        eps = [Episode(int(s), z["states"][a:b], z["actions"][a:b], z["proprio"][a:b], m)
               for s, a, b, m in zip(z["seeds"], starts, ends, meta["metrics"])]
        return DemoSet(meta["suite"], meta["task"], meta["expert"], meta["tag"], eps, int(meta["attempts"]), path)
    except (KeyError, ValueError, TypeError, UnicodeDecodeError) as exc:
        move_aside(path, f"inconsistent demo file: {type(exc).__name__}: {exc}")
        return None


def record_episode(suite: Suite, env: Any, expert: Any, task: str, seed: int,
                   noise: float | DemoNoise = 0.0) -> Episode:
    """Run the expert for one full episode from ``reset(seed)``.

    With ``noise`` (a :class:`DemoNoise`, or a number: its ``sigma``, independent per step) the env
    executes the expert's action plus the episode's noise (clipped to the action space), while the
    episode stores the expert's own action: the label at each state the noisy rollout visited.
    An expert with a ``noise_scale`` attribute (read after each ``act``; see
    :class:`~evalkit.envs.base.Expert`) scales that step's noise by it.
    """
    spec = suite.task_spec(task)
    env.reset(seed)
    expert.reset(env)
    noise = DemoNoise.of(noise)
    draw = noise.stream(seed) if noise else None
    low, high = np.asarray(spec.action_low, np.float32), np.asarray(spec.action_high, np.float32)
    states, actions, proprio, steps = [], [], [], []
    for _ in range(spec.horizon):
        states.append(env.get_state())
        proprio.append(env.proprio())
        a = np.asarray(expert.act(env), dtype=np.float32)
        actions.append(a)
        if draw is not None:
            scale = float(getattr(expert, "noise_scale", 1.0))
            executed = np.clip(a + scale * draw(a.shape), low, high).astype(np.float32)
        else:
            executed = a
        steps.append(env.step(executed))
    return Episode(
        seed,
        np.stack(states).astype(np.float64),
        np.stack(actions).astype(np.float32),
        np.stack(proprio).astype(np.float32).reshape(spec.horizon, spec.proprio_dim),
        suite.episode_metrics(steps, task=task),
    )


def ensure_demos(suite: Suite, task: str, n: int, max_attempts_factor: int | None = None,
                 progress: bool = True, noise: float | DemoNoise = 0.0, num_workers: int | None = 0) -> DemoSet:
    """The first ``n`` demos of ``task``, recording (or extending) the stored file as needed.

    ``noise``: the execution noise of :func:`record_episode` (:meth:`DemoNoise.from_protocol`); demos
    with noise are stored under their own name (:func:`demo_expert_name`).
    ``num_workers``: processes that record episodes (:class:`evalkit.demo_workers.DemoWorkers`;
    ``None``: one per core; ``0`` or ``1``: in this process). The stored file is the same either
    way: attempts are made and kept in seed order, and an episode depends only on its seed.

    Raises:
        EvalkitError: the expert kept fewer than ``n`` episodes in ``max_attempts_factor * n`` tries
            (default: the suite's :meth:`~evalkit.envs.base.Suite.demo_attempts_factor`).
    """
    if max_attempts_factor is None:
        max_attempts_factor = suite.demo_attempts_factor(task)
    expert = suite.make_expert(task)
    noise = DemoNoise.of(noise)
    name = demo_expert_name(expert.name, noise)
    path = demo_path(suite, task, name)
    with file_lock(path):
        demos = load_demos(path) or DemoSet(suite.name, task, name, suite.benchmark_tag(), [], 0)
        if len(demos.episodes) >= n:
            return demos.head(n)
        t0 = time.perf_counter()
        limit = max_attempts_factor * n
        with _recorder(suite, task, expert, noise, num_workers, n - len(demos.episodes)) as record:
            episodes = record(itertools.count(DEMO_SEED_BASE + demos.attempts))
            bar = progress_bar(total=n, initial=len(demos.episodes), desc=f"demos {suite.name}/{task}",
                               unit="demo", enabled=progress, leave=False)
            saved = time.perf_counter()
            try:
                while len(demos.episodes) < n and demos.attempts < limit:
                    ep = next(episodes)
                    demos.attempts += 1
                    if suite.keep_demo(ep.metrics):
                        demos.episodes.append(ep)
                        bar.update(1)
                    bar.set_postfix(success=f"{demos.success_rate:.2f}")
                    if time.perf_counter() - saved >= SAVE_EVERY_S:  # a kill loses at most this much work
                        save_demos(demos, path)
                        saved = time.perf_counter()
            finally:
                bar.close()
        save_demos(demos, path)
        log.info("%s/%s: expert kept %d of %d episodes (%.1f%%) in %.1fs", suite.name, task,
                 len(demos.episodes), demos.attempts, 100 * demos.success_rate, time.perf_counter() - t0)
        if len(demos.episodes) < n:
            raise EvalkitError(
                f"{suite.name}/{task}: the expert succeeded on only {len(demos.episodes)} of "
                f"{demos.attempts} episodes; {n} demos needed"
            )
        return demos.head(n)


@contextlib.contextmanager
def _recorder(suite: Suite, task: str, expert: Any, noise: DemoNoise, num_workers: int | None,
              wanted: int) -> Iterator[Callable[[Iterator[int]], Iterator[Episode]]]:
    """A function from reset seeds to their expert episodes (in order), in this process or in a
    pool of workers (:func:`demo_workers`)."""
    workers = demo_workers(num_workers, wanted)
    if workers:
        from evalkit.demo_workers import DemoWorkers

        with DemoWorkers(suite, task, workers, noise=noise) as pool:
            yield lambda seeds: pool.run((("record", s) for s in seeds), describe=lambda s: f"seed {s}")
        return
    env = suite.make_env(task, render=None)
    try:
        yield lambda seeds: (record_episode(suite, env, expert, task, s, noise=noise) for s in seeds)
    finally:
        env.close()


def demo_workers(num_workers: int | None, jobs: int) -> int:
    """Worker processes for ``jobs`` demo episodes: as rollouts (:func:`evalkit.workers.resolve_num_workers`),
    but ``0`` where that leaves one: a single worker would only add its start-up."""
    from evalkit.workers import resolve_num_workers

    workers = resolve_num_workers(num_workers, jobs)
    return workers if workers >= 2 else 0


def render_episode(env: Any, episode: Episode, camera: str, progress: bool = False) -> np.ndarray:
    """Re-render an episode's frames from its stored states: ``uint8 [T, H, W, 3]``."""
    env.reset(episode.seed)
    frames = []
    for state in tqdm(episode.states, desc=f"render demo frames [{camera}]", unit="frame", disable=not progress,
                      leave=False):
        env.set_state(state)
        frames.append(env.render(camera))
    return np.stack(frames)


def frame_cache_path(suite: Suite, task: str, camera: str, render: RenderSettings, episode: Episode) -> Path:
    """Cache file of one episode's frames for one camera and render setting."""
    key = stable_hash({"tag": suite.benchmark_tag(), "task": task, "camera": camera,
                       "render": render.quality(), "episode": episode.fingerprint()})
    return subdir("frames", suite.name, task, camera) / f"{key}.npy"


def episode_frames(suite: Suite, env: Any, task: str, camera: str, render: RenderSettings, episode: Episode,
                   cache: bool = True, progress: bool = False,
                   rendered: Callable[[], np.ndarray] | None = None) -> np.ndarray:
    """An episode's frames, from the frame cache or re-rendered (and cached when ``cache``).

    ``rendered``: gives the episode's frames rendered elsewhere (a demo worker,
    :class:`evalkit.demo_workers.DemoWorkers`) instead of rendering them with ``env``.
    """
    def render_now() -> np.ndarray:
        return np.asarray(rendered()) if rendered is not None else render_episode(env, episode, camera, progress)

    if not cache:
        return render_now()
    path = frame_cache_path(suite, task, camera, render, episode)
    found = load_checked(path, finite=False)  # uint8 frames, verified against their checksum
    if found is not None and found.shape[0] == len(episode.states):
        return found
    if found is not None:
        move_aside(path, f"{found.shape[0]} frames for an episode of {len(episode.states)} steps")
    with file_lock(path):
        found = load_checked(path, finite=False)
        if found is not None and found.shape[0] == len(episode.states):
            return found
        frames = render_now()
        save_checked_npy(path, frames)
    return frames
