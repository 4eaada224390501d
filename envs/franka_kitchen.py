"""Franka Kitchen: R3M's five single tasks rebuilt on the Gymnasium-Robotics kitchen model.

The original environments (``kitchen_<task>-v3`` from mj_envs / RoboHive v0.0.5 with R3M's
``KitchenFrankaRandomDesk`` reset, on mujoco-py) no longer install. This suite rebuilds
their semantics on the kitchen assets shipped with ``gymnasium-robotics`` and simulates
them with MuJoCo directly; Gymnasium-Robotics' own ``FrankaKitchen-v1`` (a multi-task goal
env with observation noise and a 280-step limit) is not used. Numbers are therefore
comparable across evalkit runs, not with the published mj_envs numbers; the benchmark tag
names the simulator and assets (:meth:`FrankaKitchenSuite.benchmark_tag`).

Model. ``kitchen_assets/kitchen_env_model.xml`` is loaded with MuJoCo's model editing
(``mujoco.MjSpec``) and two cameras are added to its worldbody before compiling, exactly as
the original XML defines them (RoboHive ``relay_kitchen/assets/franka_kitchen.xml``)::

    left_cap2   mode=targetbody  target body "knob 1"     pos (-1.4, -1.0, 1.8)
    right_cap2  mode=targetbody  target body "microwave"  pos ( 1.3, -0.7, 3.4)

Both models put the robot base at ``(0, 0, 1.8)`` (``euler 0 0 1.57``) and the ``desk`` body
(which holds the oven, knobs, cabinets and microwave) at ``(-0.1, 0.75, 0)``, with the
``microwave`` body at the same pose inside the desk, so the translation between the two
world frames is zero and the original positions are used unchanged. The cameras are
world-fixed and track their target body, so they follow the desk when the reset shifts it,
as in the original. The model's own cameras ``left_cap`` and ``right_cap`` are exposed too.
MuJoCo's ``Renderer`` returns rows top-down, so the old code's vertical flip (for
mujoco-py's bottom-up frames) is not needed: every camera is upright as rendered.

Control. Actions are 9-D in ``[-1, 1]``: joint velocities ``2 pi a`` rad/s (the original
config's ``vel_range`` +-4 pi / 2; clipped to ``vel_bound`` +-10 of ``franka_config.xml``),
integrated over one control step into a position target ``q + v dt`` clipped to the
config's ``pos_bound`` and sent to the model's position actuators, then ``frame_skip = 40``
physics steps of ``0.002 s``: ``dt = 0.08 s`` per step, as the original. ``q`` is the
simulator's joint position (the observation noise of FrankaKitchen-v1 is not part of this
benchmark), so the transition depends on the MuJoCo state only.

Tasks (goal joint in this model; original joint, goal; range in this model):

============ ====================== =================== ======= ==========
task         joint (qpos index)     original joint      goal    range
============ ====================== =================== ======= ==========
knob1_on     ``knob_Joint_1`` [9]   ``knob1_joint``     -1.57   [-1.57, 0]
light_on     ``light_switch`` [17]  ``lightswitch_joint`` -0.7  [-0.7, 0]
sdoor_open   ``slide_cabinet`` [19] ``slidedoor_joint`` 0.44    [0, 0.44]
ldoor_open   ``left_hinge_cabinet`` [20] ``leftdoorhinge`` -1.25 [-1.57, 0]
micro_open   ``microwave`` [22]     ``microjoint``      -1.25   [-2.094, 0]
============ ====================== =================== ======= ==========

Success (the original's ``solved``): the original goal vector covers all articulated
objects and the kettle; every joint other than the task's has its start value as goal.
A step is solved when every goal joint's error is below ``0.15 x`` that joint's range;
an episode succeeds when more than 5 of its 50 steps are solved. The goal joints here are
the 9 articulated joints (:data:`GOAL_JOINTS`, mapped by name as in the table plus
``knob_Joint_2..4`` <- ``knob2..4_joint``, ``right_hinge_cabinet`` <- ``rightdoorhinge``)
with this model's ranges, and the kettle: its original slide joints ``Tx, Ty, Tz`` (range
3.0 each) become the free joint's position, and its three hinges (range 6.28) become the
rotation angle from its start orientation (this model gives the kettle a free joint).

Reset (R3M's ``KitchenFrankaRandomDesk``): the robot starts from the original's start pose, its
keyframe 1 ("obtained from one of the RPL demonstrations", mj_envs ``relay_kitchen``: arm posture
within 0.08 rad of this model's keyframe 0, fingers open at 0.04, and that keyframe's small joint
velocities; :data:`ORIGINAL_START_QPOS`, :data:`ORIGINAL_START_QVEL`), the objects from this model's
keyframe 0 (all articulated objects at 0, as in the original's), robot joints perturbed by
``0.05 (u - 0.5) x range`` (up to +-2.5% of each joint's range), and the desk body shifted by
``U(-0.1, 0.1)`` per axis, redrawn while the start pose has more than 4 contacts (the 4 of
the kettle resting on the oven). Everything is drawn from ``np.random.default_rng(seed)``.

State. :meth:`FrankaKitchenTaskEnv.get_state` stores ``mjSTATE_INTEGRATION``; the desk
shift lives in the model (``body_pos``) and is restored by ``reset(seed)``.
"""

from __future__ import annotations

import copy
import functools
import logging
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Sequence

import numpy as np

from evalkit.envs import register_suite
from evalkit.envs.base import Expert, StepResult, Suite, TaskSpec
from evalkit.envs.mujoco_state import MujocoTaskEnv, forward_keeping_warmstart, prepare_env
from evalkit.errors import EvalkitError
from evalkit.render import RenderSettings

log = logging.getLogger(__name__)

HORIZON = 50
"""Steps per episode (the original ``max_episode_steps``)."""
FRAME_SKIP = 40
"""Physics steps per control step (0.002 s each: 0.08 s per step, as the original)."""
SOLVED_STEPS_TO_SUCCEED = 5
"""An episode succeeds when more than this many steps are solved."""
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
    """The kitchen model with :data:`ADDED_CAMERAS`, compiled once per process (copied per env)."""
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
    """A fresh ``MjModel`` of the kitchen with R3M's cameras (each env owns one: the reset edits it)."""
    return copy.deepcopy(_compiled_model())


def _quat_angle(q0: np.ndarray, q1: np.ndarray) -> float:
    """Rotation angle (rad) between two unit quaternions."""
    d = abs(float(np.dot(q0, q1))) / max(float(np.linalg.norm(q0) * np.linalg.norm(q1)), 1e-12)
    return 2.0 * float(np.arccos(min(1.0, d)))


class FrankaKitchenTaskEnv(MujocoTaskEnv):
    """One kitchen task, deterministic for a reset seed.

    Args:
        suite: The suite that made it.
        task: One of :attr:`FrankaKitchenSuite.tasks`.
        render: Render settings, or ``None`` for an env that cannot render.
    """

    def __init__(self, suite: "FrankaKitchenSuite", task: str, render: RenderSettings | None = None):
        prepare_env(suite, task, render)
        import mujoco

        self._mujoco = mujoco
        model = build_model()
        self._setup_mujoco(suite, task, render, model, mujoco.MjData(model))
        m = self.model
        if m.nkey < 1:
            raise EvalkitError("the kitchen model has no keyframe to start from")
        self._key_qpos = m.key_qpos[0].copy()
        self._robot_qadr = np.array([m.jnt_qposadr[m.joint(j).id] for j in ROBOT_JOINTS])
        if not np.array_equal(self._robot_qadr, np.arange(9)):
            raise EvalkitError(f"unexpected robot joint layout in the kitchen model: {self._robot_qadr}")
        self._robot_range = np.array([m.jnt_range[m.joint(j).id] for j in ROBOT_JOINTS])
        self._pos_bound, self._vel_bound = _robot_bounds()
        self._desk_id = m.body("desk").id
        self._desk_pos0 = m.body_pos[self._desk_id].copy()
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

        self._seed: int | None = None
        self.desk_shift = np.zeros(3)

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
            m.body_pos[self._desk_id] = self._desk_pos0 + shift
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
        """``qpos ++ qvel`` of the whole model, noise-free, then the reset's desk shift (3).

        The desk shift moves every kitchen object in the world but no joint, so without it a
        state-based policy (``backbone=state``) could not tell where the handles and switches are.
        """
        return np.concatenate([self.data.qpos, self.data.qvel, self.desk_shift]).astype(np.float64)

    # state (get_state, set_state), render and close: MujocoTaskEnv's


@register_suite
class FrankaKitchenSuite(Suite):
    """R3M's five Franka Kitchen tasks on the Gymnasium-Robotics kitchen model."""

    name: ClassVar[str] = "franka_kitchen"
    tasks: ClassVar[tuple[str, ...]] = tuple(TASK_GOALS)
    cameras: ClassVar[tuple[str, ...]] = ("left_cap2", "right_cap2", "left_cap", "right_cap")
    default_camera: ClassVar[str] = "left_cap2"
    protocol_cameras: ClassVar[tuple[str, ...]] = ("left_cap2", "right_cap2")  # R3M evaluates both
    extra: ClassVar[str] = "kitchen"
    metrics: ClassVar[tuple[str, ...]] = ("success", "solved_steps")
    requires: ClassVar[tuple[str, ...]] = ("gymnasium_robotics",)
    packages: ClassVar[tuple[str, ...]] = ("gymnasium-robotics", "mujoco")
    gym_name: ClassVar[str] = "FrankaKitchen"
    policy: ClassVar[str] = "r3m"  # R3M's FCNetwork: BatchNorm1d + MLP (256, 256) tanh, last Linear x1e-2
    protocols: ClassVar[dict[str, dict[str, Any]]] = {
        "paper": {  # R3M evaluation/r3meval: 20,000 steps, batch 32, Adam 1e-3, 50 rollouts per 1,000 steps
            "demos": 25,
            "seeds": [0, 1000, 2000, 3000],  # the ToBo paper's 4 seeds, spaced so that no two share an episode
            "train": {
                "unit": "step",
                "length": 20000,  # whole epochs until the step count passes 20,000 (20,007 with 25 demos)
                "batch_size": 32,
                "optimizer": "adam",
                "lr": 1.0e-3,
                "sampling": "replacement",  # BC.fit: int(N / 32) minibatches an epoch, np.random.choice(N, size=32)
                "eval_every": 1000,  # after the epoch that reaches or crosses each multiple of 1,000 steps
                "eval_offset": 0,
            },
            "eval": {
                "episodes": 50,
                "seed_mode": "epoch",  # base seed = seed + the 0-based epoch just trained; episode j: base + j
            },
        },
        "quick": {
            "demos": 5,
            "seeds": [0, 1000, 2000],
            "train": {"unit": "step", "length": 300, "batch_size": 32, "sampling": "replacement", "eval_every": 150,
                      "eval_offset": 0},
            "eval": {"episodes": 5, "seed_mode": "epoch"},
        },
    }

    def benchmark_tag(self) -> str:
        """E.g. ``kitchen-r3m5v3-gymrobotics1.4.2-assets-mujoco3.3.0``.

        Names what differs from the original (mj_envs kitchen v3 on mujoco-py): the rebuilt
        tasks (``r3m5``: R3M's five tasks, reset noise, success rule, cameras, noise-free
        proprioception, the kettle's free joint scored as the original's six joints, actions
        scaled by the original's +-2 pi rad/s, the robot starting from the original's start
        pose), their revision (``v3``; records with another revision were made by other task
        code and are never reported together with these), the Gymnasium-Robotics kitchen
        assets and their version, and the MuJoCo version. Render settings and resolution are
        named by the run's benchmark id.
        """
        v = self.versions()
        return f"kitchen-r3m5v3-gymrobotics{v['gymnasium-robotics']}-assets-mujoco{v['mujoco']}"

    def task_spec(self, task: str) -> TaskSpec:
        """50 steps, 9-D joint-velocity actions in ``[-1, 1]``, 9-D proprioception."""
        self.check_task(task)
        return TaskSpec(suite=self.name, name=task, horizon=HORIZON, action_dim=9, proprio_dim=9,
                        action_low=-1.0, action_high=1.0)

    def make_env(self, task: str, render: RenderSettings | None = None) -> FrankaKitchenTaskEnv:
        """A new env for ``task``; ``render=None`` makes one that cannot render."""
        return FrankaKitchenTaskEnv(self, task, render)

    def make_expert(self, task: str) -> Expert:
        """The scripted Jacobian controller for ``task``, its parameters planned per episode
        (:class:`~evalkit.policies.experts.franka_kitchen.KitchenPlanningExpert`)."""
        self.check_task(task)
        self.check_available()
        from evalkit.policies.experts.franka_kitchen import KitchenPlanningExpert

        return KitchenPlanningExpert(task)

    def expert_note(self, task: str) -> str | None:
        """ldoor_open keeps the benchmark's definition with the expert's measured rate (71-76%)."""
        if task == "ldoor_open":
            return ("the benchmark's task kept as defined: in about a fifth of its resets no arm configuration "
                    "reaches behind the door's handle bar (hook_reach_error), and the expert solves 89-92% of the "
                    "others; 71-76% over all resets, so its kept demos lean towards resets in reach")
        return None

    def episode_metrics(self, steps: Sequence[StepResult], task: str) -> dict[str, float]:
        """``success``: solved on more than 5 steps (the original); ``solved_steps``: how many."""
        if not steps:
            raise EvalkitError("franka_kitchen: cannot score an episode with no steps")
        n = sum(bool(s.success) for s in steps)
        return {"success": float(n > SOLVED_STEPS_TO_SUCCEED), "solved_steps": float(n)}

    def describe(self) -> dict[str, Any]:
        """Tasks, cameras, metrics and the goal-joint mapping."""
        out = super().describe()
        out["goal_joints"] = {t: {"joint": j, "goal": g, "original": o} for t, (j, g, o) in TASK_GOALS.items()}
        return out

    def load_external_demos(self, path: Path, task: str, camera: str) -> Any:
        """R3M's demo pickle ``<path>/<camera>/<task>.pickle`` (see :mod:`evalkit.external_demos`)."""
        from evalkit.external_demos import load_r3m_demos

        return load_r3m_demos(path, task, camera, proprio_dim=self.task_spec(task).proprio_dim)
