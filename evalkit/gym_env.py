"""Every suite task as a Gymnasium environment: ``gymnasium.make("evalkit/FrankaKitchen-light_on-v0")``.

Importing this module registers one id per task of every registered suite,
``evalkit/<Suite>-<task>-v0`` (each suite's :attr:`~evalkit.envs.Suite.gym_name`: ``MetaWorld``,
``FrankaKitchen``, ``DMC``, ``Adroit``, ``TriFinger``; a plug-in suite without one under its name). Gymnasium 1.x loads no plug-in
entry points, so either import it first or name it in the id, which makes Gymnasium import it:

    import gymnasium
    env = gymnasium.make("evalkit.gym_env:evalkit/FrankaKitchen-light_on-v0", camera="left_cap2")

:class:`EvalkitEnv` wraps the suite's own :class:`~evalkit.envs.base.TaskEnv` (no second copy of
any suite's logic):

- ``action_space``: ``Box(action_low, action_high, (action_dim,), float32)`` from the task spec;
  actions outside it are clipped by the task env, as in evalkit's evaluations.
- ``observation_space``: ``Dict`` of ``pixels`` (``uint8 [H, W, 3]`` from ``camera`` at
  ``width x height``; left out with ``pixels=False``), ``proprio`` (the suite's proprioception,
  ``float32``) and, for tasks conditioned on a goal image, ``goal`` (that image).
- ``reset(seed=s)`` starts the suite's episode of seed ``s`` (the same seeds as evalkit's
  evaluations); without a seed one is drawn from the env's ``np_random``.
- ``terminated`` is the suite's own end of episode (Adroit pen: the pen dropped); ``truncated``
  is set at the task's horizon. At the end of an episode ``info["episode_metrics"]`` holds the
  suite's scores of it and ``info["is_success"]`` its success rule (suites that have one).
- ``render_mode="rgb_array"``; ``metadata["render_fps"]`` is ``1 / dt`` of the control step.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from evalkit.envs import get_suite_class, list_suites
from evalkit.errors import EvalkitError
from evalkit.render import RenderSettings

VERSION = 0
"""The ``-v<N>`` of every id; raised when an env's spaces or dynamics change."""


def env_id(suite: str, task: str) -> str:
    """``evalkit/<Suite>-<task>-v0``."""
    return f"evalkit/{get_suite_class(suite).gym_name or suite}-{task}-v{VERSION}"


class EvalkitEnv(gymnasium.Env):
    """One evalkit task as a ``gymnasium.Env`` (see the module's description).

    Args:
        suite: Suite name (``franka_kitchen``).
        task: Task name (``light_on``).
        camera: Camera of ``pixels`` (default: the suite's first protocol camera).
        width: Frame width in pixels.
        height: Frame height in pixels.
        pixels: Observe frames (``False``: ``proprio`` (and ``goal``) only, nothing rendered
            but what :meth:`render` asks for).
        render_mode: ``"rgb_array"`` (the only one) or ``None``.
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(self, suite: str, task: str, camera: str | None = None, width: int = 224, height: int = 224,
                 pixels: bool = True, render_mode: str | None = "rgb_array"):
        if render_mode not in (None, "rgb_array"):
            raise EvalkitError(f"evalkit envs render rgb_array only, not {render_mode!r}")
        self._suite = get_suite_class(suite)()
        self._suite.check_available()
        self.task = self._suite.check_task(task)
        self.camera = self._suite.check_camera(camera) if camera else self._suite.run_cameras()[0]
        self.render_mode = render_mode
        self._pixels = bool(pixels)
        self._env = self._suite.make_env(self.task, RenderSettings(width=int(width), height=int(height)))
        self.task_spec = spec = self._suite.task_spec(self.task)
        self.metadata = {**self.metadata, "render_fps": round(1.0 / self._env.dt, 6)}
        self.action_space = spaces.Box(np.float32(spec.action_low), np.float32(spec.action_high),
                                       shape=(spec.action_dim,), dtype=np.float32)
        frame = spaces.Box(0, 255, shape=(int(height), int(width), 3), dtype=np.uint8)
        obs: dict[str, spaces.Space] = {}
        if self._pixels:
            obs["pixels"] = frame
        obs["proprio"] = spaces.Box(-np.inf, np.inf, shape=(spec.proprio_dim,), dtype=np.float32)
        if spec.goal_image:
            obs["goal"] = frame
        self.observation_space = spaces.Dict(obs)
        self._steps: list[Any] = []
        self._goal: np.ndarray | None = None
        self._t = 0

    def _observation(self) -> dict[str, np.ndarray]:
        out: dict[str, np.ndarray] = {}
        if self._pixels:
            out["pixels"] = np.ascontiguousarray(self._env.render(self.camera), dtype=np.uint8)
        out["proprio"] = np.asarray(self._env.proprio(), dtype=np.float32).reshape(-1)
        if self._goal is not None:
            out["goal"] = self._goal.copy()  # new data every call: callers keep what they get
        return out

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Start the suite's episode of ``seed`` (drawn from ``np_random`` when None)."""
        super().reset(seed=seed)
        episode_seed = int(seed) if seed is not None else int(self.np_random.integers(0, 2**31 - 1))
        self._env.reset(episode_seed)
        self._goal = (np.ascontiguousarray(self._env.goal_frame(self.camera), dtype=np.uint8)
                      if self.task_spec.goal_image else None)
        self._steps, self._t = [], 0
        return self._observation(), {"episode_seed": episode_seed}

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        """One control step; the episode's scores are in ``info`` at its end."""
        result = self._env.step(np.asarray(action, dtype=np.float64))
        self._steps.append(result)
        self._t += 1
        terminated = bool(result.done)
        truncated = not terminated and self._t >= self.task_spec.horizon
        info: dict[str, Any] = {"success": bool(result.success), **result.info}
        if terminated or truncated:
            metrics = self._suite.episode_metrics(self._steps, task=self.task)
            info["episode_metrics"] = metrics
            if "success" in metrics:
                info["is_success"] = bool(metrics["success"] > 0)
        return self._observation(), float(result.reward), terminated, truncated, info

    def render(self) -> np.ndarray | None:
        """The current frame from ``camera`` (``render_mode="rgb_array"``)."""
        if self.render_mode is None:
            return None
        return np.ascontiguousarray(self._env.render(self.camera), dtype=np.uint8)

    def close(self) -> None:
        """Close the task env (and its renderer)."""
        self._env.close()


def register_envs() -> list[str]:
    """Register ``evalkit/<Suite>-<task>-v0`` for every task of every registered suite (idempotent).

    Returns:
        The ids registered.
    """
    ids = []
    for suite in list_suites():
        cls = get_suite_class(suite)
        for task in cls.tasks:
            eid = env_id(suite, task)
            if eid not in gymnasium.registry:
                gymnasium.register(eid, entry_point="evalkit.gym_env:EvalkitEnv", kwargs={"suite": suite, "task": task})
            ids.append(eid)
    return ids


register_envs()
