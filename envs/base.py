"""The interface every simulator suite implements.

A :class:`Suite` names its tasks and cameras, makes :class:`TaskEnv` instances, says what
the proprioception is, how an episode is scored, and brings a scripted or planner expert
that makes demonstrations. Code outside a suite's own module never branches on the
suite's name: everything suite-specific goes through this interface.

Environments are deterministic given the reset seed, and expose their full simulator state
(``get_state``/``set_state``) so demonstrations can be stored as states and re-rendered for
any camera and resolution.
"""

from __future__ import annotations

import abc
import importlib
from dataclasses import dataclass, field
from pathlib import Path
from importlib.metadata import PackageNotFoundError, version
from collections.abc import Mapping
from typing import Any, ClassVar, Protocol, Sequence

import numpy as np

from evalkit.errors import EvalkitError, MissingExtraError, UnknownNameError
from evalkit.render import RenderSettings, preload_llvm_users


@dataclass(frozen=True)
class TaskSpec:
    """Static facts about one task.

    Attributes:
        suite: Suite name.
        name: Task name as used on the command line.
        horizon: Steps per episode.
        action_dim: Size of the action vector.
        proprio_dim: Size of the proprioception vector (0 for none).
        action_low: Lower bound of each action entry.
        action_high: Upper bound of each action entry.
        goal_image: The policy is conditioned on a goal image's embedding
            (:meth:`TaskEnv.goal_frame`), appended after the frame embeddings.
    """

    suite: str
    name: str
    horizon: int
    action_dim: int
    proprio_dim: int
    action_low: float = -1.0
    action_high: float = 1.0
    goal_image: bool = False


@dataclass
class StepResult:
    """What one environment step reports.

    Attributes:
        reward: The simulator's reward for the step.
        success: The suite's per-step success flag.
        info: Anything else the suite wants to keep (floats only, for records).
        done: The environment ends the episode here (the original env's ``done``, e.g. Adroit
            pen when the pen drops); evaluations stop the episode after this step where the
            protocol's ``eval.stop_on_done`` says so.
    """

    reward: float
    success: bool
    info: dict[str, float] = field(default_factory=dict)
    done: bool = False


class TaskEnv(abc.ABC):
    """One instance of one task, stepped by evalkit; deterministic for a reset seed.

    A suite implements :meth:`_reset` and :meth:`_step`; :meth:`reset` and :meth:`step` are the
    template every suite shares (as Gymnasium's wrappers enforce the order of calls): ``step``
    refuses to run before an episode has started, checks the action's size, and clips it to
    the task's bounds before the suite's ``_step`` sees it.
    """

    spec: TaskSpec
    _started: bool = False
    """An episode has started (:meth:`reset`, or a suite's own way to start one from a state)."""

    def reset(self, seed: int) -> None:
        """Start an episode; the same seed gives the same start state."""
        self._reset(int(seed))
        self._started = True

    def step(self, action: np.ndarray) -> StepResult:
        """Apply one action (``[action_dim]``), clipped to ``[action_low, action_high]``."""
        if not self._started:
            raise EvalkitError(f"{self.spec.suite} {self.spec.name}: call reset(seed) before step()")
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (self.spec.action_dim,):
            raise EvalkitError(f"{self.spec.suite} {self.spec.name} action must have {self.spec.action_dim} "
                               f"entries, got {a.shape[0]}")
        return self._step(np.clip(a, self.spec.action_low, self.spec.action_high))

    @property
    def dt(self) -> float:
        """Simulated seconds per step (the control step); Gymnasium's ``render_fps`` is ``1 / dt``."""
        raise NotImplementedError(f"{type(self).__name__} does not say its control step (dt)")

    @abc.abstractmethod
    def _reset(self, seed: int) -> None:
        """Start the episode of ``seed`` (the suite's part of :meth:`reset`)."""

    @abc.abstractmethod
    def _step(self, action: np.ndarray) -> StepResult:
        """Apply one checked, clipped ``float64 [action_dim]`` action (the suite's part of :meth:`step`)."""

    @abc.abstractmethod
    def proprio(self) -> np.ndarray:
        """Proprioception now, ``float32 [proprio_dim]``."""

    @abc.abstractmethod
    def get_state(self) -> np.ndarray:
        """Full simulator state now, a flat ``float64`` vector."""

    @abc.abstractmethod
    def set_state(self, state: np.ndarray) -> None:
        """Restore a state from :meth:`get_state` of an episode started with the same seed.

        The caller first calls ``reset(seed)`` with that episode's seed (which restores
        anything seed-dependent outside the state vector, such as object placements stored
        in the model), then ``set_state`` for each step.
        """

    @abc.abstractmethod
    def render(self, camera: str) -> np.ndarray:
        """The current frame from ``camera`` as ``uint8 [H, W, 3]``, correctly oriented."""

    def observation(self) -> np.ndarray | None:
        """The simulator's own observation vector (for experts); ``None`` if not exposed."""
        return None

    def state_observations(self, seed: int, states: np.ndarray) -> np.ndarray:
        """The :meth:`observation` at each stored state of an episode started with ``seed``.

        What the state oracle (``backbone=state``) trains on: ``float64 [T, D]``, equal to the
        observations the live episode saw. The default restores each state and reads the
        observation (a first state equal to the reset's is read as the reset left it, as the live
        episode read it); a suite whose observation also depends on the past (MetaWorld's
        previous-frame half) overrides it.
        """
        self.reset(seed)
        start = self.get_state()
        out = []
        for i, state in enumerate(states):
            if i or not np.array_equal(state, start):  # a demo's first state is its reset's: read as reset
                self.set_state(state)
            obs = self.observation()
            if obs is None:
                raise EvalkitError(f"{self.spec.suite}/{self.spec.name} exposes no observation(): "
                                   "backbone=state cannot run on it")
            out.append(np.asarray(obs, dtype=np.float64))
        return np.stack(out)

    def goal_frame(self, camera: str) -> np.ndarray | None:
        """This episode's goal image from ``camera`` (after ``reset``), ``uint8 [H, W, 3]``.

        Tasks whose :attr:`TaskSpec.goal_image` is set return it (it depends only on the reset
        seed, so demos re-render it from their seed); the others return ``None``.
        """
        return None

    def close(self) -> None:
        """Release renderers and simulator resources."""


class Expert(Protocol):
    """A scripted or planner policy that makes demonstrations.

    An expert may also have a ``noise_scale`` attribute (a float, read after each :meth:`act`):
    the fraction of the demos' execution noise (``protocol.demo_noise``) that the action just
    returned gets, for example less in a contact move that the full noise spoils
    (:func:`evalkit.demos.record_episode`). Without it every step gets all of the noise.
    """

    name: str

    def reset(self, env: TaskEnv) -> None:
        """Called after ``env.reset``."""

    def act(self, env: TaskEnv) -> np.ndarray:
        """The action to take in ``env``'s current state."""


class Suite(abc.ABC):
    """A simulator suite: its tasks, cameras, environments, scoring and expert.

    Class attributes are plain data so that listing suites imports no simulator; the
    simulator is imported inside :meth:`make_env` and friends.
    """

    name: ClassVar[str]
    tasks: ClassVar[tuple[str, ...]]
    cameras: ClassVar[tuple[str, ...]]
    default_camera: ClassVar[str]
    protocol_cameras: ClassVar[tuple[str, ...]] = ()
    """The cameras a run without ``camera=`` evaluates, one record each (the original
    protocol's, e.g. Franka Kitchen's left and right); empty: the default camera only."""
    extra: ClassVar[str] = ""
    """The pip extra that installs the simulator: ``pip install 'evalkit[<extra>]'`` (empty: the
    suite's own package brings it, as a plug-in suite's does)."""
    metrics: ClassVar[tuple[str, ...]]
    """Episode metrics this suite reports; the first is the primary one (what tables show, and
    what selects the "highest" evaluation)."""
    lower_is_better: ClassVar[tuple[str, ...]] = ()
    """Metrics where a smaller value is better (e.g. a distance): never maximised."""
    import_notices: ClassVar[tuple[str, ...]] = ()
    """Keys of ``farama_notifications`` entries (notices printed when a simulator package is
    imported) that concern only this suite: commands that run none of its tasks drop them."""
    gym_name: ClassVar[str] = ""
    """The suite's part of its Gymnasium ids, ``evalkit/<gym_name>-<task>-v0`` (empty: :attr:`name`)."""
    policy: ClassVar[str] = "cortexbench"
    """The policy ``policy=auto`` selects for this suite (a name of the ``policy`` config group)."""
    protocols: ClassVar[Mapping[str, Mapping[str, Any]]] = {}
    """The suite's own values for each protocol, in :class:`evalkit.config.ProtocolConfig`'s
    fields (nested: ``{"paper": {"demos": 100, "eval": {"episodes": 10}}}``): they override the
    generic protocol (``protocol=<name>``); a ``tasks`` section maps a task to values merged over
    the suite's (where an original protocol differs per task), and ``protocol.*`` arguments win
    over both. Resolution checks them against ``ProtocolConfig`` (an unknown field or a wrong
    type is an error naming it). The command line shows them as ``suite.protocols.<name>.*``."""

    # --- names -------------------------------------------------------------------------
    def check_task(self, task: str) -> str:
        """Return ``task`` or raise an error listing the valid tasks."""
        if task not in self.tasks:
            raise UnknownNameError(f"{self.name} task", task, self.tasks)
        return task

    def check_camera(self, camera: str) -> str:
        """Return ``camera`` or raise an error listing the valid cameras."""
        if camera not in self.cameras:
            raise UnknownNameError(f"{self.name} camera", camera, self.cameras)
        return camera

    def run_cameras(self) -> tuple[str, ...]:
        """The cameras a run evaluates when none is named."""
        return self.protocol_cameras or (self.default_camera,)

    @property
    def primary_metric(self) -> str:
        """The metric that "highest" and "final" refer to in tables."""
        return self.metrics[0]

    requires: ClassVar[tuple[str, ...]] = ()
    """Modules the simulator needs (imported by :meth:`check_available`)."""
    packages: ClassVar[tuple[str, ...]] = ()
    """Distributions whose versions go into records and the benchmark id (:meth:`versions`)."""
    uses_gl: ClassVar[bool] = True
    """Whether frames come from evalkit's MuJoCo renderer (EGL/OSMesa, checked before a run); a
    suite with its own renderer sets ``False`` and names it in :meth:`render_tag`."""

    # --- simulator -----------------------------------------------------------------------
    def check_available(self) -> None:
        """Import the simulator; raise :class:`~evalkit.errors.MissingExtraError` if absent.

        triton is imported first (:func:`~evalkit.render.preload_llvm_users`): a simulator may load
        Mesa's LLVM at import (dm_control does, with ``MUJOCO_GL=egl``), and triton imported after
        that crashes the process.
        """
        preload_llvm_users()
        try:
            for module in self.requires:
                importlib.import_module(module)
        except ImportError as exc:
            raise MissingExtraError(self.name, self.extra, exc) from exc

    def versions(self) -> dict[str, str]:
        """Versions of the simulator packages, for records and the benchmark id."""
        out = {}
        for pkg in self.packages:
            try:
                out[pkg] = version(pkg)
            except PackageNotFoundError as exc:
                raise MissingExtraError(self.name, self.extra, exc) from exc
        return out

    @abc.abstractmethod
    def benchmark_tag(self) -> str:
        """A short id of the simulator and assets, e.g. ``metaworld3.1.1-mujoco3.3.0``."""

    def render_tag(self, render: RenderSettings) -> str:
        """How frames are made, for the benchmark id: the MuJoCo render settings by default."""
        return render.tag()

    @abc.abstractmethod
    def task_spec(self, task: str) -> TaskSpec:
        """Static facts about ``task``."""

    @abc.abstractmethod
    def make_env(self, task: str, render: RenderSettings | None = None) -> TaskEnv:
        """A new environment for ``task``; ``render=None`` makes one that cannot render."""

    @abc.abstractmethod
    def make_expert(self, task: str) -> Expert:
        """The expert that makes demonstrations for ``task``."""

    @abc.abstractmethod
    def episode_metrics(self, steps: Sequence[StepResult], task: str) -> dict[str, float]:
        """Score one finished episode of ``task`` (it may have ended before the horizon on
        ``done``); keys are :attr:`metrics`."""

    def keep_demo(self, metrics: dict[str, float]) -> bool:
        """Whether an expert episode is good enough to keep as a demonstration."""
        return bool(metrics[self.primary_metric] > 0)

    def expert_note(self, task: str) -> str | None:
        """Why the task's expert stays below the usual bar, if it does (records and report
        footnotes carry it beside the measured rate); ``None`` for the others."""
        return None

    def demo_attempts_factor(self, task: str) -> int:
        """Expert episodes tried per demonstration wanted before recording gives up (default 4:
        an expert must keep at least a quarter of its episodes)."""
        return 4

    def describe(self) -> dict[str, Any]:
        """What ``evalkit list`` prints for this suite."""
        return {
            "tasks": list(self.tasks),
            "cameras": list(self.cameras),
            "default_camera": self.default_camera,
            "metrics": list(self.metrics),
        }

    def load_external_demos(self, path: Path, task: str, camera: str) -> Any:
        """Load demonstrations recorded by another harness (suites that support it override)."""
        raise EvalkitError(f"suite {self.name!r} does not read external demo files")
