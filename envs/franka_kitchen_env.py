"""The Franka Kitchen model and :class:`FrankaKitchenTaskEnv`, one kitchen task in MuJoCo.

The constants of control, reset and a step's ``solved`` test, the task goals
(:data:`TASK_GOALS`, :data:`GOAL_JOINTS`), the Gymnasium-Robotics kitchen model with R3M's
cameras (:func:`build_model`) and the env: joint-velocity actions, the randomised reset and the
``solved`` test. The suite (horizon, episode success, protocols) is in
:mod:`evalkit.envs.franka_kitchen`, whose docstring describes the model, control, tasks,
success and reset.
"""

from __future__ import annotations

import copy
import functools
import logging
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from evalkit.envs.base import StepResult
from evalkit.envs.mujoco_state import MujocoTaskEnv, forward_keeping_warmstart
from evalkit.errors import EvalkitError
from evalkit.render import RenderSettings

if TYPE_CHECKING:
    from evalkit.envs.franka_kitchen import FrankaKitchenSuite

log = logging.getLogger(__name__)

FRAME_SKIP = 40
"""Physics steps per control step (0.002 s each: 0.08 s per step, as the original)."""
SOLVED_TOLERANCE = 0.15
"""A goal joint is solved when its error is below this fraction of its range."""
ROBOT_NOISE = 0.05
"""Robot joints start at ``key + ROBOT_NOISE * (u - 0.5) * range``: up to +-2.5% of the range."""
DESK_SHIFT = 0.1
"""The desk body is shifted by ``U(-DESK_SHIFT, DESK_SHIFT)`` on each axis at reset."""
MAX_START_CONTACTS = 4
"""A desk shift is redrawn while the start pose has more contacts than this."""
ACTION_SCALE = 2.0 * np.pi
"""Action ``a`` in ``[-1, 1]`` is a joint velocity of ``ACTION_SCALE * a`` rad/s (m/s for fingers): the
original's ``vel_range`` of +-4 pi / 2 for every actuator (RoboHive ``relay_kitchen/assets/
franka_kitchen.config``), which its ``act_mode="vel"`` un-normalises the action with."""

ORIGINAL_START_QPOS = np.array([0.101020992, -1.76349747, 1.88974607, -2.4766171, 0.325189114, 0.82909441,
                                1.62463629, 0.039976038, 0.0399791002])
"""The 9 robot joints of the original's start pose: keyframe 1 of mj_envs' ``relay_kitchen/assets/
franka_kitchen.xml``, which ``KitchenBase`` copies into ``init_qpos`` (this model has only keyframe 0,
whose arm differs by up to 0.08 rad and whose fingers are closed)."""
ORIGINAL_START_QVEL = np.array([-0.0124094905, 0.000307730486, 0.0210558046, -0.0211170651, 0.0128676305,
                                0.0264535546, -0.00749515183, -0.000134369839, 0.000250969693])
"""The same keyframe's robot joint velocities (``init_qvel``; the objects' are ~0)."""

ROBOT_JOINTS = tuple(f"robot:panda0_joint{i}" for i in range(1, 8)) + (
    "robot:panda0_finger_joint1", "robot:panda0_finger_joint2")
"""The 9 robot joints (qpos 0-8): the proprioception and the action's order."""


@dataclass(frozen=True)
class KitchenCamera:
    """A camera the original XML defines and this suite adds to the model with ``MjSpec``."""

    name: str
    target_body: str
    pos: tuple[float, float, float]


ADDED_CAMERAS = (
    KitchenCamera("left_cap2", "knob 1", (-1.4, -1.0, 1.8)),
    KitchenCamera("right_cap2", "microwave", (1.3, -0.7, 3.4)),
)
"""R3M's cameras, at the original world positions (the two world frames coincide)."""

TASK_GOALS: dict[str, tuple[str, float, str]] = {
    "knob1_on": ("knob_Joint_1", -1.57, "knob1_joint"),
    "light_on": ("light_switch", -0.7, "lightswitch_joint"),
    "sdoor_open": ("slide_cabinet", 0.44, "slidedoor_joint"),
    "ldoor_open": ("left_hinge_cabinet", -1.25, "leftdoorhinge"),
    "micro_open": ("microwave", -1.25, "microjoint"),
}
"""task -> (joint in this model, goal value, the original joint's name)."""

GOAL_JOINTS: dict[str, str] = {
    "knob_Joint_1": "knob1_joint",
    "knob_Joint_2": "knob2_joint",
    "knob_Joint_3": "knob3_joint",
    "knob_Joint_4": "knob4_joint",
    "light_switch": "lightswitch_joint",
    "slide_cabinet": "slidedoor_joint",
    "left_hinge_cabinet": "leftdoorhinge",
    "right_hinge_cabinet": "rightdoorhinge",
    "microwave": "microjoint",
}
"""The articulated goal joints: this model's name -> the original's (order as the original)."""

OBSERVED_SITES = ("knob1_site", "knob2_site", "knob3_site", "knob4_site", "light_site", "slide_site",
                  "hinge_site1", "hinge_site2", "microhandle_site", "kettle_site")
"""The sites whose offset from the end effector the observation holds: the original's
``INTERACTION_SITES`` without repeats (``kettle_site0`` is listed six times there, one dict key in its
observation), by this model's names (``leftdoor_site``, ``rightdoor_site`` and ``kettle_site0`` there)."""

KETTLE_POS_RANGE = 3.0
"""Range of the original kettle slide joints ``kettle0:T{x,y,z}`` (each 3.0 m)."""
KETTLE_ROT_RANGE = 6.28
"""Range of the original kettle hinge joints ``kettle0:R{x,y,z}`` (each 6.28 rad)."""


def _assets_root() -> Path:
    import gymnasium_robotics

    return Path(gymnasium_robotics.__file__).parent / "envs" / "assets" / "kitchen_franka"


def model_xml_path() -> Path:
    """The Gymnasium-Robotics kitchen model this suite builds on."""
    return _assets_root() / "kitchen_assets" / "kitchen_env_model.xml"


def _robot_bounds() -> tuple[np.ndarray, np.ndarray]:
    """``pos_bound`` and ``vel_bound`` of the 9 robot joints from ``franka_config.xml``."""
    root = ET.parse(_assets_root() / "franka_assets" / "franka_config.xml").getroot()
    pos, vel = [], []
    for i in range(9):
        node = root.find(f"qpos{i}")
        if node is None:
            raise EvalkitError(f"franka_config.xml has no qpos{i} entry")
        pos.append([float(v) for v in node.attrib["pos_bound"].split()])
        vel.append([float(v) for v in node.attrib["vel_bound"].split()])
    return np.array(pos, dtype=np.float64), np.array(vel, dtype=np.float64)


@functools.lru_cache(maxsize=1)
def _compiled_model() -> Any:
    """The kitchen model with :data:`ADDED_CAMERAS`, compiled once per process, never edited."""
    import mujoco

    spec = mujoco.MjSpec.from_file(str(model_xml_path()))
    for cam in ADDED_CAMERAS:
        spec.worldbody.add_camera(
            name=cam.name,
            mode=mujoco.mjtCamLight.mjCAMLIGHT_TARGETBODY,
            targetbody=cam.target_body,
            pos=list(cam.pos),
        )
    return spec.compile()


def build_model() -> Any:
    """A fresh ``MjModel`` of the kitchen with R3M's cameras (a copy the caller may edit)."""
    return copy.deepcopy(_compiled_model())


@functools.lru_cache(maxsize=1)
def _shared_model() -> Any:
    """The one ``MjModel`` the kitchen envs of this process share (61 MB, half of it textures).

    An env's only edit of its model is the desk shift (one ``body_pos`` row), so every env keeps
    its own row and writes it back whenever it reads :attr:`FrankaKitchenTaskEnv.model`: a copy per
    env made a 50-episode evaluation hold 3 GB of identical models.
    """
    return build_model()


def _quat_angle(q0: np.ndarray, q1: np.ndarray) -> float:
    """Rotation angle (rad) between two unit quaternions."""
    d = abs(float(np.dot(q0, q1))) / max(float(np.linalg.norm(q0) * np.linalg.norm(q1)), 1e-12)
    return 2.0 * float(np.arccos(min(1.0, d)))


class FrankaKitchenTaskEnv(MujocoTaskEnv):
    """One kitchen task, deterministic for a reset seed: the kitchen model (shared by every env of
    this process), its desk moved per episode, and the goal vector of ``task``, one of
    :attr:`FrankaKitchenSuite.tasks` (``render``: settings, or ``None`` for an env that cannot
    render)."""

    def __init__(self, suite: "FrankaKitchenSuite", task: str, render: RenderSettings | None = None):
        self._mujoco = self._setup_mujoco(suite, task, render, _shared_model)
        pristine = _compiled_model()  # the desk where the model has it, whatever another env wrote
        self._desk_id = pristine.body("desk").id
        self._desk_pos0 = pristine.body_pos[self._desk_id].copy()
        self._desk_pos = self._desk_pos0.copy()
        m = self.model
        if m.nkey < 1:
            raise EvalkitError("the kitchen model has no keyframe to start from")
        self._key_qpos = m.key_qpos[0].copy()
        self._robot_qadr = np.array([m.jnt_qposadr[m.joint(j).id] for j in ROBOT_JOINTS])
        if not np.array_equal(self._robot_qadr, np.arange(9)):
            raise EvalkitError(f"unexpected robot joint layout in the kitchen model: {self._robot_qadr}")
        self._robot_range = np.array([m.jnt_range[m.joint(j).id] for j in ROBOT_JOINTS])
        self._pos_bound, self._vel_bound = _robot_bounds()
        self._dt = FRAME_SKIP * float(m.opt.timestep)

        # Goal vector: task joint -> goal; every other articulated joint -> its start value.
        joint, goal, _orig = TASK_GOALS[task]
        self.goal_joint = joint
        self._goal_qadr = np.array([m.jnt_qposadr[m.joint(j).id] for j in GOAL_JOINTS])
        ranges = np.array([m.jnt_range[m.joint(j).id] for j in GOAL_JOINTS])
        self.goal_ranges = ranges[:, 1] - ranges[:, 0]
        self.goal = self._key_qpos[self._goal_qadr].copy()
        self._goal_index = list(GOAL_JOINTS).index(joint)
        self.goal[self._goal_index] = goal
        self.goal_tolerance = SOLVED_TOLERANCE * float(self.goal_ranges[self._goal_index])
        """The task's goal joint counts as solved within this error (0.15 x its range)."""
        kettle = m.joint("kettle")
        self._kettle_qadr = int(m.jnt_qposadr[kettle.id])
        self._kettle_start = self._key_qpos[self._kettle_qadr:self._kettle_qadr + 7].copy()
        start_rot = self._kettle_start[3:] / np.linalg.norm(self._kettle_start[3:])
        self._kettle_start_inv = np.empty(4)
        self._mujoco.mju_negQuat(self._kettle_start_inv, start_rot)
        self._goal_obs = np.concatenate([self.goal, self._kettle_start[:3], np.zeros(3)])
        self._ee_sid = m.site("end_effector").id
        self._observed_sids = np.array([m.site(s).id for s in OBSERVED_SITES])

        self._seed: int | None = None
        self.desk_shift = np.zeros(3)

    @property  # type: ignore[override]
    def model(self) -> Any:
        """The process's shared kitchen ``MjModel``, with this env's desk shift written in.

        Every physics call and frame of this env goes through this property, so each sees its
        own desk; a caller keeping the returned model across another kitchen env's step reads it
        again first (``env.model``).
        """
        return self._with_my_desk()

    def _with_my_desk(self) -> Any:
        """Write this env's desk position into the shared model; the model."""
        m = self._model
        m.body_pos[self._desk_id] = self._desk_pos
        return m

    @model.setter
    def model(self, value: Any) -> None:
        self._model = value

    # --- episode -------------------------------------------------------------------------
    @property
    def action_scale(self) -> float:
        """Joint velocity (rad/s) of an action entry of 1."""
        return ACTION_SCALE

    @property
    def dt(self) -> float:
        """Simulated seconds per step (0.08)."""
        return self._dt

    def _start_qpos(self, rng: np.random.Generator) -> np.ndarray:
        qpos = self._key_qpos.copy()
        qpos[:9] = ORIGINAL_START_QPOS
        span = self._robot_range[:, 1] - self._robot_range[:, 0]
        qpos[:9] += ROBOT_NOISE * (rng.uniform(size=9) - 0.5) * span
        return qpos

    def _reset(self, seed: int) -> None:
        """Start an episode whose robot pose and desk shift depend only on ``seed``."""
        mj, m, d = self._mujoco, self.model, self.data
        rng = np.random.default_rng(int(seed))
        qpos = self._start_qpos(rng)
        for attempt in range(1000):
            shift = rng.uniform(-DESK_SHIFT, DESK_SHIFT, size=3)
            self._desk_pos = self._desk_pos0 + shift
            self._with_my_desk()
            mj.mj_resetData(m, d)
            d.qpos[:] = qpos
            d.qvel[:] = 0.0
            d.qvel[:9] = ORIGINAL_START_QVEL
            d.ctrl[:] = np.clip(qpos[:9], self._pos_bound[:, 0], self._pos_bound[:, 1])
            mj.mj_forward(m, d)
            if d.ncon <= MAX_START_CONTACTS:
                break
        else:
            raise EvalkitError(f"franka_kitchen: no collision-free desk shift for seed {seed}")
        forward_keeping_warmstart(self.model, self.data)
        self.desk_shift = shift
        self._seed = int(seed)
        log.debug("franka_kitchen %s reset(seed=%d): desk shift %s after %d redraws", self.task, seed,
                  shift, attempt)

    def _step(self, a: np.ndarray) -> StepResult:
        """Apply one joint-velocity action (in ``[-1, 1]``) for ``dt`` seconds."""
        vel = np.clip(ACTION_SCALE * a, self._vel_bound[:, 0], self._vel_bound[:, 1])
        target = self.data.qpos[:9] + vel * self._dt
        self.data.ctrl[:] = np.clip(target, self._pos_bound[:, 0], self._pos_bound[:, 1])
        self._mujoco.mj_step(self.model, self.data, nstep=FRAME_SKIP)
        # mj_step leaves body poses one substep behind qpos; a forward pass makes the live
        # frame (and the expert's reading) equal to one re-rendered from the stored state.
        forward_keeping_warmstart(self.model, self.data)
        err = self.goal_errors()
        solved = self.is_solved()
        return StepResult(reward=-float(np.sum(np.abs(err))), success=solved,
                          info={"goal_error": float(abs(err[self._goal_index]))})

    def goal_errors(self) -> np.ndarray:
        """Goal minus current value of every articulated goal joint (order of :data:`GOAL_JOINTS`)."""
        return self.goal - self.data.qpos[self._goal_qadr]

    def is_solved(self) -> bool:
        """The original ``solved``: every goal joint's error below 0.15 x its range (kettle included)."""
        if not np.all(np.abs(self.goal_errors()) < SOLVED_TOLERANCE * self.goal_ranges):
            return False
        k = self.data.qpos[self._kettle_qadr:self._kettle_qadr + 7]
        if np.any(np.abs(k[:3] - self._kettle_start[:3]) >= SOLVED_TOLERANCE * KETTLE_POS_RANGE):
            return False
        return _quat_angle(k[3:], self._kettle_start[3:]) < SOLVED_TOLERANCE * KETTLE_ROT_RANGE

    def proprio(self) -> np.ndarray:
        """The 9 robot joint positions (7 arm + 2 fingers), ``float32 [9]``."""
        return self.data.qpos[:9].astype(np.float32)

    def observation(self) -> np.ndarray:
        """The kitchen ``-v3`` envs' own state observation, read in this episode's kitchen, ``[72]``.

        The keys R3M's ``kitchen_<task>-v3`` envs register (RoboHive ``relay_kitchen/__init__.py``,
        "the distance between end effector and all relevant objects"), in their order: ``hand_jnt``
        (the 9 robot joints), ``objs_jnt`` (the 9 articulated joints of :data:`GOAL_JOINTS`, then the
        kettle's position and its rotation from the start as a rotation vector, for the original's
        3 slide and 3 hinge joints), ``goal`` (the same 15, at the task's goal), ``end_effector``
        (its world position) and ``<site>_err`` (site minus end effector) for each of
        :data:`OBSERVED_SITES`. No velocities, as the original. The original reads the sites in an
        unshifted copy of the model (its ``sim_obsd``), so its observation does not show the desk
        shift; here they are read in the shifted kitchen, so the errors carry it, and a state-based
        policy (``backbone=state``) can tell where the handles and switches are.
        """
        d = self.data
        ee = d.site_xpos[self._ee_sid]
        errors = d.site_xpos[self._observed_sids] - ee
        return np.concatenate([d.qpos[:9], self._objs_jnt(), self._goal_obs, ee, errors.ravel()]).astype(np.float64)

    def _objs_jnt(self) -> np.ndarray:
        """The 15 ``objs_jnt`` of the original: the goal joints, the kettle's position and rotation."""
        mj = self._mujoco
        k = self.data.qpos[self._kettle_qadr:self._kettle_qadr + 7]
        rel, rotvec = np.empty(4), np.empty(3)
        mj.mju_mulQuat(rel, k[3:], self._kettle_start_inv)
        mj.mju_quat2Vel(rotvec, rel, 1.0)
        return np.concatenate([self.data.qpos[self._goal_qadr], k[:3], rotvec])

    def render(self, camera: str) -> np.ndarray:
        """The current frame from ``camera`` (MujocoTaskEnv's, with this env's desk in the shared model)."""
        self._with_my_desk()
        return super().render(camera)

    # state (get_state, set_state) and close: MujocoTaskEnv's
