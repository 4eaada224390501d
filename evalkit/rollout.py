"""Policy rollouts: several environments stepped together, one batched embedding call per step."""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from evalkit.backbones.base import Backbone
from evalkit.entries import require_finite
from evalkit.errors import EvalkitError
from evalkit.envs.base import StepResult, Suite
from evalkit.policies.bc import BCPolicy, conditioning
from evalkit.progress import progress as progress_bar
from evalkit.render import RenderSettings
from evalkit.workers import LocalEnvs, WorkerEnvs, resolve_num_workers

log = logging.getLogger(__name__)


@dataclass
class RolloutTimes:
    """Seconds spent inside rollouts, by kind of work. ``sim`` and ``render`` are summed over the
    worker processes where there are ``workers``; ``wait`` is the main process's time in
    environment calls (its own stepping and rendering, or waiting for the workers)."""

    sim: float = 0.0
    render: float = 0.0
    embed: float = 0.0
    policy: float = 0.0
    wait: float = 0.0
    workers: int = 0

    def as_dict(self) -> dict[str, float]:
        return {k: round(v, 3) for k, v in self.__dict__.items()}


@dataclass
class Evaluator:
    """Rolls out a BC policy on one task and camera with a pool of environments.

    Args:
        suite: The suite.
        task: The task.
        camera: The camera the backbone sees.
        render: Render settings.
        backbone: The frozen backbone.
        num_envs: Environments stepped together (each step: one batched ``embed``).
        num_workers: Processes that step and render the environments
            (:class:`evalkit.workers.WorkerEnvs`); ``0`` steps them in this process, ``None``
            one per usable core (at most one per environment). The episodes are the same either way.
        device: Torch device of the policy.
        progress: Show a progress bar.
        max_steps: End every episode after at most this many steps (``None``: the task's
            horizon); for benchmarks, which time a fixed number of steps.
        video_episodes: Keep the frames of the first ``video_episodes`` episodes of every
            :meth:`evaluate` call in :attr:`video_frames` (episode index -> ``uint8 [T, H, W, 3]``),
            for videos. 0 (the default) keeps none and costs nothing.
    """

    suite: Suite
    task: str
    camera: str
    render: RenderSettings
    backbone: Backbone
    num_envs: int
    num_workers: int | None = 0
    device: str = "cpu"
    progress: bool = True
    max_steps: int | None = None
    video_episodes: int = 0
    times: RolloutTimes = field(default_factory=RolloutTimes)
    video_frames: dict[int, np.ndarray] = field(default_factory=dict)
    _envs: LocalEnvs | WorkerEnvs | None = None

    def _pool(self, n: int) -> LocalEnvs | WorkerEnvs:
        """The environments of ``n`` episodes at once (made on first use, remade if more are needed)."""
        if isinstance(self._envs, WorkerEnvs) and self._envs.num_envs < n:
            self.close()
        if self._envs is None:
            state_oracle = self.backbone.inputs == "state"  # the observation is the embedding; nothing rendered
            camera = None if state_oracle else self.camera
            proprio = bool(self.suite.task_spec(self.task).proprio_dim)
            workers = resolve_num_workers(self.num_workers, n)
            self._envs = (WorkerEnvs(self.suite, self.task, self.render, camera, proprio, n, workers) if workers
                          else LocalEnvs(self.suite, self.task, self.render, camera, proprio))
            self.times.workers = workers
        return self._envs

    def close(self) -> None:
        """Close every environment of the pool (and stop its workers), keeping their times."""
        if self._envs is None:
            return
        try:
            if isinstance(self._envs, WorkerEnvs):
                self._envs.collect_times()
            self.times.sim += self._envs.times["sim"]
            self.times.render += self._envs.times["render"]
        finally:
            self._envs.close()
            self._envs = None

    def evaluate(self, policy: BCPolicy, seeds: list[int], label: str = "eval",
                 stop_on_done: bool = True) -> dict[str, Any]:
        """Run one episode per seed with the policy's mean action.

        With ``stop_on_done`` an episode ends at the step whose :class:`StepResult` says
        ``done`` (that step included), as mjrl's sampler ends a path; otherwise at the horizon.

        Returns:
            ``{"<metric>": mean, ..., "episodes": [{"seed": s, "<metric>": v, ...}, ...]}``.
        """
        spec = self.suite.task_spec(self.task)
        policy.eval()
        results: list[dict[str, Any]] = []
        self.video_frames = {}
        chunk = max(1, min(self.num_envs, len(seeds)))
        total = len(seeds) * self._horizon(spec)
        bar = progress_bar(total=total, desc=f"rollouts {label}", unit="step", enabled=self.progress, leave=False)
        try:
            for i in range(0, len(seeds), chunk):
                batch = seeds[i : i + chunk]
                results += self._run_batch(policy, batch, spec, bar, first=i, stop_on_done=stop_on_done)
        finally:
            bar.close()
        if not results:
            raise EvalkitError(f"{self.suite.name}/{self.task}: an evaluation needs at least one episode "
                               "(protocol.eval.episodes >= 1)")
        summary: dict[str, Any] = {}
        for m in self.suite.metrics:
            summary[m] = float(np.mean([r[m] for r in results]))
        summary["episodes"] = results
        return summary

    def _horizon(self, spec: Any) -> int:
        return min(spec.horizon, self.max_steps) if self.max_steps else spec.horizon

    def _run_batch(self, policy: BCPolicy, seeds: list[int], spec: Any, bar: Any,
                   first: int = 0, stop_on_done: bool = True) -> list[dict[str, Any]]:
        """Run the episodes of ``seeds`` side by side (the ``first``-th of the evaluation first) and
        return their results; the frames of those among the first :attr:`video_episodes` are kept."""
        envs = self._pool(len(seeds))
        k = policy.config.history if policy.config.fusion != "none" else 1
        t = time.perf_counter
        goals = self._start_episodes(envs, seeds, spec)
        state_oracle = self.backbone.inputs == "state"
        steps: list[list[StepResult]] = [[] for _ in seeds]
        history: torch.Tensor | None = None
        kept: dict[int, list[np.ndarray]] = {j: [] for j in range(len(seeds))
                                             if first + j < self.video_episodes and not state_oracle}
        alive = list(range(len(seeds)))  # episodes still running (all, unless one says done)
        horizon = self._horizon(spec)
        for step in range(horizon):
            if not alive:
                break
            t0 = t()
            emb, proprio, t1 = self._observe(envs, alive, step, kept)
            t2 = t()
            if history is None:
                history = emb[:, None].repeat(1, k, 1)
            else:
                history[alive] = torch.cat([history[alive, 1:], emb[:, None]], dim=1)
            actions = self._actions(policy, history[alive], goals[alive] if goals is not None else None, proprio, step)
            t3 = t()
            results = envs.step(alive, actions, more=step + 1 < horizon, stop_on_done=stop_on_done)
            for j, result in zip(alive, results):
                steps[j].append(result)
            t4 = t()
            self.times.embed += t2 - t1
            self.times.policy += t3 - t2
            self.times.wait += (t1 - t0) + (t4 - t3)
            bar.update(len(alive))
            if stop_on_done:
                ended = [j for j in alive if steps[j][-1].done]
                if ended:
                    bar.update(len(ended) * (horizon - step - 1))
                    alive = [j for j in alive if j not in ended]
        for j, frames in kept.items():
            self.video_frames[first + j] = np.stack(frames)
        return [self._episode_result(s, ep_steps) for s, ep_steps in zip(seeds, steps)]

    def _start_episodes(self, envs: LocalEnvs | WorkerEnvs, seeds: list[int], spec: Any) -> torch.Tensor | None:
        """Reset the environments to ``seeds``; for a task with a goal image (pixels only), return one
        goal-image embedding per episode (put before the proprioception), else ``None``."""
        t = time.perf_counter
        t0 = t()
        envs.reset(seeds)
        self.times.wait += t() - t0
        if not spec.goal_image or self.backbone.inputs == "state":
            return None
        goal_frames = envs.goal_frames(len(seeds))
        t1 = t()
        goals = self.backbone.embed(torch.from_numpy(goal_frames).permute(0, 3, 1, 2)).float()
        self.times.embed += t() - t1
        return goals

    def _observe(self, envs: LocalEnvs | WorkerEnvs, alive: list[int], step: int, kept: dict[int, list[np.ndarray]]
                 ) -> tuple[torch.Tensor, np.ndarray | None, float]:
        """The ``alive`` episodes' inputs at ``step``: their embeddings (the observations themselves for
        the state oracle; the frames of the episodes in ``kept`` appended there), checked finite, their
        proprioception, and the time at which embedding began."""
        t = time.perf_counter
        seen = envs.inputs(alive)
        state_oracle = self.backbone.inputs == "state"
        if state_oracle:
            t1 = t()
            emb = torch.from_numpy(seen.observations).float()
        else:
            for row, j in enumerate(alive):
                if j in kept:
                    kept[j].append(seen.pixels[row])
            t1 = t()
            emb = self.backbone.embed(torch.from_numpy(seen.pixels).permute(0, 3, 1, 2))
        require_finite(emb.numpy(), f"{'observations' if state_oracle else 'embeddings'} at step {step} of "
                                    f"{self.suite.name}/{self.task} rollouts (backbone {self.backbone.name}, "
                                    f"weights {self.backbone.weights.source})")
        return emb, seen.proprio, t1

    def _actions(self, policy: BCPolicy, history: torch.Tensor, goals: torch.Tensor | None,
                 proprio: np.ndarray | None, step: int) -> np.ndarray:
        """The policy's actions for embedding ``history`` ``[B, k, D]`` and the goals and proprioception
        of the same episodes, checked finite."""
        proprio_t = torch.from_numpy(proprio).float() if proprio is not None else None
        extra = conditioning(goals, proprio_t)
        with torch.inference_mode():
            actions = policy(history.to(self.device),
                             extra.to(self.device) if extra is not None else None).cpu().numpy()
        require_finite(actions, f"policy actions at step {step} of {self.suite.name}/{self.task} rollouts")
        return actions

    def _episode_result(self, seed: int, steps: list[StepResult]) -> dict[str, Any]:
        """One episode's entry in the results: its seed, the suite's metrics, return and steps."""
        metrics = self.suite.episode_metrics(steps, task=self.task)
        return {"seed": seed, **{m: float(v) for m, v in metrics.items()},
                "return": float(sum(r.reward for r in steps)), "steps": len(steps)}
