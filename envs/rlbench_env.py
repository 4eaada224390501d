""":class:`RLBenchTaskEnv`, one RLBench task rebuilt on MuJoCo: reset placement, pose actions, grasping, detectors.

An action is RLBench's ``MoveArmThenGripper(EndEffectorPoseViaPlanning(), Discrete())`` in absolute mode:
a target tool position (3, world metres minus :data:`~evalkit.envs.rlbench_scene.ACTION_ORIGIN`), a
target tool orientation as a quaternion ``(x, y, z, w)`` (RLBench's order; normalised here, where
RLBench rejects a non-unit one) and the gripper (``> 0.5`` open, else closed). The arm moves along the
planned path (:mod:`evalkit.envs.rlbench_control`), stopping early when the task succeeds, then the
gripper acts: closing attaches any graspable object that overlaps the grasp detector (RLBench's
``Gripper.grasp``), opening releases it and lets it fall for 0.5 s (RLBench steps 10 more times).
A target outside the workspace or without a path is the step's failure and ends the episode
(``StepResult.done``), where RLBench raises ``InvalidActionError``.

State. ``mjSTATE_INTEGRATION`` holds the weld flags of the grasp (``eq_active``) and ``userdata``,
where a grasp stores the object's pose in the hand; :meth:`set_state` copies it back into the weld's
``eq_data``. The task frame's placement lives in the model (the static bodies' ``body_pos``/``body_quat``)
and is restored by ``reset(seed)``.
"""

from __future__ import annotations

import logging
import math
from typing import TYPE_CHECKING

import numpy as np

from evalkit.envs.base import StepResult
from evalkit.envs.mujoco_state import MujocoTaskEnv, forward_keeping_warmstart, write_state
from evalkit.envs.rlbench_control import PlanningError, Pose, PosePlanner, mat_to_quat_wxyz, quat_wxyz_to_mat
from evalkit.envs.rlbench_scene import (ACTION_ORIGIN, ARM_JOINTS, BUTTON_PRESSED, FINGER_JOINTS, LAYOUTS,
                                        SPAWN_CENTRE, SPAWN_HALF, TABLE_Z, WORKSPACE_HIGH, WORKSPACE_LOW,
                                        build_model)
from evalkit.errors import EvalkitError
from evalkit.render import RenderSettings

if TYPE_CHECKING:
    from evalkit.envs.rlbench import RLBenchSuite

log = logging.getLogger(__name__)

SUBSTEPS_PER_WAYPOINT = 10
"""Physics steps (0.002 s) per path waypoint: about 0.5 m/s of the tool, 1.5 rad/s of a joint."""
SETTLE_STEPS = 100
"""Physics steps after the last waypoint (0.2 s), for the arm to reach it."""
GRIPPER_STEPS = 150
"""Physics steps while the fingers open or close (0.3 s)."""
RELEASE_STEPS = 250
"""Physics steps after opening (0.5 s), for a released object to fall (RLBench: 10 steps of 0.05 s)."""
START_SETTLE_STEPS = 100
"""Physics steps after a reset's placement, for the objects to rest on the table."""
FINGER_OPEN = 0.04
"""Each finger's open position (m)."""
HOME_TOOL = (0.3, 0.0, TABLE_Z + 0.4)
"""Where the tool starts, pointing down (RLBench's Panda starts above the table centre, gripper open)."""
DOWN = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
"""The tool pointing down, fingers opening along world y (tool x = world x)."""


def yaw_matrix(yaw: float) -> np.ndarray:
    """Rotation about world z."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def quat_xyzw(rot: np.ndarray) -> np.ndarray:
    """RLBench's ``(x, y, z, w)`` quaternion of a rotation matrix (w >= 0)."""
    q = mat_to_quat_wxyz(rot)
    return np.array([q[1], q[2], q[3], q[0]])


class RLBenchTaskEnv(MujocoTaskEnv):
    """One RLBench task rebuilt on MuJoCo, deterministic for a reset seed: the model of ``task`` (one
    of :attr:`RLBenchSuite.tasks`) built from its layout, with the arm's pose planner and the task
    frame drawn per episode (``render``: settings, or ``None`` for an env that cannot render)."""

    def __init__(self, suite: "RLBenchSuite", task: str, render: RenderSettings | None = None):
        self._mj = self._setup_mujoco(suite, task, render, lambda: build_model(task))
        m = self.model
        self.layout = LAYOUTS[task]
        self._arm_qadr = np.array([m.jnt_qposadr[m.joint(j).id] for j in ARM_JOINTS])
        self._finger_qadr = np.array([m.jnt_qposadr[m.joint(j).id] for j in FINGER_JOINTS])
        self.planner = PosePlanner(m, "tcp", self._arm_qadr)
        self._static = {o.name: o for o in self.layout.objects if not o.free}
        self._free = {o.name: o for o in self.layout.objects if o.free}
        self._body0 = {n: (m.body(n).pos.copy(), m.body(n).quat.copy()) for n in self._static}
        self._detector_geom = m.geom("success").id if self.layout.detector else -1
        self._grasp_geom = m.geom("grasp_detector").id
        self._welds = {g: m.equality(f"grasp_{g}").id for g in self.layout.graspable}
        self._home_q = self._home_arm()
        dofs = m.jnt_dofadr[[m.joint(j).id for j in ARM_JOINTS]]
        self._lead = m.dof_damping[dofs] / m.actuator_gainprm[:7, 0]
        """Seconds each arm servo target leads its waypoint by (joint damping / position gain)."""
        self.task_pose = (0.0, 0.0, 0.0)
        """This episode's task frame: world x, y and yaw (set by ``reset``; read by the expert)."""
        self._button_q0 = 0.0

    @property
    def dt(self) -> float:
        """Nominal seconds per step: one planned motion (its physics time varies with the path length)."""
        return 1.0

    # --- reset ---------------------------------------------------------------------------
    def _home_arm(self) -> np.ndarray:
        qpos = self.model.qpos0.copy()
        seed = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 0.4, 0.0])
        q = self.planner.solve(qpos, seed, Pose(np.array(HOME_TOOL), DOWN))
        if q is None:
            raise EvalkitError("rlbench: no arm posture reaches the start pose")
        return q

    def task_to_world(self, offset: tuple[float, float], z: float = 0.0) -> np.ndarray:
        """A point of the task frame (x, y offsets; z above the table) in world coordinates."""
        x, y, yaw = self.task_pose
        c, s = math.cos(yaw), math.sin(yaw)
        return np.array([x + c * offset[0] - s * offset[1], y + s * offset[0] + c * offset[1], TABLE_Z + z])

    def _place(self, rng: np.random.Generator) -> dict[str, tuple[float, float]]:
        """Draw the task frame (RLBench's ``SpawnBoundary.sample``) and RLBench's per-episode swaps."""
        x = SPAWN_CENTRE[0] + rng.uniform(-SPAWN_HALF[0], SPAWN_HALF[0])
        y = SPAWN_CENTRE[1] + rng.uniform(-SPAWN_HALF[1], SPAWN_HALF[1])
        yaw = rng.uniform(-self.layout.rotation, self.layout.rotation)
        self.task_pose = (float(x), float(y), float(yaw))
        offsets = {o.name: o.offset for o in self.layout.objects}
        if self.layout.swap:  # PutRubbishInBin.init_episode: swap with a tomato or not
            obj, first, second = self.layout.swap
            partner = {0: first, 2: second}.get(int(rng.integers(3)))
            if partner is not None:
                offsets[obj], offsets[partner] = offsets[partner], offsets[obj]
        return offsets

    def _reset(self, seed: int) -> None:
        """Place the task frame and objects from ``seed``, the arm at its start pose, the gripper open."""
        mj, m, d = self._mj, self.model, self.data
        offsets = self._place(np.random.default_rng(int(seed)))
        yaw = self.task_pose[2]
        quat = np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])
        for name in self._static:
            m.body(name).pos[:] = self.task_to_world(offsets[name])
            m.body(name).quat[:] = quat
        mj.mj_resetData(m, d)
        for name, obj in self._free.items():
            adr = m.jnt_qposadr[m.joint(f"{name}_free").id]
            d.qpos[adr:adr + 3] = self.task_to_world(offsets[name])
            d.qpos[adr + 3:adr + 7] = [math.cos((yaw + obj.yaw) / 2), 0.0, 0.0, math.sin((yaw + obj.yaw) / 2)]
        d.qpos[self._arm_qadr] = self._home_q
        d.qpos[self._finger_qadr] = FINGER_OPEN
        d.ctrl[:7] = self._home_q
        d.ctrl[7:9] = FINGER_OPEN
        d.eq_active[:] = 0
        mj.mj_forward(m, d)
        mj.mj_step(m, d, nstep=START_SETTLE_STEPS)
        forward_keeping_warmstart(m, d)
        if self.layout.success == "joint":
            self._button_q0 = float(d.qpos[m.jnt_qposadr[m.joint("target_button_joint").id]])

    # --- step ----------------------------------------------------------------------------
    def target_pose(self, action: np.ndarray) -> Pose | None:
        """The tool pose an action asks for; ``None`` for a quaternion of (near) zero length."""
        q = np.asarray(action[3:7], dtype=np.float64)
        norm = float(np.linalg.norm(q))
        if norm < 1e-6:
            return None
        x, y, z, w = q / norm
        return Pose(np.asarray(action[:3], dtype=np.float64) + ACTION_ORIGIN, quat_wxyz_to_mat(np.array([w, x, y, z])))

    def _invalid(self, why: str) -> StepResult:
        log.debug("rlbench %s: invalid action (%s)", self.task, why)
        return StepResult(reward=0.0, success=False, info={"invalid_action": 1.0, "waypoints": 0.0}, done=True)

    def _step(self, a: np.ndarray) -> StepResult:
        """Move the tool along a planned path to the action's pose, then open or close the gripper."""
        target = self.target_pose(a)
        if target is None:
            return self._invalid("zero quaternion")
        if np.any(target.pos <= WORKSPACE_LOW) or np.any(target.pos >= WORKSPACE_HIGH):
            return self._invalid("target outside the workspace")
        try:
            path = self.planner.plan(self.data.qpos.copy(), target)
        except PlanningError as exc:
            return self._invalid(str(exc))
        self._follow(path)
        self._actuate_gripper(bool(a[7] > 0.5))  # MoveArmThenGripper: the gripper acts after the arm
        forward_keeping_warmstart(self.model, self.data)
        success = self.is_success()  # what RLBench's TaskEnvironment.step reports, after both
        return StepResult(reward=float(success), success=success, done=success,
                          info={"invalid_action": 0.0, "waypoints": float(len(path))})

    def _physics(self, n: int) -> None:
        self._mj.mj_step(self.model, self.data, nstep=n)

    def _follow(self, path: list[np.ndarray]) -> None:
        """Track the joint path, stopping as soon as the task succeeds on the way (as RLBench does).

        Each servo target leads the waypoint by ``damping / kp x`` the path's joint velocity, which cancels
        the lag the joints' viscous damping would otherwise cause (the tool keeps to the planned line).
        """
        seconds = SUBSTEPS_PER_WAYPOINT * float(self.model.opt.timestep)
        previous = self.data.qpos[self._arm_qadr].copy()
        for q in path:
            self.data.ctrl[:7] = q + self._lead * (q - previous) / seconds
            previous = q
            self._physics(SUBSTEPS_PER_WAYPOINT)
            if self.is_success():
                self.data.ctrl[:7] = q  # hold where the success happened
                return
        self.data.ctrl[:7] = path[-1]
        self._physics(SETTLE_STEPS)

    def gripper_open(self) -> bool:
        """The gripper's commanded state (RLBench's discrete open/closed)."""
        return bool(self.data.ctrl[7] > 0.5 * FINGER_OPEN)

    def _actuate_gripper(self, open_: bool) -> None:
        """RLBench's ``Discrete`` gripper: close then attach, or release then open and let fall."""
        if open_ == self.gripper_open():
            return
        if open_:
            self.release()
            self.data.ctrl[7:9] = FINGER_OPEN
            self._physics(GRIPPER_STEPS + RELEASE_STEPS)
        else:
            self.data.ctrl[7:9] = 0.0
            self._physics(GRIPPER_STEPS)
            self._mj.mj_forward(self.model, self.data)
            for name in self.layout.graspable:
                if self.in_grasp_detector(name):
                    self.attach(name)

    # --- grasping ------------------------------------------------------------------------
    def _geoms(self, body: str) -> range:
        b = self.model.body(body).id
        start = int(self.model.body_geomadr[b])
        return range(start, start + int(self.model.body_geomnum[b]))

    def _overlaps(self, volume_geom: int, body: str) -> bool:
        """Whether any geom of ``body`` overlaps the detector geom (RLBench's ``ProximitySensor.is_detected``)."""
        for g in self._geoms(body):
            if self._mj.mj_geomDistance(self.model, self.data, volume_geom, g, 0.01, None) <= 0.0:
                return True
        return False

    def in_grasp_detector(self, body: str) -> bool:
        """Whether ``body`` overlaps the grasp detector between the fingers."""
        return self._overlaps(self._grasp_geom, body)

    def grasped(self) -> list[str]:
        """The objects attached to the hand now (RLBench's ``get_grasped_objects``)."""
        return [name for name, eq in self._welds.items() if self.data.eq_active[eq]]

    def attach(self, body: str) -> None:
        """Weld ``body`` to the hand where it is now; its pose in the hand goes into ``userdata``."""
        m, d = self.model, self.data
        hand = m.body("panda0_link7").id
        obj = m.body(body).id
        rot1 = d.xmat[hand].reshape(3, 3)
        relpos = rot1.T @ (d.xpos[obj] - d.xpos[hand])
        neg, relquat = np.empty(4), np.empty(4)
        self._mj.mju_negQuat(neg, d.xquat[hand])
        self._mj.mju_mulQuat(relquat, neg, d.xquat[obj])
        d.userdata[:3], d.userdata[3:7] = relpos, relquat
        self._apply_weld(body)
        d.eq_active[self._welds[body]] = 1

    def _apply_weld(self, body: str) -> None:
        eq = self._welds[body]
        self.model.eq_data[eq, 0:3] = 0.0
        self.model.eq_data[eq, 3:10] = self.data.userdata[:7]
        self.model.eq_data[eq, 10] = 1.0

    def release(self) -> None:
        """Detach whatever is grasped."""
        for eq in self._welds.values():
            self.data.eq_active[eq] = 0

    # --- success -------------------------------------------------------------------------
    def button_travel(self) -> float:
        """How far the button plate has moved from where the episode started (m)."""
        adr = self.model.jnt_qposadr[self.model.joint("target_button_joint").id]
        return abs(float(self.data.qpos[adr]) - self._button_q0)

    def detected(self) -> bool:
        """Whether the task's success detector sees its object."""
        return self._overlaps(self._detector_geom, self.layout.detected)

    def is_success(self) -> bool:
        """RLBench's success conditions of variation 0 (see :mod:`evalkit.envs.rlbench`)."""
        rule = self.layout.success
        if rule == "joint":
            return self.button_travel() > BUTTON_PRESSED
        self._mj.mj_kinematics(self.model, self.data)
        if rule == "not_detected":
            return not self.detected()
        if rule == "detected_released":
            return self.detected() and not self.grasped()
        return self.detected()

    # --- observations and state ----------------------------------------------------------
    def tool_pose(self) -> Pose:
        """The tool's pose now."""
        return Pose(self.data.site("tcp").xpos.copy(), self.data.site("tcp").xmat.reshape(3, 3).copy())

    def body_pose(self, body: str) -> tuple[np.ndarray, float]:
        """A body's world position and yaw now."""
        b = self.data.body(body)
        rot = b.xmat.reshape(3, 3)
        return b.xpos.copy(), float(math.atan2(rot[1, 0], rot[0, 0]))

    def proprio(self) -> np.ndarray:
        """The 7 arm joint positions and the gripper's open amount (0 closed, 1 open), ``float32 [8]``."""
        open_amount = float(np.mean(self.data.qpos[self._finger_qadr])) / FINGER_OPEN
        return np.concatenate([self.data.qpos[self._arm_qadr], [open_amount]]).astype(np.float32)

    def observation(self) -> np.ndarray:
        """``qpos ++ qvel`` of the whole model, then the task frame (x, y, yaw), which moves the static bodies."""
        return np.concatenate([self.data.qpos, self.data.qvel, np.asarray(self.task_pose)]).astype(np.float64)

    def set_state(self, state: np.ndarray) -> None:
        """Restore a state (after ``reset`` with its seed), the grasp weld's relative pose included."""
        write_state(self.model, self.data, state, f"{self._suite.name} {self.task}")
        for body in self.grasped():
            self._apply_weld(body)
        forward_keeping_warmstart(self.model, self.data)
