"""TriFinger (CortexBench's ``trifinger_vc``): ``reach_cube`` and ``move_cube`` on trifinger_simulation.

The robot is simulated by ``trifinger_simulation`` (pybullet, DIRECT mode, no GUI) and
rendered by its own cameras (``TriFingerCameras``: ``camera60``, ``camera180``,
``camera300``, exposed as ``image_60``, ``image_180``, ``image_300`` like CortexBench's
demo keys) with pybullet's CPU ``ER_TINY_RENDERER``. CortexBench rendered 270x270 images
(the cameras' default size) and fed them through its backbone transform
(Resize(256) + CenterCrop(224)); the paper protocol here does the same, the quick protocol
renders 224x224 directly.

Facts taken from CortexBench (eai-vc ``cortexbench/trifinger_vc``):

============================ ==============================================================
simulation step              0.004 s; one policy step = 100 simulation steps (0.4 s, the
                             demos' ``downsample_time_step``)
horizon                      reach_cube 500 simulation steps = 5 policy steps;
                             move_cube 1000 = 10 policy steps
action                       fingertip position deltas in cm (``traj_scale`` 100), clipped
                             to +-5 (reach) / +-8 (move) like the policy's ``clip_action``;
                             reach moves finger 0 only (3-D action), move all three (9-D)
control                      the deltas are added to a fingertip *plan* ``x_des``; within the
                             step the plan is interpolated linearly and tracked by an
                             impedance controller (Kp 300, Kv 5 per axis, position error
                             clipped at 1 cm per finger, gravity compensation by RNEA),
                             torques clipped at the TriFinger limits
proprioception               the 9 fingertip positions (forward kinematics), in cm
start pose                   joints ``[-0.08, 1.15, -1.5]`` per finger; cube xy uniform in a
                             9 cm disc (CortexBench's listed positions lie within 9.0 cm),
                             on the table, random yaw; reach_cube fixes the cube's base
goal (move_cube)             a target xy uniform in a 12 cm disc (the fork's goal radius);
                             as in CortexBench's evaluation, the goal is where the expert
                             demonstration *ends* (``o_pos_cur[-1]``) and the goal image is
                             that demonstration's last frame: :meth:`TriFingerTaskEnv.reset`
                             runs the scripted expert once from the start state to get both
score                        scaled success at the last step, clipped at 0:
                             reach ``1 - max(d - h, 0) / (d0 - h)`` (finger 0's distance to the
                             cube centre, ``h`` half the cube width), move ``1 - d / d0`` (cube
                             to goal)
============================ ==============================================================

Differences from the original, all named in :meth:`TriFingerSuite.benchmark_tag`:
trifinger_simulation 2.0 from PyPI instead of the ClaireLC fork (commit b3629c6) that
CortexBench pins; its ``trifinger_meta`` finger is the EDU URDF with grey links and yellow
tips, kinematically identical to 2.0's ``trifingeredu`` used here (red/green/blue links);
demonstrations come from this module's scripted expert (the original demos are downloads),
so the start and goal distributions are the ones above.

State. :meth:`TriFingerTaskEnv.get_state` is a flat vector: joint positions and velocities
(9 + 9), cube position, quaternion, linear and angular velocity (3 + 4 + 3 + 3), the
fingertip plan (9, m) and the step index; seed-dependent facts (cube start, goal, start
distances) are restored by ``reset(seed)``. Restoring a state re-renders the frame pixel for
pixel (``get_state`` then reads it back equal up to pybullet's quaternion renormalisation,
~1e-16 relative). Sorted broadphase pairs (``deterministicOverlappingPairs``) and a
contact-free snapshot restored at every reset make an episode independent of what the
client simulated before: the expert's episode from a seed ends bitwise in the goal state.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any, ClassVar, Sequence

import numpy as np

from evalkit.envs import register_suite
from evalkit.envs.base import Expert, StepResult, Suite, TaskSpec
from evalkit.envs.trifinger_env import (CAMERAS, CUBE_HALF_WIDTH, FINGER_TYPE, GOAL_RADIUS, KP, KV, MAX_X_ERR,
                                        MIN_GOAL_DISTANCE, Q_INIT, SIM_DT, START_RADIUS, STATE_SIZE, STEP_SIZE,
                                        TASKS, TRAJ_SCALE, TaskFacts, TriFingerTaskEnv, _import_sim)
from evalkit.errors import EvalkitError, MissingExtraError
from evalkit.render import RenderSettings

log = logging.getLogger(__name__)

__all__ = ["CAMERAS", "CUBE_HALF_WIDTH", "ENVS", "FINGER_TYPE", "GOAL_RADIUS", "KEEP_MOVE_CM", "KEEP_REACH_CM", "KP",
           "KV", "MAX_X_ERR", "MIN_GOAL_DISTANCE", "MoveCubeEnv", "Q_INIT", "ReachCubeEnv", "SIM_DT", "START_RADIUS",
           "STATE_SIZE", "STEP_SIZE", "TASKS", "TRAJ_SCALE", "TaskFacts", "TriFingerSuite", "TriFingerTaskEnv",
           "move_scaled_success", "reach_scaled_success"]


def reach_scaled_success(tip: np.ndarray, tip0: np.ndarray, cube: np.ndarray) -> float:
    """CortexBench's reach score: ``1 - min(1, max(d - h, 0) / (d0 - h))``, ``d`` finger 0 to the cube centre."""
    d = max(float(np.linalg.norm(tip - cube)) - CUBE_HALF_WIDTH, 0.0)
    d0 = float(np.linalg.norm(tip0 - cube)) - CUBE_HALF_WIDTH
    if d0 <= 0:
        d0 = float(np.linalg.norm(tip0 - cube))
    return 1.0 - min(1.0, d / d0)


def move_scaled_success(cube: np.ndarray, start: np.ndarray, goal: np.ndarray) -> float:
    """CortexBench's move score: ``max(0, 1 - |cube - goal| / |start - goal|)``."""
    d0 = float(np.linalg.norm(start - goal))
    return max(0.0, 1.0 - float(np.linalg.norm(cube - goal)) / max(d0, 1e-9))


class ReachCubeEnv(TriFingerTaskEnv):
    """reach_cube: finger 0 reaches the cube, which is fixed where it starts."""

    def scaled_success(self) -> float:
        return reach_scaled_success(self.fingertips()[:3], self.tip_start[:3], self.cube_start)

    def _scores(self, score: float) -> dict[str, float]:
        dist = float(np.linalg.norm(self.fingertips()[:3] - self.cube_start))
        return {"scaled_success": score, "distance_cm": TRAJ_SCALE * dist}


class MoveCubeEnv(TriFingerTaskEnv):
    """move_cube: three fingers carry the cube to a goal; the goal is where the scripted controller
    (:mod:`evalkit.envs.trifinger_script`) carries it from this start, and its goal image is the
    frame of that final state."""

    def _sample_target(self, rng: np.random.Generator) -> np.ndarray:
        """The point the scripted controller aims at: a disc of :data:`GOAL_RADIUS`, at least
        :data:`MIN_GOAL_DISTANCE` from the start."""
        target = self.cube_start.copy()
        for _ in range(1000):
            r, th = GOAL_RADIUS * np.sqrt(rng.uniform()), rng.uniform(0, 2 * np.pi)
            target = np.array([r * np.cos(th), r * np.sin(th), CUBE_HALF_WIDTH])
            if np.linalg.norm(target[:2] - self.cube_start[:2]) >= MIN_GOAL_DISTANCE:
                break
        return target

    def _make_goal(self) -> None:
        """Run the scripted controller once from the start: its final cube position is the goal and
        its final state is what :meth:`goal_frame` renders; then place the start again."""
        from evalkit.envs.trifinger_script import TriFingerScriptedExpert

        script = TriFingerScriptedExpert(self.task)
        script.reset(self)
        for _ in range(self.spec.horizon):
            self._advance(script.act(self))
        self._goal_state = self.get_state()
        self.goal = self._goal_state[18:21].copy()
        self._place_start()

    def scaled_success(self) -> float:
        return move_scaled_success(self.cube_position(), self.cube_start, self.goal)

    def _scores(self, score: float) -> dict[str, float]:
        cube = self.cube_position()
        return {"scaled_success": score,
                "distance_cm": TRAJ_SCALE * float(np.linalg.norm(cube - self.goal)),
                "target_scaled_success": move_scaled_success(cube, self.cube_start, self.target),
                "target_distance_cm": TRAJ_SCALE * float(np.linalg.norm(cube - self.target))}


ENVS: dict[str, type[TriFingerTaskEnv]] = {"reach_cube": ReachCubeEnv, "move_cube": MoveCubeEnv}
"""Task -> its env class."""


@register_suite
class TriFingerSuite(Suite):
    """CortexBench's TriFinger tasks on trifinger_simulation (pybullet), scripted experts."""

    name: ClassVar[str] = "trifinger"
    tasks: ClassVar[tuple[str, ...]] = tuple(TASKS)
    cameras: ClassVar[tuple[str, ...]] = tuple(CAMERAS)
    default_camera: ClassVar[str] = "image_60"
    extra: ClassVar[str] = "trifinger"
    metrics: ClassVar[tuple[str, ...]] = ("scaled_success", "distance_cm")
    lower_is_better: ClassVar[tuple[str, ...]] = ("distance_cm",)
    packages: ClassVar[tuple[str, ...]] = ("trifinger-simulation", "pybullet")
    gym_name: ClassVar[str] = "TriFinger"
    policy: ClassVar[str] = "trifinger"  # MLP (2000, 2000) ReLU, no batch norm, the embedding fed straight in
    protocols: ClassVar[dict[str, dict[str, Any]]] = {
        "paper": {  # trifinger_vc bc_default.yaml + task/reach_cube.yaml, as RSP's run_train.sh calls it
            "demos": 100,  # the 100 train demos; evaluation: 25 episodes (CortexBench: the 25 test demos)
            "render_size": 270,  # the cameras' image size; vit_transforms: Resize(256, bicubic) + CenterCrop(224)
            "interpolation": "bicubic",
            "train": {
                "unit": "epoch",
                "length": 100,  # reach_cube: n_outer_iter 100, rollouts every 5 epochs ...
                "eval_every": 5,
                "eval_offset": 0,  # `(outer_i + 1) % 5 == 0`: after 5, 10, ..., 100 epochs
                "eval_at_start": True,  # ... and one before training, which counts in the maximum
                "batch_size": 32,
                "optimizer": "adamw",
                "lr": 1.0e-4,
                "weight_decay": 0.0,
                "sampling": "shuffle",
            },
            "eval": {"episodes": 25, "seed_mode": "same"},
            # trifinger_vc task/move_cube.yaml: 1000 epochs, rollouts every 25
            "tasks": {"move_cube": {"train": {"length": 1000, "eval_every": 25}}},
        },
        "quick": {
            "demos": 10,
            "train": {"unit": "epoch", "length": 100, "eval_every": 50, "eval_offset": 0, "eval_at_start": True,
                      "batch_size": 32, "optimizer": "adamw", "lr": 1.0e-4, "weight_decay": 0.0},
            "eval": {"episodes": 5, "seed_mode": "same"},
        },
    }
    uses_gl: ClassVar[bool] = False  # pybullet's CPU TinyRenderer: no EGL/OSMesa needed

    def check_available(self) -> None:
        """Import trifinger_simulation; raise :class:`MissingExtraError` if it is not installed."""
        try:
            _import_sim()
            import pinocchio  # noqa: F401
            import pybullet  # noqa: F401
        except ImportError as exc:
            raise MissingExtraError(self.name, self.extra, exc) from exc


    def benchmark_tag(self) -> str:
        """E.g. ``trifinger-cortexbench-trifingersim2.0.0-pybullet3.2.7-edu-tiny-evalkitexpert-reset2``.

        Names what differs from CortexBench: upstream trifinger_simulation (not the ClaireLC
        fork), the EDU finger model (the fork's ``trifinger_meta`` differs in colours only),
        pybullet's TinyRenderer, and demonstrations (hence start/goal distributions) from
        evalkit's scripted expert. ``reset2``: a reset drops the contact points pybullet's
        ``restoreState`` keeps, so an episode depends on its seed only (before, a reused env's
        start could warm-start from the previous episode's last contact).
        """
        v = self.versions()
        return (f"trifinger-cortexbench-trifingersim{v['trifinger-simulation']}-pybullet{v['pybullet']}"
                f"-edu-tiny-evalkitexpert-reset2")

    def render_tag(self, render: RenderSettings) -> str:
        """``<w>x<h>-tinyrenderer``: MuJoCo's scene settings (shadows, reflections, samples) do not apply."""
        return f"{render.width}x{render.height}-tinyrenderer"

    def task_spec(self, task: str) -> TaskSpec:
        """reach_cube: 5 steps, 3-D actions in +-5 cm; move_cube: 10 steps, 9-D in +-8 cm, goal image."""
        self.check_task(task)
        f = TASKS[task]
        return TaskSpec(suite=self.name, name=task, horizon=f.horizon, action_dim=3 * f.fingers, proprio_dim=9,
                        action_low=-f.max_action, action_high=f.max_action,
                        goal_image=f.goal_image)

    def make_env(self, task: str, render: RenderSettings | None = None) -> TriFingerTaskEnv:
        """A new env (its own pybullet client) for ``task``."""
        return ENVS[self.check_task(task)](self, task, render)

    def make_expert(self, task: str) -> Expert:
        """The scripted fingertip expert for ``task``."""
        self.check_task(task)
        from evalkit.envs.trifinger_script import TriFingerScriptedExpert

        return TriFingerScriptedExpert(task)

    def episode_metrics(self, steps: Sequence[StepResult], task: str) -> dict[str, float]:
        """``scaled_success`` and ``distance_cm`` at the last step (move_cube adds ``target_*``: against the
        sampled target instead of the expert-defined goal)."""
        if not steps:
            raise EvalkitError("trifinger: cannot score an episode with no steps")
        last = steps[-1].info
        out = {"scaled_success": float(last["scaled_success"]), "distance_cm": float(last["distance_cm"])}
        for key in ("target_scaled_success", "target_distance_cm"):
            if key in last:
                out[key] = float(last[key])
        return out

    def keep_demo(self, metrics: dict[str, float]) -> bool:
        """Keep an expert episode that ends at the cube: reach_cube with finger 0 within 1.5 cm of the top
        face, move_cube with the cube within 2 cm of the sampled target (its ``scaled_success`` is 1 by
        construction: its own end is the goal)."""
        if "target_distance_cm" in metrics:
            return bool(metrics["target_distance_cm"] <= KEEP_MOVE_CM)
        return bool(metrics["distance_cm"] <= TRAJ_SCALE * CUBE_HALF_WIDTH + KEEP_REACH_CM)

    def describe(self) -> dict[str, Any]:
        """Tasks, cameras, metrics and per-task facts."""
        out = super().describe()
        out["tasks_facts"] = {t: f.__dict__ for t, f in TASKS.items()}
        return out

    def load_external_demos(self, path: Path, task: str, camera: str) -> Any:
        """CortexBench's TriFinger demos (``downsample.pth`` per demo), see :func:`evalkit.envs.trifinger_demos.load_cortexbench_demos`."""
        from evalkit.envs.trifinger_demos import load_cortexbench_demos

        return load_cortexbench_demos(path, task, camera)


KEEP_REACH_CM = 1.5
"""reach_cube demos: finger 0's point ends within this of the cube's top face (touching it reads ~1.2)."""
KEEP_MOVE_CM = 2.0
"""move_cube demos: the cube ends within this of the sampled target."""
