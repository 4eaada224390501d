"""The end-effector pose controller of the RLBench rebuild: inverse kinematics and a planned path.

RLBench's ``EndEffectorPoseViaPlanning`` (``rlbench/action_modes/arm_action_modes.py``) takes a target
tip pose, rejects a target outside the workspace, asks PyRep for a path (a straight line by IK first,
a sampled joint-space path if that fails) and follows it to the end, stopping early when the task
succeeds; when no path is found it raises ``InvalidActionError``. :class:`PosePlanner` does the same on
MuJoCo: a straight line in Cartesian space (positions interpolated linearly, orientations by slerp) solved
by damped least-squares IK waypoint by waypoint, else a joint-space line to one IK solution of the
target; a path is kept only when every waypoint's IK converged within the joint limits and no arm
link touches the table or the floor there. No path: :class:`PlanningError`, which the env turns into
the step's failure.

mink (the maintained IK library the issue names) needs MuJoCo 3.10 or later in its only release on the
package registry, and evalkit runs MuJoCo 3.3.0, so the solver here is MuJoCo's own Jacobian
(``mj_jacSite``) in a small damped least-squares loop.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

IK_POS_TOL = 2e-3
"""A waypoint's IK has converged when the tool is within 2 mm ..."""
IK_ROT_TOL = 1.5e-2
"""... and 0.015 rad of it."""
IK_ITERATIONS = 60
"""Damped least-squares iterations per waypoint at most."""
IK_DAMPING = 1e-3
"""The damping (lambda^2) of the least-squares step."""
STEP_POS = 0.01
"""Waypoints of a straight line are at most 1 cm ..."""
STEP_ROT = 0.05
"""... and 0.05 rad apart."""
STEP_JOINT = 0.03
"""Waypoints of a joint-space line are at most 0.03 rad apart in every joint."""
STATIC_GEOMS = ("table", "floor")
"""Geoms the arm may not pass through (RLBench's default plans without collision checking against task
objects, ``collision_checking=False``, so the arm may push them)."""


class PlanningError(Exception):
    """No path reaches the target (RLBench's ``InvalidActionError``)."""


def quat_wxyz_to_mat(q: np.ndarray) -> np.ndarray:
    """A 3x3 rotation matrix from a unit quaternion ``(w, x, y, z)``."""
    import mujoco

    m = np.empty(9)
    mujoco.mju_quat2Mat(m, np.asarray(q, dtype=np.float64) / np.linalg.norm(q))
    return m.reshape(3, 3)


def mat_to_quat_wxyz(mat: np.ndarray) -> np.ndarray:
    """A unit quaternion ``(w, x, y, z)`` from a 3x3 rotation matrix (w >= 0)."""
    import mujoco

    q = np.empty(4)
    mujoco.mju_mat2Quat(q, np.asarray(mat, dtype=np.float64).reshape(9))
    return q if q[0] >= 0 else -q


def rotation_error(current: np.ndarray, target: np.ndarray) -> np.ndarray:
    """The rotation vector (world frame) that turns ``current`` into ``target`` (3x3 matrices)."""
    import mujoco

    err = np.empty(3)
    qc, qt = mat_to_quat_wxyz(current), mat_to_quat_wxyz(target)
    dq = np.empty(4)
    neg = np.empty(4)
    mujoco.mju_negQuat(neg, qc)
    mujoco.mju_mulQuat(dq, qt, neg)
    mujoco.mju_quat2Vel(err, dq, 1.0)
    return err


def slerp(q0: np.ndarray, q1: np.ndarray, t: float) -> np.ndarray:
    """Spherical interpolation between unit quaternions ``(w, x, y, z)``."""
    d = float(np.dot(q0, q1))
    if d < 0:
        q1, d = -q1, -d
    if d > 0.9995:
        q = q0 + t * (q1 - q0)
        return q / np.linalg.norm(q)
    theta = np.arccos(d)
    return (np.sin((1 - t) * theta) * q0 + np.sin(t * theta) * q1) / np.sin(theta)


@dataclass(frozen=True)
class Pose:
    """A tool pose in the world: position ``[3]`` and rotation ``[3, 3]``."""

    pos: np.ndarray
    rot: np.ndarray


class PosePlanner:
    """IK and path planning for the 7 arm joints on a scratch copy of the model's data.

    Args:
        model: The env's ``MjModel`` (read only).
        site: The tool site whose pose is controlled.
        arm_qadr: qpos addresses of the 7 arm joints (their dof addresses are the same here).
    """

    def __init__(self, model: Any, site: str, arm_qadr: np.ndarray):
        import mujoco

        self._mj = mujoco
        self.model = model
        self.scratch = mujoco.MjData(model)
        self.site_id = model.site(site).id
        self.arm = np.asarray(arm_qadr, dtype=int)
        jids = [int(np.flatnonzero(model.jnt_qposadr == a)[0]) for a in self.arm]
        self.low = model.jnt_range[jids, 0].copy()
        self.high = model.jnt_range[jids, 1].copy()
        self.home = 0.5 * (self.low + self.high)
        robot_bodies = {model.jnt_bodyid[j] for j in jids}
        self._static = {model.geom(n).id for n in STATIC_GEOMS}
        self._arm_geoms = {g for g in range(model.ngeom) if model.geom_bodyid[g] in robot_bodies
                           or self._is_descendant(model.geom_bodyid[g], robot_bodies)}

    def _is_descendant(self, body: int, ancestors: set) -> bool:
        while body > 0:
            if body in ancestors:
                return True
            body = int(self.model.body_parentid[body])
        return False

    # --- kinematics ------------------------------------------------------------------------
    def _set(self, qpos: np.ndarray, arm_q: np.ndarray) -> None:
        self.scratch.qpos[:] = qpos
        self.scratch.qpos[self.arm] = arm_q
        self._mj.mj_kinematics(self.model, self.scratch)
        self._mj.mj_comPos(self.model, self.scratch)

    def tool_pose(self, qpos: np.ndarray, arm_q: np.ndarray | None = None) -> Pose:
        """The tool pose at ``qpos`` (with the arm at ``arm_q`` if given)."""
        self._set(qpos, qpos[self.arm] if arm_q is None else arm_q)
        return Pose(self.scratch.site_xpos[self.site_id].copy(),
                    self.scratch.site_xmat[self.site_id].reshape(3, 3).copy())

    def solve(self, qpos: np.ndarray, seed: np.ndarray, target: Pose) -> np.ndarray | None:
        """Arm joints that put the tool at ``target``, starting from ``seed``; ``None`` if IK fails."""
        mj, m, d = self._mj, self.model, self.scratch
        q = np.clip(np.asarray(seed, dtype=np.float64).copy(), self.low, self.high)
        jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        for _ in range(IK_ITERATIONS):
            self._set(qpos, q)
            pos_err = target.pos - d.site_xpos[self.site_id]
            rot_err = rotation_error(d.site_xmat[self.site_id].reshape(3, 3), target.rot)
            if np.linalg.norm(pos_err) < IK_POS_TOL and np.linalg.norm(rot_err) < IK_ROT_TOL:
                return q
            mj.mj_jacSite(m, d, jacp, jacr, self.site_id)
            jac = np.vstack([jacp[:, self.arm], jacr[:, self.arm]])
            err = np.concatenate([pos_err, rot_err])
            dq = jac.T @ np.linalg.solve(jac @ jac.T + IK_DAMPING * np.eye(6), err)
            norm = np.linalg.norm(dq)
            if norm > 0.2:
                dq *= 0.2 / norm
            q = np.clip(q + dq, self.low, self.high)
        return None

    def collides(self, qpos: np.ndarray, arm_q: np.ndarray) -> bool:
        """Whether an arm geom touches the table or the floor with the arm at ``arm_q``."""
        self._set(qpos, arm_q)
        self._mj.mj_collision(self.model, self.scratch)
        for c in self.scratch.contact[: self.scratch.ncon]:
            pair = {int(c.geom1), int(c.geom2)}
            if pair & self._static and pair & self._arm_geoms and c.dist < 0:
                return True
        return False

    # --- paths ---------------------------------------------------------------------------------
    def linear_path(self, qpos: np.ndarray, target: Pose) -> list[np.ndarray] | None:
        """Joint waypoints of a straight tool line from the current pose to ``target``; ``None`` if none."""
        start = self.tool_pose(qpos)
        q0, q1 = mat_to_quat_wxyz(start.rot), mat_to_quat_wxyz(target.rot)
        angle = np.linalg.norm(rotation_error(start.rot, target.rot))
        n = max(1, int(np.ceil(max(np.linalg.norm(target.pos - start.pos) / STEP_POS, angle / STEP_ROT))))
        q = qpos[self.arm].copy()
        path = []
        for i in range(1, n + 1):
            t = i / n
            way = Pose(start.pos + t * (target.pos - start.pos), quat_wxyz_to_mat(slerp(q0, q1, t)))
            q = self.solve(qpos, q, way)
            if q is None or self.collides(qpos, q):
                return None
            if path and np.max(np.abs(q - path[-1])) > 0.3:  # IK jumped to another branch: not a line
                return None
            path.append(q)
        return self._densify([qpos[self.arm]] + path)

    def joint_path(self, qpos: np.ndarray, target: Pose) -> list[np.ndarray] | None:
        """Joint waypoints of a joint-space line to an IK solution of ``target``; ``None`` if none."""
        rng = np.random.default_rng(0)  # fixed: the same state gives the same path
        seeds = [qpos[self.arm], self.home] + [rng.uniform(self.low, self.high) for _ in range(4)]
        for seed in seeds:
            goal = self.solve(qpos, seed, target)
            if goal is None:
                continue
            path = self._densify([qpos[self.arm], goal])
            if not any(self.collides(qpos, q) for q in path[:: max(1, len(path) // 20)] + [path[-1]]):
                return path
        return None

    def plan(self, qpos: np.ndarray, target: Pose) -> list[np.ndarray]:
        """A path to ``target``: the straight line, else a joint-space line.

        Raises:
            PlanningError: neither reaches the target.
        """
        path = self.linear_path(qpos, target)
        if path is None:
            path = self.joint_path(qpos, target)
        if path is None:
            raise PlanningError("a path could not be found (the target is out of reach or in collision)")
        return path

    @staticmethod
    def _densify(points: list[np.ndarray]) -> list[np.ndarray]:
        """The same polyline with no joint moving more than :data:`STEP_JOINT` between waypoints."""
        out = []
        for a, b in zip(points[:-1], points[1:]):
            n = max(1, int(np.ceil(np.max(np.abs(b - a)) / STEP_JOINT)))
            out.extend(a + (b - a) * (i / n) for i in range(1, n + 1))
        return out
