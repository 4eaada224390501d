"""MetaWorld v3 (the five CortexBench tasks) behind evalkit's suite interface.

The simulator is imported only inside methods, so listing suites stays cheap.

Cameras. CortexBench renders MetaWorld from ``top_cap2``, a camera that exists only in a
fork of MetaWorld (``mode="targetbody"``, target body ``tablelink``, world position
``(0.0, 0.9, 0.6)``: suraj-nair-1/metaworld commit 4e896a5, ``xyz_base.xml``). evalkit
renders it as an equivalent free camera (:class:`evalkit.render.TargetBodyCamera`) without
changing the upstream model; a test
checks it pixel for pixel against the same camera compiled into the model. The upstream
cameras are rendered by name and oriented so that world "up" points up in the image
(checked from each camera's frame and by looking at saved frames):

============== ========== ===================================================================
camera         fix        why
============== ========== ===================================================================
top_cap2       none       free camera with world z up: upright by construction
topview        none       looks straight down; image up = world +y (away from the robot)
corner         rot 180    camera y axis points along world -z (upside down): ``img[::-1, ::-1]``
corner2        rot 180    same as ``corner``
corner3        rot 180    same as ``corner``
corner4        rot 180    same as ``corner``
behindGripper  none       tracks the hand; camera y axis ~ world +z, upright
gripperPOV     none       tracks the hand, looks down; image up = world +y
============== ========== ===================================================================

A 180 degree rotation (both axes reversed) is a proper rotation, so no view is mirrored.
CortexBench's own vertical flip (``[::-1]``) undid mujoco-py's bottom-up frames; MuJoCo's
``Renderer`` already returns top-down rows, so ``top_cap2`` needs no flip here.

Determinism. :meth:`MetaWorldTaskEnv.reset` draws MetaWorld's random reset vector (object
and goal placement) from ``np.random.default_rng(seed)`` and freezes it into the env, so an
episode depends on its seed only, never on the global NumPy RNG or on earlier episodes.

State. :meth:`MetaWorldTaskEnv.get_state` stores MuJoCo's ``mjSTATE_INTEGRATION`` state
(time, qpos, qvel, act, ctrl, applied forces, equality flags, mocap pose, warm start):
``mjSTATE_FULLPHYSICS`` alone would miss the mocap body that drives the hand. Per-episode
changes MetaWorld makes to the *model* (``body_pos`` of ``peg``/``box``/``drawer``,
``site_pos`` of ``pegTop``/``goal``) are restored by ``reset(seed)``, which the caller runs
before ``set_state``.
"""

from __future__ import annotations

import logging
from typing import Any, ClassVar, Sequence

import numpy as np

from evalkit.envs import register_suite
from evalkit.envs.base import Expert, StepResult, Suite, TaskSpec
from evalkit.envs.mujoco_state import LazyRenderer, MujocoTaskEnv, forward_keeping_warmstart, prepare_env
from evalkit.errors import EvalkitError
from evalkit.render import RenderSettings, TargetBodyCamera

log = logging.getLogger(__name__)

HORIZON = 500
"""Steps per episode (MetaWorld's ``max_path_length`` and CortexBench's horizon)."""

TOP_CAP2 = TargetBodyCamera(pos=(0.0, 0.9, 0.6), target_body="tablelink")
"""The CortexBench fork's ``top_cap2`` camera (world frame, looks at ``tablelink``)."""

_ROTATE_180 = frozenset({"corner", "corner2", "corner3", "corner4"})
"""Upstream cameras whose frames come out upside down (see the module table)."""

_INFO_KEYS = (
    "near_object",
    "grasp_success",
    "grasp_reward",
    "in_place_reward",
    "obj_to_target",
    "unscaled_reward",
)
"""MetaWorld ``info`` entries kept (as floats) in :class:`StepResult`."""

_NO_PATH_LIMIT = 10**9
"""MetaWorld raises once ``max_path_length`` steps are taken; evalkit counts steps itself."""


def _env_id(task: str) -> str:
    return f"{task}-v3-goal-observable"


class MetaWorldTaskEnv(MujocoTaskEnv):
    """One MetaWorld v3 task (goal-observable variant), deterministic for a reset seed.

    Args:
        suite: The suite that made it (for names and camera checks).
        task: Task name without the version, e.g. ``"drawer-open"``.
        render: Render settings, or ``None`` for an env that cannot render.
    """

    def __init__(self, suite: "MetaWorldSuite", task: str, render: RenderSettings | None = None):
        prepare_env(suite, task, render)
        import mujoco
        from metaworld.env_dict import ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE

        self._mujoco = mujoco
        self._suite = suite
        self.task = task
        self.spec = suite.task_spec(task)
        # A constructor seed makes MetaWorld save and restore the global NumPy RNG around
        # its own first reset, so making an env leaves the global RNG untouched.
        self._env = ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE[_env_id(task)](seed=0)
        self._env.max_path_length = _NO_PATH_LIMIT
        self._frames = LazyRenderer(self._env.model, render, f"metaworld {task}")
        self._obs: np.ndarray | None = None
        self._seed: int | None = None

    # --- simulator handles ---------------------------------------------------------------
    @property
    def model(self) -> Any:
        """The ``mujoco.MjModel``."""
        return self._env.model

    @property
    def data(self) -> Any:
        """The ``mujoco.MjData``."""
        return self._env.data

    @property
    def unwrapped(self) -> Any:
        """The MetaWorld environment object."""
        return self._env

    # --- episode -------------------------------------------------------------------------
    def _rand_vec(self, seed: int) -> np.ndarray:
        space = self._env._random_reset_space
        rng = np.random.default_rng(seed)
        low = np.asarray(space.low, dtype=np.float64)
        high = np.asarray(space.high, dtype=np.float64)
        vec = rng.uniform(low, high)
        if self.task == "assembly":
            # MetaWorld redraws (forever, with a frozen vector) while the nut and the peg are
            # closer than 0.1 in xy; the v3 ranges never are, but redraw here to be safe.
            for _ in range(1000):
                if np.linalg.norm(vec[:2] - vec[-3:-1]) >= 0.1:
                    break
                vec = rng.uniform(low, high)
            else:
                raise EvalkitError(f"metaworld assembly: no valid placement for seed {seed}")
        return vec

    def _reset(self, seed: int) -> None:
        """Start an episode whose object and goal placement depend only on ``seed``."""
        env = self._env
        env._last_rand_vec = self._rand_vec(int(seed))
        env._freeze_rand_vec = True
        obs, _ = env.reset()
        # MetaWorld's reset can end on mj_step (drawer-open), which leaves body poses one
        # substep behind qpos; a forward pass makes the live frame equal to one re-rendered
        # from the stored state.
        forward_keeping_warmstart(self._env.model, self._env.data)
        self._obs = np.asarray(obs, dtype=np.float64)
        self._seed = int(seed)
        log.debug("metaworld %s reset(seed=%d): rand_vec=%s", self.task, seed, env._last_rand_vec)

    @property
    def dt(self) -> float:
        """Simulated seconds per step (MetaWorld's ``frame_skip`` x timestep: 0.0125)."""
        return float(self._env.dt)

    def _step(self, action: np.ndarray) -> StepResult:
        """Apply one action (in ``[-1, 1]``; MetaWorld steps in float32)."""
        a = action.astype(np.float32)
        obs, reward, _terminated, _truncated, info = self._env.step(a)
        self._obs = np.asarray(obs, dtype=np.float64)
        extra = {k: float(info[k]) for k in _INFO_KEYS if k in info}
        return StepResult(reward=float(reward), success=bool(info["success"]), info=extra)

    def proprio(self) -> np.ndarray:
        """Hand xyz and normalised gripper opening, ``float32 [4]``."""
        return self.observation()[:4].astype(np.float32)

    def observation(self) -> np.ndarray:
        """MetaWorld's 39-D observation (current frame, previous frame, goal)."""
        if self._obs is None:
            raise EvalkitError("metaworld env: call reset(seed) before reading observations")
        return self._obs.copy()

    # --- state ---------------------------------------------------------------------------
    def set_state(self, state: np.ndarray) -> None:
        """Restore a state from :meth:`get_state` (after ``reset`` with the episode's seed).

        After ``mj_setState`` a forward pass recomputes every derived quantity (keeping the
        stored solver warm start, see :meth:`_forward_keeping_warmstart`). MetaWorld's
        step writes its target sites into ``data.site_xpos`` (``_set_pos_site``) but then
        runs its own forward pass, which recomputes them from the model, so the live frame
        shows the model's site positions; re-applying ``_target_site_config`` here would make
        the re-rendered frame differ (it does for ``assembly``'s ``pegTop``), so it is not
        done. The observation is rebuilt with its previous-frame half equal to the current
        frame, as after a reset.
        """
        env = self._env
        super().set_state(state)
        if env._target_pos is not None:
            env._prev_obs = env._get_curr_obs_combined_no_goal()
            obs = env._get_obs()
            space = env.sawyer_observation_space
            self._obs = np.clip(obs, space.low, space.high).astype(np.float64)

    def state_observations(self, seed: int, states: np.ndarray) -> np.ndarray:
        """The 39-D observations of an episode's stored states, as the live episode saw them.

        :meth:`set_state` fills the previous-frame half with the current frame (as after a
        reset); here each step's previous-frame half is the step before's current-frame half,
        as MetaWorld's ``_get_obs`` keeps it (both halves have the same bounds, so clipping
        commutes with the copy). The first state's is the reset's own observation (the base
        method reads a demo's first state as reset): MetaWorld's reset reads it before its last
        forward pass, and in drawer-open its hand position differs from the stored state's by ~8e-5.
        """
        obs = super().state_observations(seed, states)
        half = (obs.shape[1] - 3) // 2  # [current (18), previous (18), goal (3)]
        obs[1:, half : 2 * half] = obs[:-1, :half]
        return obs

    # --- rendering -----------------------------------------------------------------------
    def render_camera(self, camera: str) -> Any:
        """``top_cap2`` is CortexBench's free camera (:data:`TOP_CAP2`); the others are the model's."""
        return TOP_CAP2 if camera == "top_cap2" else camera

    def render(self, camera: str) -> np.ndarray:
        """The current frame from ``camera``, ``uint8 [H, W, 3]``, upright."""
        frame = super().render(camera)
        if camera in _ROTATE_180:
            frame = np.ascontiguousarray(frame[::-1, ::-1])
        return frame

    def close(self) -> None:
        """Close the renderer and the MetaWorld env."""
        super().close()
        if self._env is not None:
            self._env.close()


@register_suite
class MetaWorldSuite(Suite):
    """MetaWorld v3: the five CortexBench tasks, scripted experts, CortexBench's camera."""

    name: ClassVar[str] = "metaworld"
    tasks: ClassVar[tuple[str, ...]] = (
        "assembly",
        "bin-picking",
        "button-press-topdown",
        "drawer-open",
        "hammer",
    )
    cameras: ClassVar[tuple[str, ...]] = (
        "top_cap2",
        "topview",
        "corner",
        "corner2",
        "corner3",
        "corner4",
        "behindGripper",
        "gripperPOV",
    )
    default_camera: ClassVar[str] = "top_cap2"
    extra: ClassVar[str] = "metaworld"
    metrics: ClassVar[tuple[str, ...]] = ("success", "success_any")
    requires: ClassVar[tuple[str, ...]] = ("metaworld",)
    packages: ClassVar[tuple[str, ...]] = ("metaworld", "mujoco")
    gym_name: ClassVar[str] = "MetaWorld"
    policy: ClassVar[str] = "cortexbench"  # BatchNorm1d + MLP (256, 256, 256) ReLU, 3-frame flare history
    protocols: ClassVar[dict[str, dict[str, Any]]] = {
        "paper": {"demos": 25, "eval": {"episodes": 25}},
        "quick": {"demos": 5, "eval": {"episodes": 5}},
    }

    def benchmark_tag(self) -> str:
        """E.g. ``metaworld3.1.1-mujoco3.3.0``."""
        v = self.versions()
        return f"metaworld{v['metaworld']}-mujoco{v['mujoco']}"

    def task_spec(self, task: str) -> TaskSpec:
        """500 steps, 4-D actions in ``[-1, 1]``, 4-D proprioception."""
        self.check_task(task)
        return TaskSpec(
            suite=self.name, name=task, horizon=HORIZON, action_dim=4, proprio_dim=4,
            action_low=-1.0, action_high=1.0,
        )

    def make_env(self, task: str, render: RenderSettings | None = None) -> MetaWorldTaskEnv:
        """A new env for ``task``; ``render=None`` makes one that cannot render."""
        return MetaWorldTaskEnv(self, task, render)

    def make_expert(self, task: str) -> Expert:
        """MetaWorld's scripted v3 policy for ``task``."""
        self.check_task(task)
        self.check_available()
        from evalkit.policies.experts.metaworld import MetaWorldScriptedExpert

        return MetaWorldScriptedExpert(task)

    def episode_metrics(self, steps: Sequence[StepResult], task: str) -> dict[str, float]:
        """``success``: flag at the last step (CortexBench); ``success_any``: at any step."""
        if not steps:
            raise EvalkitError("metaworld: cannot score an episode with no steps")
        return {
            "success": float(bool(steps[-1].success)),
            "success_any": float(any(bool(s.success) for s in steps)),
        }
