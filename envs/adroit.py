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

import abc
import copy
import functools
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Sequence

import numpy as np

from evalkit.envs import register_suite
from evalkit.envs.base import Expert, StepResult, Suite, TaskSpec
from evalkit.envs.mujoco_state import MujocoTaskEnv, forward_keeping_warmstart, prepare_env, state_size
from evalkit.errors import EvalkitError
from evalkit.render import RenderSettings

log = logging.getLogger(__name__)

FRAME_SKIP = 5
"""Physics steps per control step (0.002 s each: 0.01 s per step, as mj_envs v0)."""


@dataclass(frozen=True)
class AdroitTask:
    """Static facts of one Adroit task.

    Attributes:
        name: evalkit task name.
        original: The mj_envs id CortexBench used.
        xml: Model file under Gymnasium-Robotics' ``assets/adroit_hand``.
        horizon: Steps per episode (the gym registration's ``max_episode_steps``).
        action_dim: Actuators.
        proprio_dim: Leading ``qpos`` entries used as proprioception.
        success_steps: An episode succeeds when ``goal_achieved`` holds on more steps than this.
        init_state_keys: Keys of mj_envs' ``init_state_dict`` for this task.
        proprio_joints: The joints whose angles form the proprioception, in ``qpos`` order.
    """

    name: str
    original: str
    xml: str
    horizon: int
    action_dim: int
    proprio_dim: int
    success_steps: int
    init_state_keys: tuple[str, ...]
    proprio_joints: tuple[str, ...]


HAND_JOINTS = ("WRJ1", "WRJ0", "FFJ3", "FFJ2", "FFJ1", "FFJ0", "MFJ3", "MFJ2", "MFJ1", "MFJ0",
               "RFJ3", "RFJ2", "RFJ1", "RFJ0", "LFJ4", "LFJ3", "LFJ2", "LFJ1", "LFJ0",
               "THJ4", "THJ3", "THJ2", "THJ1", "THJ0")
"""The 24 hand joints, in ``qpos`` order."""
ARM_JOINTS = ("ARTx", "ARTy", "ARTz", "ARRx", "ARRy", "ARRz")
"""Relocate's 6 arm joints (``qpos[0:6]``)."""

TASKS: dict[str, AdroitTask] = {
    "pen": AdroitTask("pen", "pen-v0", "adroit_pen.xml", 100, 24, 24, 20, ("qpos", "qvel", "desired_orien"),
                      HAND_JOINTS),
    "relocate": AdroitTask("relocate", "relocate-v0", "adroit_relocate.xml", 200, 30, 30, 25,
                           ("qpos", "qvel", "obj_pos", "target_pos"), ARM_JOINTS + HAND_JOINTS),
}

PEN_DISTANCE = 0.075
"""Pen: ``goal_achieved`` needs the pen within this distance of ``eps_ball``..."""
PEN_SIMILARITY = 0.95
"""...and the cosine between pen and target axes above this."""
RELOCATE_DISTANCE = 0.1
"""Relocate: ``goal_achieved`` when the ball is within this distance of the target."""

def euler2quat(euler: Sequence[float]) -> np.ndarray:
    """Gymnasium-Robotics' / mj_envs' ``euler2quat`` (static x-y-z Euler angles, ``wxyz``)."""
    from gymnasium_robotics.utils.rotations import euler2quat as _e2q

    return np.asarray(_e2q(np.asarray(euler, dtype=np.float64)), dtype=np.float64)


def _assets_root() -> Path:
    import gymnasium_robotics

    return Path(gymnasium_robotics.__file__).parent / "envs" / "assets" / "adroit_hand"


def model_xml_path(task: str) -> Path:
    """The Gymnasium-Robotics Adroit model of ``task``."""
    return _assets_root() / TASKS[task].xml


@functools.lru_cache(maxsize=4)
def _compiled_model(task: str) -> Any:
    """``task``'s model with mj_envs' actuator gains, compiled once per process (copied per env)."""
    import mujoco

    m = mujoco.MjModel.from_xml_path(str(model_xml_path(task)))
    wr = slice(m.actuator("A_WRJ1").id, m.actuator("A_WRJ0").id + 1)
    fingers = slice(m.actuator("A_FFJ3").id, m.actuator("A_THJ0").id + 1)
    m.actuator_gainprm[wr, :3] = (10.0, 0.0, 0.0)
    m.actuator_biasprm[wr, :3] = (0.0, -10.0, 0.0)
    m.actuator_gainprm[fingers, :3] = (1.0, 0.0, 0.0)
    m.actuator_biasprm[fingers, :3] = (0.0, -1.0, 0.0)
    return m


def build_model(task: str) -> Any:
    """A fresh ``MjModel`` of ``task`` (each env owns one: the reset writes the target into it)."""
    return copy.deepcopy(_compiled_model(task))


class AdroitTaskEnv(MujocoTaskEnv):
    """What both Adroit tasks share: the model with mj_envs' gains, actions, the state with the
    per-episode model values, and the start of an episode. :class:`PenEnv` and
    :class:`RelocateEnv` are the tasks: their reset distribution, the values kept in the model,
    ``goal_achieved``, the reward, ``done`` and the observation.

    Args:
        suite: The suite that made it.
        task: ``pen`` or ``relocate``.
        render: Render settings, or ``None`` for an env that cannot render.
    """

    n_params: ClassVar[int]
    """Entries of :meth:`model_params` (the per-episode values kept in the model)."""

    def __init__(self, suite: "AdroitSuite", task: str, render: RenderSettings | None = None):
        prepare_env(suite, task, render)
        import mujoco

        self._mujoco = mujoco
        model = build_model(task)
        self._setup_mujoco(suite, task, render, model, mujoco.MjData(model))
        self.facts = TASKS[task]
        m = self.model
        if m.nu != self.facts.action_dim:
            raise EvalkitError(f"adroit {task}: model has {m.nu} actuators, expected {self.facts.action_dim}")
        names = [m.joint(i).name for i in range(m.njnt)]
        expected = list(self.facts.proprio_joints)
        if names[:len(expected)] != expected or m.nq != len(expected) + 6:
            raise EvalkitError(f"adroit {task}: unexpected joint layout {names}")
        lo, hi = m.actuator_ctrlrange[:, 0].copy(), m.actuator_ctrlrange[:, 1].copy()
        self.act_mid = 0.5 * (lo + hi)
        self.act_rng = 0.5 * (hi - lo)
        self._qpos0 = m.qpos0.copy()
        self.obj_bid = m.body("Object").id
        self.grasp_sid = m.site("S_grasp").id
        self._bind()
        self._dt = FRAME_SKIP * float(m.opt.timestep)
        self._physics_size = state_size(m)
        self._seed: int | None = None

    # --- what each task defines ----------------------------------------------------------
    @abc.abstractmethod
    def _bind(self) -> None:
        """Look up the task's bodies and sites in the model."""

    @abc.abstractmethod
    def _draw_params(self, rng: np.random.Generator) -> np.ndarray:
        """The per-episode model values (see :meth:`model_params`), drawn as mj_envs v0 does."""

    @abc.abstractmethod
    def model_params(self) -> np.ndarray:
        """The per-episode values stored in the model (``n_params`` entries)."""

    @abc.abstractmethod
    def _set_model_params(self, params: np.ndarray) -> None:
        """Write :meth:`model_params` values into the model."""

    def _started_episode(self) -> None:
        """After the start state's forward pass: anything the task measures once per episode."""

    @abc.abstractmethod
    def _init_state_params(self, state: dict[str, Any]) -> np.ndarray:
        """The model values of an mj_envs ``init_state_dict``."""

    @abc.abstractmethod
    def _init_state_extras(self, params: np.ndarray) -> dict[str, np.ndarray]:
        """The task's entries of :meth:`init_state_dict` besides ``qpos`` and ``qvel``."""

    @abc.abstractmethod
    def goal_terms(self) -> dict[str, float]:
        """The quantities ``goal_achieved`` and the reward are made of, now."""

    @abc.abstractmethod
    def goal_achieved(self) -> bool:
        """mj_envs v0's ``goal_achieved`` in the current state."""

    @abc.abstractmethod
    def _reward_done(self, g: dict[str, float]) -> tuple[float, bool]:
        """mj_envs v0's dense reward and ``done`` from :meth:`goal_terms`."""

    @abc.abstractmethod
    def observation(self) -> np.ndarray:
        """mj_envs v0's observation."""

    # --- episode -------------------------------------------------------------------------
    @property
    def dt(self) -> float:
        """Simulated seconds per step (0.01)."""
        return self._dt

    def _reset(self, seed: int) -> None:
        """Start an episode whose target (and ball placement) depend only on ``seed``."""
        rng = np.random.default_rng(int(seed))
        params = self._draw_params(rng)
        self._start(params, self._qpos0, np.zeros(self.model.nv))
        self._seed = int(seed)
        log.debug("adroit %s reset(seed=%d): %s", self.task, seed, params)

    def _start(self, params: np.ndarray, qpos: np.ndarray, qvel: np.ndarray) -> None:
        mj, m, d = self._mujoco, self.model, self.data
        self._set_model_params(np.asarray(params, dtype=np.float64))
        mj.mj_resetData(m, d)
        d.qpos[:] = qpos
        d.qvel[:] = qvel
        mj.mj_forward(m, d)
        self._started_episode()
        self._started = True  # reset(seed), an init_state_dict or a stored state: an episode is on

    def set_init_state_dict(self, state: dict[str, Any]) -> None:
        """Start from an mj_envs ``init_state_dict`` (CortexBench's demo pickles carry one per path).

        pen: ``qpos`` (30), ``qvel`` (30), ``desired_orien`` (target quaternion); relocate:
        ``qpos`` (36), ``qvel`` (36), ``obj_pos`` (the ball's position at the start, i.e. its
        body position), ``target_pos``.
        """
        missing = [k for k in self.facts.init_state_keys if k not in state]
        if missing:
            raise EvalkitError(f"adroit {self.task}: init_state_dict lacks {', '.join(missing)}")
        qpos = np.asarray(state["qpos"], dtype=np.float64).reshape(-1)
        qvel = np.asarray(state["qvel"], dtype=np.float64).reshape(-1)
        if qpos.shape != (self.model.nq,) or qvel.shape != (self.model.nv,):
            raise EvalkitError(f"adroit {self.task}: init_state_dict qpos/qvel have {qpos.shape}/{qvel.shape}, "
                               f"expected ({self.model.nq},)/({self.model.nv},)")
        self._start(self._init_state_params(state), qpos, qvel)

    def init_state_dict(self) -> dict[str, np.ndarray]:
        """mj_envs' ``get_env_state`` of the current state, in ``init_state_dict`` form."""
        d = self.data
        return {"qpos": d.qpos.copy(), "qvel": d.qvel.copy(), **self._init_state_extras(self.model_params())}

    def _step(self, a: np.ndarray) -> StepResult:
        """Apply one action (in ``[-1, 1]``) for ``dt`` seconds."""
        self.data.ctrl[:] = self.act_mid + a * self.act_rng
        self._mujoco.mj_step(self.model, self.data, nstep=FRAME_SKIP)
        # mj_step leaves body poses one substep behind qpos; a forward pass makes the live
        # frame (and the success test) equal to those of the re-rendered stored state.
        forward_keeping_warmstart(self.model, self.data)
        return self.evaluate()

    def evaluate(self) -> StepResult:
        """Reward (mj_envs v0 dense), ``goal_achieved`` and ``done`` of the current state."""
        g = self.goal_terms()
        reward, done = self._reward_done(g)
        return StepResult(reward=float(reward), success=self.goal_achieved(), info=g, done=bool(done))

    def proprio(self) -> np.ndarray:
        """The leading ``qpos`` entries of the task's proprioception joints, ``float32``."""
        return self.data.qpos[:self.facts.proprio_dim].astype(np.float32)

    # --- state ---------------------------------------------------------------------------
    def get_state(self) -> np.ndarray:
        """``mjSTATE_INTEGRATION`` state ++ the per-episode model values (:meth:`model_params`)."""
        return np.concatenate([super().get_state(), self.model_params()])

    @property
    def state_size(self) -> int:
        """Entries of :meth:`get_state`."""
        return self._physics_size + self.n_params

    def set_state(self, state: np.ndarray) -> None:
        """Restore a state from :meth:`get_state` (model values included)."""
        state = np.asarray(state, dtype=np.float64).reshape(-1)
        if state.shape[0] != self.state_size:
            raise EvalkitError(
                f"adroit {self.task}: state has {state.shape[0]} entries, expected {self.state_size} "
                "(a state from another task or MuJoCo version?)"
            )
        self._set_model_params(state[self._physics_size:])
        super().set_state(state[:self._physics_size])
        self._started = True

    # render and close: MujocoTaskEnv's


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
