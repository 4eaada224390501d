"""DeepMind Control (CortexBench's five tasks) behind evalkit's suite interface.

CortexBench (eai-vc ``cortexbench/mujoco_vc``) reaches these tasks through its ``dmc2gym``
fork (``aravindr93/dmc2gym``) as ``dmc_<domain>_<task>-v1``; what it used, and what this
suite does:

================== ============================================== =============================
setting            CortexBench                                    here
================== ============================================== =============================
tasks              walker_stand, walker_walk, reacher_easy,        the same, from ``dm_control``'s
                   cheetah_run, finger_spin                        suite (``suite.load``)
action repeat      dmc2gym ``frame_skip`` default 1 (*)            1: one policy step = one
                                                                   control step of the task
episode            1000 control steps (``episode_length`` 1000)    :data:`HORIZON` = 1000 steps
camera             ``camera_id=0`` (``camera: 0`` in the config)   ``camera0`` = model camera 0
image              256x256 from ``physics.render`` (upright)       evalkit's renderer, same camera
proprioception     none (``add_proprio: False``)                   none (``proprio_dim`` 0)
actions            dmc2gym maps [-1, 1] to the action spec,        [-1, 1] (the spec is [-1, 1]
                   which is [-1, 1] for these tasks                for all five tasks)
score              return / 10: return normalised by 1000, in %    ``score`` = return / 10
                   (eai-vc issue 14)                               (``return`` kept too)
demos / episodes   100 DDPG (URLB) demos, 10 evaluation episodes   100 demos from an MPC expert
                                                                   (:mod:`evalkit.policies.experts.dmc`)
================== ============================================== =============================

(*) The fork's registration of the ``-v1`` ids (submodule commit ``0d7581f``) is not
available here; its ``make`` defaults are ``frame_skip=1``, ``episode_length=1000``,
``camera_id=0``, which is also what 1000-step returns normalised by 1000 imply. Control
steps per task (physics substeps inside one step): walker 0.025 s (10 x 0.0025 s),
cheetah 0.01 s (1), reacher 0.02 s (1), finger 0.02 s (2 x 0.01 s); every task's time
limit is 1000 control steps, so episodes here are the tasks' own full episodes.

Cameras. ``camera0`` and ``camera1`` are the model's cameras 0 and 1: walker ``side`` /
``back``, cheetah ``side`` / ``back``, reacher ``fixed`` / ``hand``, finger ``cam0`` /
``cam1``. They are rendered by :class:`evalkit.render.SceneRenderer` (shadows, reflections
and multisampling off by default, part of the benchmark id) instead of dm_control's own
``physics.render`` with default scene settings: a documented difference. MuJoCo's
``Renderer`` returns rows top-down, like ``physics.render``: frames are upright as rendered.

Determinism. :meth:`DMCTaskEnv.reset` gives the task a fresh
``np.random.RandomState(seed)`` before dm_control's reset, so the start state (random
joint angles, the reacher's target, the cheetah's 200 settling steps) depends on the seed
only. The environment is built with an infinite time limit and evalkit counts the 1000
steps itself, so dm_control never resets on its own.

State. :meth:`DMCTaskEnv.get_state` stores MuJoCo's ``mjSTATE_INTEGRATION`` state (time,
qpos, qvel, act, ctrl, warm start, ...): stepping on from a restored state is bitwise the
live run, and frames re-render identically. Per-episode changes to the *model* (the
reacher's target position and size, the finger's hinge damping and site colours) are
restored by ``reset(seed)``, which the caller runs before ``set_state``.
:meth:`DMCTaskEnv.physics_state` gives dm_control's ``physics.get_state()`` (qpos, qvel,
act), the ``internal_state`` CortexBench's pickles carry.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any, ClassVar, Sequence

import numpy as np

from evalkit.envs import register_suite
from evalkit.envs.base import Expert, StepResult, Suite, TaskEnv, TaskSpec
from evalkit.envs.mujoco_state import LazyRenderer, forward_keeping_warmstart, prepare_env, read_state, write_state
from evalkit.errors import EvalkitError
from evalkit.render import RenderSettings

log = logging.getLogger(__name__)

HORIZON = 1000
"""Steps per episode: the tasks' time limit in control steps (dmc2gym ``episode_length``)."""
ACTION_REPEAT = 1
"""Control steps per policy step (dmc2gym ``frame_skip``); 1 as CortexBench's default."""
RETURN_SCALE = 10.0
"""``score = return / RETURN_SCALE``: the return normalised by 1000 (the maximum), in percent."""

TASKS: dict[str, tuple[str, str]] = {
    "walker_stand": ("walker", "stand"),
    "walker_walk": ("walker", "walk"),
    "reacher_easy": ("reacher", "easy"),
    "cheetah_run": ("cheetah", "run"),
    "finger_spin": ("finger", "spin"),
}
"""evalkit task name -> (dm_control domain, task)."""

ACTION_DIMS = {"walker": 6, "cheetah": 6, "reacher": 2, "finger": 2}
"""Actuators per domain (all with control range [-1, 1])."""

CAMERA_IDS = {"camera0": 0, "camera1": 1}
"""Camera names -> model camera ids (see the module docstring for each domain's names)."""


def cortexbench_env_id(task: str) -> str:
    """CortexBench's gym id of ``task``, e.g. ``dmc_walker_walk-v1``."""
    return f"dmc_{task}-v1"


class DMCTaskEnv(TaskEnv):
    """One dm_control suite task, deterministic for a reset seed.

    Args:
        suite: The suite that made it.
        task: One of :data:`TASKS`.
        render: Render settings, or ``None`` for an env that cannot render.
    """

    def __init__(self, suite: "DMCSuite", task: str, render: RenderSettings | None = None):
        prepare_env(suite, task, render)
        import mujoco
        from dm_control import suite as dm_suite

        self._mujoco = mujoco
        self._suite = suite
        self.task = task
        self.domain, self.dm_task = TASKS[task]
        self.spec = suite.task_spec(task)
        self._env = dm_suite.load(self.domain, self.dm_task,
                                  task_kwargs={"random": 0, "time_limit": float("inf")})
        self.physics = self._env.physics
        self.model = self.physics.model.ptr
        self.data = self.physics.data.ptr
        if self.model.nu != self.spec.action_dim:
            raise EvalkitError(f"dmc {task}: model has {self.model.nu} actuators, expected {self.spec.action_dim}")
        self.n_sub_steps = int(self._env._n_sub_steps)
        self._frames = LazyRenderer(self.model, render, f"dmc {task}")
        self._seed: int | None = None
        self._sensors_stale = False
        """Whether a step has run since the last forward pass (see :meth:`observation`)."""

    @property
    def seed(self) -> int | None:
        """The seed of the current episode (``None`` before the first reset)."""
        return self._seed

    @property
    def control_timestep(self) -> float:
        """Simulated seconds per step."""
        return float(self._env.control_timestep())

    @property
    def dm_env(self) -> Any:
        """The dm_control ``Environment``."""
        return self._env

    # --- episode -------------------------------------------------------------------------
    def _reset(self, seed: int) -> None:
        """Start an episode whose start state depends only on ``seed``."""
        self._env.task._random = np.random.RandomState(int(seed) % (2**32))
        self._env.reset()
        forward_keeping_warmstart(self.model, self.data)
        self._sensors_stale = False
        self._seed = int(seed)

    @property
    def dt(self) -> float:
        """Simulated seconds per step (dm_control's control timestep x the action repeat)."""
        return float(self._env.control_timestep()) * ACTION_REPEAT

    def _step(self, a: np.ndarray) -> StepResult:
        """Apply one action (in ``[-1, 1]``) for one control step."""
        reward = 0.0
        for _ in range(ACTION_REPEAT):
            ts = self._env.step(a)
            reward += float(ts.reward or 0.0)
        self._sensors_stale = True
        return StepResult(reward=reward, success=False)

    def proprio(self) -> np.ndarray:
        """No proprioception (CortexBench's DMC policy sees images only): ``float32 [0]``."""
        return np.zeros(0, dtype=np.float32)

    def observation(self) -> np.ndarray:
        """dm_control's observation of the current state, flattened in its key order (the state
        oracle's input).

        After a step a forward pass (keeping the solver's warm start, so the physics that follows
        is unchanged) comes first: dm_control's step leaves the acceleration-stage sensors from
        before its last integration, so right after a step finger_spin's ``touch`` still held the
        previous state's contacts, and differed from what :meth:`state_observations` reads at the
        same stored state (3 of 200 steps of a random episode, by up to 1.5). ``reset`` and
        :meth:`set_state` end with that forward pass already.
        """
        if self._sensors_stale:
            forward_keeping_warmstart(self.model, self.data)
            self._sensors_stale = False
        obs = self._env.task.get_observation(self.physics)
        return np.concatenate([np.asarray(v, dtype=np.float64).reshape(-1) for v in obs.values()])

    def physics_state(self) -> np.ndarray:
        """dm_control's ``physics.get_state()`` (qpos, qvel, act): CortexBench's ``internal_state``."""
        return np.asarray(self.physics.get_state(), dtype=np.float64).copy()

    # --- state ---------------------------------------------------------------------------
    def get_state(self) -> np.ndarray:
        """MuJoCo's ``mjSTATE_INTEGRATION`` state as a flat ``float64`` vector."""
        return read_state(self.model, self.data)

    def set_state(self, state: np.ndarray) -> None:
        """Restore a state from :meth:`get_state` (after ``reset`` with the episode's seed)."""
        write_state(self.model, self.data, state, f"dmc {self.task}")  # ends with a forward pass
        self._sensors_stale = False

    # --- rendering -----------------------------------------------------------------------
    def render(self, camera: str) -> np.ndarray:
        """The current frame from ``camera``, ``uint8 [H, W, 3]``, upright."""
        self._suite.check_camera(camera)
        return self._frames.render(self.data, CAMERA_IDS[camera])

    def close(self) -> None:
        """Close the renderer."""
        self._frames.close()


@register_suite
class DMCSuite(Suite):
    """dm_control's suite: CortexBench's five DMC tasks, camera 0, score = return / 10."""

    name: ClassVar[str] = "dmc"
    tasks: ClassVar[tuple[str, ...]] = tuple(TASKS)
    cameras: ClassVar[tuple[str, ...]] = tuple(CAMERA_IDS)
    default_camera: ClassVar[str] = "camera0"
    extra: ClassVar[str] = "dmc"
    metrics: ClassVar[tuple[str, ...]] = ("score", "return")
    requires: ClassVar[tuple[str, ...]] = ("dm_control.suite",)
    packages: ClassVar[tuple[str, ...]] = ("dm-control", "mujoco")
    gym_name: ClassVar[str] = "DMC"
    policy: ClassVar[str] = "cortexbench"  # BatchNorm1d + MLP (256, 256, 256) ReLU, 3-frame flare history
    protocols: ClassVar[dict[str, dict[str, Any]]] = {
        # eai-vc DMC_BC_config.yaml: 100 demos, 100 epochs, evaluations every 5 with 10 episodes; the seeds
        # are the generic paper protocol's five (RSP's DMC script's run seeds)
        "paper": {"demos": 100, "eval": {"episodes": 10}},
        # CPU minutes: 3 demos and 3 episodes of 1000 steps, 10 epochs (evaluations at 6 and 10)
        "quick": {"demos": 3, "train": {"length": 10, "eval_every": 5}, "eval": {"episodes": 3}},
    }

    def benchmark_tag(self) -> str:
        """E.g. ``dmc-dmcontrol1.0.28-mujoco3.3.0-repeat1-len1000``.

        Names the simulator versions (CortexBench ran dm_control on an older MuJoCo through
        its dmc2gym fork) and the action repeat and episode length. The render settings
        (evalkit's renderer instead of ``physics.render``) and the resolution are named by
        the run's benchmark id, and so is the expert that made the demos (not URLB's DDPG):
        ``|demos=<expert name>``.
        """
        v = self.versions()
        return f"dmc-dmcontrol{v['dm-control']}-mujoco{v['mujoco']}-repeat{ACTION_REPEAT}-len{HORIZON}"

    def task_spec(self, task: str) -> TaskSpec:
        """1000 steps, actions in ``[-1, 1]``, no proprioception."""
        self.check_task(task)
        domain, _ = TASKS[task]
        return TaskSpec(suite=self.name, name=task, horizon=HORIZON, action_dim=ACTION_DIMS[domain],
                        proprio_dim=0, action_low=-1.0, action_high=1.0)

    def make_env(self, task: str, render: RenderSettings | None = None) -> DMCTaskEnv:
        """A new env for ``task``; ``render=None`` makes one that cannot render."""
        return DMCTaskEnv(self, task, render)

    def make_expert(self, task: str) -> Expert:
        """The predictive-sampling MPC expert for ``task``."""
        self.check_task(task)
        self.check_available()
        from evalkit.policies.experts.dmc import DMCPlannerExpert

        return DMCPlannerExpert(task)

    def episode_metrics(self, steps: Sequence[StepResult], task: str) -> dict[str, float]:
        """``score``: return / 10 (normalised by 1000, in %, CortexBench); ``return``: the sum of rewards."""
        if not steps:
            raise EvalkitError("dmc: cannot score an episode with no steps")
        ret = float(sum(float(s.reward) for s in steps))
        return {"score": ret / RETURN_SCALE, "return": ret}

    def keep_demo(self, metrics: dict[str, float]) -> bool:
        """Every expert episode is kept (CortexBench kept its DDPG experts' episodes unfiltered)."""
        return True

    def describe(self) -> dict[str, Any]:
        """Tasks, cameras, metrics and the dm_control names."""
        out = super().describe()
        out["dm_control"] = {t: {"domain": d, "task": k, "cortexbench_id": cortexbench_env_id(t)}
                             for t, (d, k) in TASKS.items()}
        return out

    def load_external_demos(self, path: Path, task: str, camera: str) -> Any:
        """CortexBench's DMC demo pickle of ``task`` (see :func:`load_cortexbench_demos`)."""
        self.check_task(task)
        self.check_camera(camera)
        return load_cortexbench_demos(path, task, camera, self.task_spec(task).action_dim)


def cortexbench_pickle_path(root: Path, task: str) -> Path:
    """``root`` itself if it is a file, else ``<root>/dmc_<task>-v1.pickle`` or ``<root>/<task>.pickle``."""
    from evalkit.external_demos import demo_file

    return demo_file(root, (cortexbench_env_id(task), task), f"CortexBench DMC demo file for task {task!r}")


def load_cortexbench_demos(root: Path, task: str, camera: str, action_dim: int) -> Any:
    """Read CortexBench's DMC demo pickle (``dmc-expert-v1.0/dmc_<task>-v1.pickle``).

    The file is a pickled list of paths, each a dict with ``images`` (``[T, H, W, 3]`` uint8,
    rendered from camera 0, upright), ``actions`` (``[T, A]``), ``rewards`` (``[T]``) and
    ``env_infos`` (``internal_state``: dm_control's physics state per step). Frames come
    from the file; there is no proprioception. Unpickling runs code from the file: load
    only files from a source you trust.

    Raises:
        EvalkitError: missing file, a camera other than ``camera0``, wrong layout, or
            inconsistent lengths.
    """
    from evalkit.external_demos import ExternalDemoSet, ExternalEpisode, read_cortexbench_paths
    from evalkit.fileio import sha256_file

    if camera != "camera0":
        raise EvalkitError(f"CortexBench's DMC demos were rendered from camera 0 (camera0), not {camera!r}")
    path = cortexbench_pickle_path(root, task)
    paths = read_cortexbench_paths(path, ("images", "actions", "rewards", "env_infos"))
    episodes = []
    for i, p in enumerate(paths):
        images = np.asarray(p["images"])
        actions = np.asarray(p["actions"], dtype=np.float32)
        rewards = np.asarray(p["rewards"], dtype=np.float64).reshape(-1)
        if images.ndim != 4 or images.shape[-1] != 3:
            raise EvalkitError(f"{path}: path {i} images have shape {images.shape}, expected [T, H, W, 3]")
        if actions.ndim != 2 or actions.shape[1] != action_dim:
            raise EvalkitError(f"{path}: path {i} actions have shape {actions.shape}, expected [T, {action_dim}]")
        if not (len(images) == len(actions) == len(rewards)):
            raise EvalkitError(f"{path}: path {i} has {len(images)} images, {len(actions)} actions, "
                               f"{len(rewards)} rewards")
        if "internal_state" not in p["env_infos"]:
            raise EvalkitError(f"{path}: path {i} env_infos lacks internal_state")
        if images.dtype != np.uint8:
            images = np.clip(images, 0, 255).astype(np.uint8)
        episodes.append(ExternalEpisode(np.ascontiguousarray(images), np.zeros((len(actions), 0), np.float32),
                                        actions, i))
    sha = sha256_file(path)
    log.info("read %d CortexBench DMC demo paths from %s (sha256 %s)", len(episodes), path, sha[:12])
    return ExternalDemoSet("cortexbench-dmc", path, sha, episodes, len(episodes))
