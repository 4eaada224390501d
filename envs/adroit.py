"""Adroit (CortexBench's ``pen-v0`` and ``relocate-v0``) on Gymnasium-Robotics' Adroit hand model.

CortexBench evaluated the DAPG tasks of mj_envs (v0, on mujoco-py), which no longer
install. This suite rebuilds them on the Adroit models shipped with ``gymnasium-robotics``
(``assets/adroit_hand/adroit_{pen,relocate}.xml``, the models of its ``AdroitHand*-v1``
envs, refactored from D4RL / mj_envs) and simulates them with MuJoCo directly, so the
whole state, including the per-episode target stored in the model, is saved and restored
exactly. Numbers are comparable across evalkit runs, not with the mj_envs numbers; the
benchmark tag says so (:meth:`AdroitSuite.benchmark_tag`).

Model and control (as mj_envs v0 and Gymnasium-Robotics v1): the actuator gains are
changed after loading (wrist ``A_WRJ1..A_WRJ0``: gain 10, bias ``-10 q``; fingers
``A_FFJ3..A_THJ0``: gain 1, bias ``-q``); an action ``a`` in ``[-1, 1]`` is mapped to
``ctrl = mid + a * half_range`` of each actuator's control range; one step is
``frame_skip = 5`` physics steps of the model's 0.002 s (``dt = 0.01 s``).

Tasks:

========= ====== ======= ========= =========================================================
task      action proprio horizon   success (CortexBench: mj_envs ``evaluate_success``)
========= ====== ======= ========= =========================================================
pen       24     24      100       ``goal_achieved`` on more than 20 of the 100 steps
relocate  30     30      200       ``goal_achieved`` on more than 25 of the 200 steps
========= ====== ======= ========= =========================================================

``goal_achieved`` (mj_envs v0): pen: the pen's body origin within 0.075 of the ``eps_ball``
site and the cosine between the pen's axis (site ``object_top`` - ``object_bottom``) and
the target's axis (``target_top`` - ``target_bottom``) above 0.95; relocate: the ball's
body origin within 0.1 of the ``target`` site.

Proprioception (CortexBench ``get_proprioception``: the first 24 / 30 entries of the mj_envs
observation, i.e. ``qpos[:-6]`` without the object's 6 joints): pen: the 24 hand joint
angles ``WRJ1, WRJ0, FFJ3..FFJ0, MFJ3..MFJ0, RFJ3..RFJ0, LFJ4..LFJ0, THJ4..THJ0``
(``qpos[0:24]``); relocate: the 6 arm joints ``ARTx, ARTy, ARTz, ARRx, ARRy, ARRz`` then the
same 24 hand joints (``qpos[0:30]``).

Reset (mj_envs v0 ``reset_model``, drawn from ``np.random.default_rng(seed)`` in the same
order): pen: the target body's orientation ``euler2quat((U(-1, 1), U(-1, 1), 0))``;
relocate: the ball body at ``x ~ U(-0.15, 0.15)``, ``y ~ U(-0.15, 0.3)``, the target site at
``U(-0.2, 0.2), U(-0.2, 0.2), U(0.15, 0.35)``; then the model's initial ``qpos``, zero ``qvel``.

State. :meth:`AdroitTaskEnv.get_state` is MuJoCo's ``mjSTATE_INTEGRATION`` state followed
by the per-episode model values (pen: the target's ``body_quat``, 4 entries; relocate: the
ball's ``body_pos`` and the target's ``site_pos``, 3 + 3), so a stored state re-renders the
same frame on its own. Camera ``vil_camera`` (CortexBench's) is in both models
(``pos (0, -1.2, 1.2)``, 45 degrees down); MuJoCo's ``Renderer`` returns rows top-down, so
the frame is upright as rendered and equals the old code's vertically flipped mujoco-py
frame. The model's ``fixed`` camera is exposed too.

Rewards (only recorded): mj_envs v0's dense rewards, re-implemented here (Gymnasium-Robotics
1.4.2's relocate reward has the sign of its first term flipped).

CortexBench's demo pickles (``<data>/<task>-v0.pickle``: a list of paths with ``images``,
``actions``, ``rewards``, ``env_infos`` holding ``proprio``, and ``init_state_dict``) load
through :meth:`AdroitSuite.load_external_demos`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar, Sequence

import numpy as np

from evalkit.envs import register_suite
from evalkit.envs.adroit_env import (ARM_JOINTS, FRAME_SKIP, HAND_JOINTS, TASKS, AdroitTask, AdroitTaskEnv, build_model,
                                     euler2quat, model_xml_path)
from evalkit.envs.base import Expert, StepResult, Suite, TaskSpec
from evalkit.errors import EvalkitError
from evalkit.render import RenderSettings

__all__ = ["ARM_JOINTS", "ENVS", "FRAME_SKIP", "HAND_JOINTS", "PEN_DISTANCE", "PEN_SIMILARITY", "RELOCATE_DISTANCE",
           "TASKS", "AdroitSuite", "AdroitTask", "AdroitTaskEnv", "PenEnv", "RelocateEnv", "build_model", "euler2quat",
           "model_xml_path"]

PEN_DISTANCE = 0.075
"""Pen: ``goal_achieved`` needs the pen within this distance of ``eps_ball``..."""
PEN_SIMILARITY = 0.95
"""...and the cosine between pen and target axes above this."""
RELOCATE_DISTANCE = 0.1
"""Relocate: ``goal_achieved`` when the ball is within this distance of the target."""


class PenEnv(AdroitTaskEnv):
    """mj_envs ``pen-v0``: turn the pen to a target orientation drawn per episode; done when it drops."""

    n_params: ClassVar[int] = 4

    def _bind(self) -> None:
        m = self.model
        self.target_bid = m.body("target").id
        self.eps_ball_sid = m.site("eps_ball").id
        self.obj_t_sid, self.obj_b_sid = m.site("object_top").id, m.site("object_bottom").id
        self.tar_t_sid, self.tar_b_sid = m.site("target_top").id, m.site("target_bottom").id
        self.pen_length = 1.0
        self.tar_length = 1.0

    def _draw_params(self, rng: np.random.Generator) -> np.ndarray:
        """The target's orientation: roll and pitch U(-1, 1)."""
        return euler2quat([rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0), 0.0])

    def model_params(self) -> np.ndarray:
        """The target's ``body_quat``."""
        return self.model.body_quat[self.target_bid].copy()

    def _set_model_params(self, params: np.ndarray) -> None:
        self.model.body_quat[self.target_bid] = params[:4]

    def _started_episode(self) -> None:
        d = self.data
        self.pen_length = float(np.linalg.norm(d.site_xpos[self.obj_t_sid] - d.site_xpos[self.obj_b_sid]))
        self.tar_length = float(np.linalg.norm(d.site_xpos[self.tar_t_sid] - d.site_xpos[self.tar_b_sid]))

    def _init_state_params(self, state: dict[str, Any]) -> np.ndarray:
        return np.asarray(state["desired_orien"], dtype=np.float64).reshape(4)

    def _init_state_extras(self, params: np.ndarray) -> dict[str, np.ndarray]:
        return {"desired_orien": params}

    def _axes(self) -> tuple[np.ndarray, np.ndarray]:
        d = self.data
        o = (d.site_xpos[self.obj_t_sid] - d.site_xpos[self.obj_b_sid]) / self.pen_length
        t = (d.site_xpos[self.tar_t_sid] - d.site_xpos[self.tar_b_sid]) / self.tar_length
        return o, t

    def goal_terms(self) -> dict[str, float]:
        """Pen to ``eps_ball`` distance, pen-target axis cosine, pen height."""
        d = self.data
        obj = d.xpos[self.obj_bid]
        o, t = self._axes()
        return {"goal_distance": float(np.linalg.norm(obj - d.site_xpos[self.eps_ball_sid])),
                "orien_similarity": float(np.dot(o, t)), "object_height": float(obj[2])}

    def goal_achieved(self) -> bool:
        g = self.goal_terms()
        return g["goal_distance"] < PEN_DISTANCE and g["orien_similarity"] > PEN_SIMILARITY

    def _reward_done(self, g: dict[str, float]) -> tuple[float, bool]:
        dist, sim = g["goal_distance"], g["orien_similarity"]
        reward = -dist + sim
        if dist < PEN_DISTANCE and sim > 0.9:
            reward += 10.0
        if dist < PEN_DISTANCE and sim > PEN_SIMILARITY:
            reward += 50.0
        if g["object_height"] < 0.075:
            reward -= 5.0
        return reward, g["object_height"] < 0.075  # pen_v0: `done = True` once the pen has dropped

    def observation(self) -> np.ndarray:
        """mj_envs v0's 45-D pen observation."""
        d = self.data
        qp = d.qpos[:-6]
        obj = d.xpos[self.obj_bid]
        des = d.site_xpos[self.eps_ball_sid]
        o, t = self._axes()
        return np.concatenate([qp, obj, d.qvel[-6:], o, t, obj - des, o - t]).astype(np.float64)


class RelocateEnv(AdroitTaskEnv):
    """mj_envs ``relocate-v0``: carry the ball, placed per episode, to a target drawn per episode."""

    n_params: ClassVar[int] = 6

    def _bind(self) -> None:
        self.target_sid = self.model.site("target").id

    def _draw_params(self, rng: np.random.Generator) -> np.ndarray:
        """The ball's body position (x U(-0.15, 0.15), y U(-0.15, 0.3)) ++ the target site's."""
        obj = self.model.body_pos[self.obj_bid].copy()
        obj[0] = rng.uniform(-0.15, 0.15)
        obj[1] = rng.uniform(-0.15, 0.3)
        target = np.array([rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2), rng.uniform(0.15, 0.35)])
        return np.concatenate([obj, target])

    def model_params(self) -> np.ndarray:
        """The ball's ``body_pos`` ++ the target's ``site_pos``."""
        m = self.model
        return np.concatenate([m.body_pos[self.obj_bid], m.site_pos[self.target_sid]])

    def _set_model_params(self, params: np.ndarray) -> None:
        self.model.body_pos[self.obj_bid] = params[:3]
        self.model.site_pos[self.target_sid] = params[3:6]

    def _init_state_params(self, state: dict[str, Any]) -> np.ndarray:
        return np.concatenate([np.asarray(state["obj_pos"], np.float64).reshape(3),
                               np.asarray(state["target_pos"], np.float64).reshape(3)])

    def _init_state_extras(self, params: np.ndarray) -> dict[str, np.ndarray]:
        return {"obj_pos": self.data.xpos[self.obj_bid].copy(), "target_pos": params[3:6].copy()}

    def goal_terms(self) -> dict[str, float]:
        """Ball to target, palm to ball and to target, ball height."""
        d = self.data
        obj = d.xpos[self.obj_bid]
        palm = d.site_xpos[self.grasp_sid]
        target = d.site_xpos[self.target_sid]
        return {"goal_distance": float(np.linalg.norm(obj - target)), "palm_to_object": float(np.linalg.norm(palm - obj)),
                "palm_to_target": float(np.linalg.norm(palm - target)), "object_height": float(obj[2])}

    def goal_achieved(self) -> bool:
        return self.goal_terms()["goal_distance"] < RELOCATE_DISTANCE

    def _reward_done(self, g: dict[str, float]) -> tuple[float, bool]:
        dist = g["goal_distance"]
        reward = -0.1 * g["palm_to_object"]
        if g["object_height"] > 0.04:
            reward += 1.0 - 0.5 * g["palm_to_target"] - 0.5 * dist
        if dist < RELOCATE_DISTANCE:
            reward += 10.0
        if dist < 0.05:
            reward += 20.0
        return reward, False  # relocate is never done

    def observation(self) -> np.ndarray:
        """mj_envs v0's 39-D relocate observation."""
        d = self.data
        qp = d.qpos[:-6]
        obj = d.xpos[self.obj_bid]
        palm = d.site_xpos[self.grasp_sid]
        target = d.site_xpos[self.target_sid]
        return np.concatenate([qp, palm - obj, palm - target, obj - target]).astype(np.float64)


ENVS: dict[str, type[AdroitTaskEnv]] = {"pen": PenEnv, "relocate": RelocateEnv}
"""Task -> its env class."""


# --- suite ---------------------------------------------------------------------------------
@register_suite
class AdroitSuite(Suite):
    """CortexBench's Adroit tasks (pen, relocate) on Gymnasium-Robotics' Adroit models."""

    name: ClassVar[str] = "adroit"
    # gymnasium-robotics prints a notice about its Adroit v1 reward functions on import
    # (Franka Kitchen imports it too); only Adroit's runs need to see it
    import_notices: ClassVar[tuple[str, ...]] = ("gymnasium_robotics",)
    tasks: ClassVar[tuple[str, ...]] = tuple(TASKS)
    cameras: ClassVar[tuple[str, ...]] = ("vil_camera", "fixed")
    default_camera: ClassVar[str] = "vil_camera"
    extra: ClassVar[str] = "adroit"
    metrics: ClassVar[tuple[str, ...]] = ("success", "goal_steps")
    requires: ClassVar[tuple[str, ...]] = ("gymnasium_robotics",)
    packages: ClassVar[tuple[str, ...]] = ("gymnasium-robotics", "mujoco")
    gym_name: ClassVar[str] = "Adroit"
    policy: ClassVar[str] = "cortexbench"  # BatchNorm1d + MLP (256, 256, 256) ReLU, 3-frame flare history
    protocols: ClassVar[dict[str, dict[str, Any]]] = {
        # eai-vc Adroit_BC_config.yaml: 100 demos, 100 epochs, evaluations every 5 with 25 episodes. The
        # seeds are the generic paper protocol's five (RSP's Adroit script runs seeds 1-5, whose episodes
        # seed + j overlap: 24 of 25 shared between consecutive seeds; see docs/protocols.md)
        "paper": {"demos": 100, "eval": {"episodes": 25}},
        # CPU minutes: 5 demos, 5 episodes, 20 epochs (evaluations at 11 and 20)
        "quick": {"demos": 5, "eval": {"episodes": 5}},
    }

    def benchmark_tag(self) -> str:
        """E.g. ``adroit-mjenvs0-gymrobotics1.4.2-v1assets-mujoco3.3.0``.

        Names what differs from the original (mj_envs v0 on mujoco-py): mj_envs v0's task
        semantics (reset, control, success) rebuilt on the Gymnasium-Robotics v1 Adroit
        models of the named version, simulated with the named MuJoCo.
        """
        v = self.versions()
        return f"adroit-mjenvs0-gymrobotics{v['gymnasium-robotics']}-v1assets-mujoco{v['mujoco']}"

    def task_spec(self, task: str) -> TaskSpec:
        """pen: 100 steps, 24-D actions and proprio; relocate: 200 steps, 30-D."""
        self.check_task(task)
        t = TASKS[task]
        return TaskSpec(suite=self.name, name=task, horizon=t.horizon, action_dim=t.action_dim,
                        proprio_dim=t.proprio_dim, action_low=-1.0, action_high=1.0)

    def make_env(self, task: str, render: RenderSettings | None = None) -> AdroitTaskEnv:
        """A new env for ``task``; ``render=None`` makes one that cannot render."""
        return ENVS[self.check_task(task)](self, task, render)

    def make_expert(self, task: str) -> Expert:
        """relocate: the scripted grasp-lift-carry primitive; pen: the sampling planner."""
        self.check_task(task)
        self.check_available()
        from evalkit.policies.experts.adroit import make_adroit_expert

        return make_adroit_expert(task)

    def episode_metrics(self, steps: Sequence[StepResult], task: str) -> dict[str, float]:
        """``success``: ``goal_achieved`` on more than 20 (pen) / 25 (relocate) steps; ``goal_steps``: how many.

        The threshold is the task's (mj_envs ``evaluate_success`` counts over the path, which
        ends early when the pen drops).
        """
        if not steps:
            raise EvalkitError("adroit: cannot score an episode with no steps")
        n = sum(bool(s.success) for s in steps)
        return {"success": float(n > TASKS[self.check_task(task)].success_steps), "goal_steps": float(n)}

    def describe(self) -> dict[str, Any]:
        """Tasks, cameras, metrics and each task's proprioception and success rule."""
        out = super().describe()
        out["proprio"] = {t: list(TASKS[t].proprio_joints) for t in TASKS}
        out["success_rule"] = {t: f"goal_achieved on > {i.success_steps} of {i.horizon} steps" for t, i in TASKS.items()}
        return out

    def load_external_demos(self, path: Path, task: str, camera: str) -> Any:
        """CortexBench's demo pickle ``<path>/<task>-v0.pickle`` (see :func:`evalkit.envs.adroit_demos.load_cortexbench_demos`)."""
        self.check_task(task)
        from evalkit.envs.adroit_demos import load_cortexbench_demos

        return load_cortexbench_demos(path, task, camera)
