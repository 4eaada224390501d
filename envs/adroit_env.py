"""The Adroit hand model and :class:`AdroitTaskEnv`, what the pen and relocate envs share.

The task table (:data:`TASKS`), the Gymnasium-Robotics model with mj_envs' actuator gains
(:func:`build_model`), and the env base: action mapping, the episode start, mj_envs'
``init_state_dict`` and the state with the per-episode model values. The two task envs and the
suite are in :mod:`evalkit.envs.adroit`, whose docstring describes the model, tasks and state.
"""

from __future__ import annotations

import abc
import copy
import functools
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, Sequence

import numpy as np

from evalkit.envs.base import StepResult
from evalkit.envs.mujoco_state import MujocoTaskEnv, forward_keeping_warmstart, state_size
from evalkit.errors import EvalkitError
from evalkit.render import RenderSettings

if TYPE_CHECKING:
    from evalkit.envs.adroit import AdroitSuite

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
        self._mujoco = self._setup_mujoco(suite, task, render, lambda: build_model(task))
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


