"""A cell's demos and what its policy learns from: the demo episodes (the suite expert's, or an
external file's), their embeddings (from the cache, or rendered and embedded now; the simulator's
observations for the state oracle), goal-image embeddings, and the BC dataset built from them.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from evalkit.cache import EmbeddingCache
from evalkit.demo_workers import DemoFrames
from evalkit.demos import DemoNoise, DemoSet, demo_workers, ensure_demos, frame_cache_path
from evalkit.entries import require_finite
from evalkit.errors import EvalkitError
from evalkit.train import BCDataset

if TYPE_CHECKING:
    from evalkit.runner import CellSpec


def demo_state_observations(spec: CellSpec, demos: DemoSet, times: dict[str, float]) -> list[np.ndarray]:
    """Per-episode simulator observations ``[T, D]`` of the demos: the state oracle's embeddings.

    Read from the stored states (:meth:`~evalkit.envs.base.TaskEnv.state_observations`); nothing
    is rendered or cached (it costs about a simulator step per frame).
    """
    t0 = time.perf_counter()
    env = spec.suite.make_env(spec.task, render=None)
    try:
        out = [env.state_observations(ep.seed, ep.states).astype(np.float32) for ep in demos.episodes]
    finally:
        env.close()
    times["embed"] += time.perf_counter() - t0
    return out


def demo_embeddings(spec: CellSpec, demos: DemoSet, cache: EmbeddingCache, times: dict[str, float]) -> list[np.ndarray]:
    """Per-episode embeddings of the demos, from the cache or rendered and embedded now (the
    episodes to render are rendered ahead by ``num_workers`` demo workers while this process embeds)."""
    from evalkit.progress import progress as progress_bar

    def missing(ep: Any) -> bool:
        entry = cache.path(cache.key_data(spec.backbone, spec.suite, spec.task, spec.camera, spec.render, ep))
        return not entry.exists() and not (spec.cache_frames and frame_cache_path(
            spec.suite, spec.task, spec.camera, spec.render, ep).exists())

    ahead = [ep for ep in demos.episodes if missing(ep)]
    out = []
    bar = progress_bar(demos.episodes, desc=f"demo embeddings {spec.task} [{spec.camera}]", unit="episode",
                       enabled=spec.progress, leave=False)
    t0 = time.perf_counter()
    with DemoFrames(spec.suite, spec.task, spec.camera, spec.render, spec.cache_frames, ahead,
                    demo_workers(spec.num_workers, len(ahead)), progress=spec.progress) as source:
        times["render"] += time.perf_counter() - t0  # the pool's start-up
        try:
            for ep in bar:
                def frames(ep=ep) -> np.ndarray:
                    t0 = time.perf_counter()
                    f = np.asarray(source(ep))
                    times["render"] += time.perf_counter() - t0  # with workers: the wait for them
                    return f

                t0 = time.perf_counter()
                before = times["render"]
                emb = cache.get_or_compute(spec.backbone, spec.suite, spec.task, spec.camera, spec.render, ep, frames)
                times["embed"] += time.perf_counter() - t0 - (times["render"] - before)
                out.append(emb)
                bar.set_postfix(cached=cache.stats.hits, computed=cache.stats.computed)
        finally:
            bar.close()
    return out


def demo_goal_embeddings(spec: CellSpec, demos: DemoSet, cache: EmbeddingCache,
                         times: dict[str, float]) -> list[np.ndarray]:
    """Per-episode goal-image embeddings ``[D]`` (tasks with ``TaskSpec.goal_image``), re-rendered from the seed.

    Cached like demo frames, under the camera name ``<camera>@goal``.
    """
    env = None
    out = []
    try:
        for ep in demos.episodes:
            def frames(ep=ep) -> np.ndarray:
                nonlocal env
                t0 = time.perf_counter()
                if env is None:
                    env = spec.suite.make_env(spec.task, render=spec.render)
                env.reset(ep.seed)
                goal = env.goal_frame(spec.camera)
                if goal is None:
                    raise EvalkitError(f"{spec.suite.name}/{spec.task} declares a goal image but goal_frame() "
                                       "returned None")
                times["render"] += time.perf_counter() - t0
                return np.asarray(goal)[None]

            t0 = time.perf_counter()
            before = times["render"]
            emb = cache.get_or_compute(spec.backbone, spec.suite, spec.task, f"{spec.camera}@goal", spec.render,
                                       ep, frames)
            times["embed"] += time.perf_counter() - t0 - (times["render"] - before)
            out.append(np.asarray(emb)[0])
    finally:
        if env is not None:
            env.close()
    return out


def external_goal_embeddings(spec: CellSpec, demos: Any) -> list[np.ndarray]:
    """Goal-image embeddings ``[D]`` of external demos whose episodes carry a ``goal_frame``."""
    from evalkit.cache import embed_frames

    out = []
    for ep in demos.episodes:
        goal = ep.goal_frame
        if goal is None:
            raise EvalkitError(f"{spec.suite.name}/{spec.task} needs a goal image per demo; "
                               f"external episode {ep.index} has none")
        out.append(embed_frames(spec.backbone, np.asarray(goal)[None])[0])
    return out


@dataclass
class TrainingData:
    """The demos of a cell and what the policy learns from."""

    demos: Any  # DemoSet, or the external demos
    dataset: BCDataset
    embed_dim: int  # the backbone's, or the task's observation size (state oracle)
    goal_dim: int  # 0 without goal images; the policy input is [frames ++ goal ++ proprio]
    cache_stats: dict[str, Any]


def training_data(spec: CellSpec, times: dict[str, float]) -> TrainingData:
    """The cell's demos and their embeddings (state observations for the state oracle), checked finite."""
    suite, task = spec.suite, spec.task
    goal_image = suite.task_spec(task).goal_image
    t0 = time.perf_counter()
    cache = EmbeddingCache(progress=spec.progress)
    state_oracle = spec.backbone.inputs == "state"
    if spec.demos_path:  # frames come from the file (e.g. R3M pickles), not from re-rendering
        from evalkit.external_demos import external_embeddings

        demos = suite.load_external_demos(Path(spec.demos_path), task, spec.camera).head(spec.protocol.demos)
        times["demos"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        embeddings = external_embeddings(spec.backbone, demos, cache.stats)
        goals = external_goal_embeddings(spec, demos) if goal_image else None
        times["embed"] = time.perf_counter() - t0
    else:
        demos = ensure_demos(suite, task, spec.protocol.demos, progress=spec.progress,
                             noise=DemoNoise.from_protocol(spec.protocol),
                             num_workers=spec.num_workers).first_steps(spec.protocol.demo_max_steps)
        times["demos"] = time.perf_counter() - t0
        if state_oracle:  # the simulator's observation at every stored state; nothing rendered
            embeddings, goals = demo_state_observations(spec, demos, times), None  # the observation holds the goal
        else:
            embeddings = demo_embeddings(spec, demos, cache, times)
            goals = demo_goal_embeddings(spec, demos, cache, times) if goal_image else None
    source = f"demos {demos.path}" if getattr(demos, "path", None) else f"demos of {suite.name}/{task}"
    for ep, emb in zip(demos.episodes, embeddings):  # nothing non-finite reaches training
        require_finite(emb, f"{'observations' if state_oracle else 'embeddings'} of {source}, episode seed "
                            f"{getattr(ep, 'seed', getattr(ep, 'index', '?'))}")
        require_finite(ep.proprio, f"proprioception in {source}")
        require_finite(ep.actions, f"actions in {source}")
    dataset = BCDataset.from_episodes(embeddings, [e.proprio for e in demos.episodes],
                                      [e.actions for e in demos.episodes], goals)
    return TrainingData(demos, dataset, int(dataset.embeddings.shape[1]),
                        0 if goals is None else int(dataset.goals.shape[1]), cache.stats.__dict__)
