"""``point_reach``: a complete, minimal evalkit suite plug-in.

A point mass on a table (two slide joints driven by motors) must reach a target drawn per
episode. It has everything a suite needs and nothing more:

- the task env (:class:`PointReachEnv`), simulated by MuJoCo through evalkit's
  :class:`~evalkit.envs.mujoco_state.MujocoTaskEnv`, which gives it exact state save/restore
  (demos are stored as states and re-rendered), the renderer and the camera check;
- the expert that records demonstrations (:class:`PointReachExpert`, a PD controller);
- the suite (:class:`PointReachSuite`): tasks, camera, metrics, scoring, and its own values
  for evalkit's protocols, registered with :func:`evalkit.envs.register_suite`.

``pyproject.toml`` names this module in the ``evalkit.suites`` entry-point group, so
``python -m evalkit run backbone=<any> suite=point_reach protocol=quick`` works once the
package is installed, with no edit to evalkit and no YAML.
"""

from __future__ import annotations

from collections.abc import Sequence
from importlib.metadata import version
from typing import Any, ClassVar

import numpy as np

from evalkit.envs import Expert, StepResult, Suite, TaskSpec, register_suite
from evalkit.envs.mujoco_state import MujocoTaskEnv
from evalkit.render import RenderSettings

HORIZON = 40
"""Steps per episode."""
FRAME_SKIP = 5
"""Physics steps (of 0.01 s) per policy step: a policy step is 0.05 s."""
REACHED = 0.05
"""The episode succeeds when the point ends within this distance (m) of the target."""
TARGETS = {"near": 0.15, "far": 0.3}
"""Task -> half-width (m) of the square the target is drawn from."""

MODEL_XML = """
<mujoco model="point_reach">
  <option timestep="0.01"/>
  <visual><global offwidth="512" offheight="512"/></visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1=".2 .3 .4" rgb2=".3 .4 .5" width="64" height="64"/>
    <material name="grid" texture="grid" texrepeat="4 4"/>
  </asset>
  <worldbody>
    <light pos="0 0 2" dir="0 0 -1"/>
    <camera name="top" pos="0 0 1.1" xyaxes="1 0 0 0 1 0"/>
    <geom name="table" type="plane" size="0.5 0.5 0.01" material="grid"/>
    <site name="target" pos="0 0 0.002" size="0.04 0.001" type="cylinder" rgba="0.9 0.2 0.2 1"/>
    <body name="point" pos="0 0 0.03">
      <joint name="x" type="slide" axis="1 0 0" range="-0.45 0.45" damping="2"/>
      <joint name="y" type="slide" axis="0 1 0" range="-0.45 0.45" damping="2"/>
      <geom name="point" type="sphere" size="0.03" rgba="0.9 0.9 0.2 1" mass="0.5" contype="0" conaffinity="0"/>
    </body>
  </worldbody>
  <actuator>
    <motor joint="x" gear="2" ctrlrange="-1 1"/>
    <motor joint="y" gear="2" ctrlrange="-1 1"/>
  </actuator>
</mujoco>
"""


def build_model() -> Any:
    """The point-mass model (MuJoCo is imported only once the GL backend is bound)."""
    import mujoco

    return mujoco.MjModel.from_xml_string(MODEL_XML)


class PointReachEnv(MujocoTaskEnv):
    """One ``point_reach`` task; the start and the target depend only on the reset seed."""

    def __init__(self, suite: "PointReachSuite", task: str, render: RenderSettings | None = None):
        # Checks the task, binds GL before MuJoCo is imported, then builds the model and its data.
        self._mujoco = self._setup_mujoco(suite, task, render, build_model)
        self._target_site = self.model.site("target").id
        self._half_width = TARGETS[task]

    @property
    def dt(self) -> float:
        return FRAME_SKIP * float(self.model.opt.timestep)

    def _reset(self, seed: int) -> None:
        rng = np.random.default_rng(seed)
        # The target lives in the model, not in MuJoCo's state: reset(seed) is what restores it
        # before a stored state is set (the TaskEnv contract).
        self.model.site_pos[self._target_site, :2] = rng.uniform(-self._half_width, self._half_width, 2)
        self._mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:] = rng.uniform(-0.1, 0.1, 2)
        self._mujoco.mj_forward(self.model, self.data)

    def _step(self, action: np.ndarray) -> StepResult:
        self.data.ctrl[:] = action
        self._mujoco.mj_step(self.model, self.data, nstep=FRAME_SKIP)
        distance = float(np.linalg.norm(self.target() - self.data.qpos[:2]))
        return StepResult(reward=-distance, success=distance < REACHED, info={"distance": distance})

    def target(self) -> np.ndarray:
        """The target's xy position."""
        return self.model.site_pos[self._target_site, :2].copy()

    def proprio(self) -> np.ndarray:
        """The point's xy position, ``float32 [2]``."""
        return self.data.qpos[:2].astype(np.float32)

    def observation(self) -> np.ndarray:
        """Position, velocity and target (what ``backbone=state`` trains on)."""
        return np.concatenate([self.data.qpos[:2], self.data.qvel[:2], self.target()])


class PointReachExpert:
    """A PD controller towards the target."""

    name = "point-reach-pd-v1"

    def reset(self, env: PointReachEnv) -> None:
        pass

    def act(self, env: PointReachEnv) -> np.ndarray:
        error = env.target() - env.data.qpos[:2]
        return np.clip(8.0 * error - 1.0 * env.data.qvel[:2], -1.0, 1.0)


@register_suite
class PointReachSuite(Suite):
    """A point mass reaching a target: the example of a suite that lives outside evalkit."""

    name: ClassVar[str] = "point_reach"
    tasks: ClassVar[tuple[str, ...]] = tuple(TARGETS)
    cameras: ClassVar[tuple[str, ...]] = ("top",)
    default_camera: ClassVar[str] = "top"
    metrics: ClassVar[tuple[str, ...]] = ("success", "distance")
    lower_is_better: ClassVar[tuple[str, ...]] = ("distance",)
    requires: ClassVar[tuple[str, ...]] = ("mujoco",)
    packages: ClassVar[tuple[str, ...]] = ("mujoco",)
    policy: ClassVar[str] = "cortexbench"
    # The suite's own values for evalkit's protocols, over the generic `paper` and `quick` ones.
    protocols: ClassVar[dict[str, dict[str, Any]]] = {
        "paper": {"demos": 20, "eval": {"episodes": 20}, "tasks": {"far": {"demos": 40}}},
        "quick": {"demos": 4, "render_size": 64, "train": {"length": 4, "eval_every": 2, "eval_offset": 0},
                  "eval": {"episodes": 4}},
    }

    def benchmark_tag(self) -> str:
        return f"point-reach-v1-mujoco{version('mujoco')}"

    def task_spec(self, task: str) -> TaskSpec:
        self.check_task(task)
        return TaskSpec(suite=self.name, name=task, horizon=HORIZON, action_dim=2, proprio_dim=2)

    def make_env(self, task: str, render: RenderSettings | None = None) -> PointReachEnv:
        return PointReachEnv(self, task, render)

    def make_expert(self, task: str) -> Expert:
        self.check_task(task)
        return PointReachExpert()

    def episode_metrics(self, steps: Sequence[StepResult], task: str) -> dict[str, float]:
        """``success``: within :data:`REACHED` of the target at the last step; ``distance``: there."""
        return {"success": float(steps[-1].success), "distance": steps[-1].info["distance"]}
