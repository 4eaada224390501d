"""What every MuJoCo-driven suite shares: env preparation, exact state save/restore, a lazily made
renderer, and :class:`MujocoTaskEnv`, the base of their task envs.

A stored state is MuJoCo's ``mjSTATE_INTEGRATION`` vector (time, qpos, qvel, act, ctrl,
warm start, ...). Restoring it runs a forward pass that keeps the stored solver warm start,
so ``get_state`` after ``set_state`` is bitwise the stored state and stepping on from a
restored state is identical to the live run.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from evalkit.envs.base import TaskEnv
from evalkit.errors import EvalkitError
from evalkit.render import RenderSettings, SceneRenderer, configure_gl


def prepare_env(suite: Any, task: str, render: RenderSettings | None) -> None:
    """Before an env is made: check the task, bind MuJoCo's GL backend (it binds on import), import the simulator."""
    suite.check_task(task)
    if render is not None:
        configure_gl(render.backend)
    suite.check_available()


def integration_spec() -> int:
    """``mjSTATE_INTEGRATION``: everything the integrator needs to continue exactly."""
    import mujoco

    return int(mujoco.mjtState.mjSTATE_INTEGRATION)


def state_size(model: Any) -> int:
    """Entries of :func:`read_state` for ``model``."""
    import mujoco

    return int(mujoco.mj_stateSize(model, integration_spec()))


def read_state(model: Any, data: Any) -> np.ndarray:
    """The integration state as a flat ``float64`` vector."""
    import mujoco

    state = np.empty(state_size(model), dtype=np.float64)
    mujoco.mj_getState(model, data, state, integration_spec())
    return state


def write_state(model: Any, data: Any, state: np.ndarray, where: str) -> None:
    """Restore a :func:`read_state` vector, then a forward pass keeping the warm start.

    Raises:
        EvalkitError: the vector does not fit ``model`` (``where`` names the env).
    """
    import mujoco

    state = np.asarray(state, dtype=np.float64).reshape(-1)
    expected = state_size(model)
    if state.shape[0] != expected:
        raise EvalkitError(f"{where}: state has {state.shape[0]} entries, expected {expected} "
                           "(a state from another model or MuJoCo version?)")
    mujoco.mj_setState(model, data, state, integration_spec())
    forward_keeping_warmstart(model, data)


def forward_keeping_warmstart(model: Any, data: Any) -> None:
    """``mj_forward``, leaving the state untouched.

    MuJoCo's forward pass rewrites ``qacc_warmstart`` (part of the stored state) with the
    constraint solver's result, so a plain forward after ``mj_setState`` would perturb the
    state by ~1e-13 and the physics that follows.
    """
    import mujoco

    warmstart = data.qacc_warmstart.copy()
    mujoco.mj_forward(model, data)
    data.qacc_warmstart[:] = warmstart


class LazyRenderer:
    """A :class:`~evalkit.render.SceneRenderer` made on the first frame (GL context and all)."""

    def __init__(self, model: Any, settings: RenderSettings | None, where: str):
        self.model = model
        self.settings = settings
        self.where = where
        self._renderer: SceneRenderer | None = None

    def render(self, data: Any, camera: Any) -> np.ndarray:
        """``uint8 [H, W, 3]`` from ``camera`` (a name, id or camera object)."""
        if self.settings is None:
            raise EvalkitError(f"{self.where}: this env was made without render settings "
                               "(make_env(task, render=RenderSettings(...)) to render)")
        if self._renderer is None:
            self._renderer = SceneRenderer(self.model, self.settings)
        return self._renderer.render(data, camera)

    def close(self) -> None:
        """Release the GL context (a later frame makes a new one)."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


class MujocoTaskEnv(TaskEnv):
    """The base of a task env simulated by MuJoCo.

    It declares what experts and tools may read of it, :attr:`model` and :attr:`data`, and
    gives every such suite the same exact state (``mjSTATE_INTEGRATION``: :func:`read_state`,
    :func:`write_state`), the same lazily made renderer and the same camera check. A subclass
    starts its constructor with ``self._setup_mujoco(suite, task, render, build_model)``
    (``build_model()`` returns the ``MjModel``; it is called once the GL backend is bound, so
    MuJoCo is imported only then) and implements ``_reset`` and ``_step``;
    it extends :meth:`get_state`/:meth:`set_state` where its episodes keep more than MuJoCo's
    state (Adroit's per-episode model values).
    """

    model: Any
    """The ``mujoco.MjModel`` (read-only for experts)."""
    data: Any
    """The ``mujoco.MjData`` of the running episode (read-only for experts)."""

    def _setup_mujoco(self, suite: Any, task: str, render: RenderSettings | None,
                      build_model: Callable[[], Any]) -> Any:
        """Check the task and bind the GL backend (:func:`prepare_env`), then keep the suite, task,
        spec, the model ``build_model()`` gives, a fresh ``MjData`` of it and the renderer (its GL
        context on first use). Returns the ``mujoco`` module."""
        prepare_env(suite, task, render)
        import mujoco

        model = build_model()
        self._suite = suite
        self.task = task
        self.spec = suite.task_spec(task)
        self.model = model
        self.data = mujoco.MjData(model)
        self._frames = LazyRenderer(model, render, f"{suite.name} {task}")
        return mujoco

    def get_state(self) -> np.ndarray:
        """MuJoCo's ``mjSTATE_INTEGRATION`` state (time, qpos, qvel, act, ctrl, warm start, ...)."""
        return read_state(self.model, self.data)

    def set_state(self, state: np.ndarray) -> None:
        """Restore a state from :meth:`get_state` (after ``reset`` with the episode's seed)."""
        write_state(self.model, self.data, state, f"{self._suite.name} {self.task}")

    def render_camera(self, camera: str) -> Any:
        """What the renderer is given for ``camera`` (a name; a suite with free cameras maps it)."""
        return camera

    def render(self, camera: str) -> np.ndarray:
        """The current frame from ``camera``, ``uint8 [H, W, 3]``, upright."""
        self._suite.check_camera(camera)
        return self._frames.render(self.data, self.render_camera(camera))

    def close(self) -> None:
        """Close the renderer."""
        self._frames.close()
