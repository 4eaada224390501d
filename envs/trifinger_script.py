"""The scripted fingertip controller of the TriFinger tasks: the expert that records the demos, and
what makes each move_cube episode's goal.

It lives beside the env, not among the other suites' experts, because the env needs it: a
move_cube goal is where this script carries the cube from the episode's start (CortexBench's
goals are the final cube positions of its demos). CortexBench's demos are downloads; these are
made here.

Both experts choose fingertip targets from the cube's pose, pass them through the
fingertip inverse kinematics (``robot_properties_fingers.Kinematics.inverse_kinematics``,
warm-started at the current joints) so that an unreachable target becomes the nearest
reachable one (its forward kinematics), and command the difference to the env's fingertip
plan, capped at the task's action bound, in cm, like the demonstrations' ``delta_ftpos``.

- ``reach_cube``: finger 0 goes to a point 1.2 cm above the centre of the cube's top face,
  staying above the top face until it is over the cube.
- ``move_cube``: each finger takes the side face of the cube that looks most towards its
  own start position (distinct faces); steps 0-1 go 3 cm outside the face, 2 cm above the
  table (below the cube's centre, so the grip does not lift the cube), step 2 closes in (the
  target lies 3 mm inside the face), and the remaining steps carry the cube to the target
  with the three fingertips around it: each step the contact points are recomputed from the
  measured cube pose and shifted by the remaining distance over the remaining steps but one.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from evalkit.errors import UnknownNameError

if TYPE_CHECKING:
    from evalkit.envs.trifinger import TriFingerTaskEnv

TIP_RADIUS = 0.008
"""Offset of a fingertip's reference point from a surface it touches (m)."""
REACH_HEIGHT = 0.012
"""reach_cube: target height of the fingertip point above the cube's top face (m): the tip touches the face."""
CLEARANCE = 0.012
"""reach_cube: height kept above the top face while not yet over the cube (m)."""
STANDOFF = 0.03
"""move_cube: distance outside the contact face for the approach (m)."""
SQUEEZE = 0.003
"""move_cube: how far inside the face the contact target lies (m)."""
CONTACT_HEIGHT = 0.02
"""move_cube: fingertip height on the side faces (m), below the cube's centre so the grip does not lift it."""
APPROACH_STEPS = 2
"""move_cube: steps spent reaching the stand-off points."""
PRESS_STEP = 2
"""move_cube: the step that presses the fingertips onto the faces."""
CARRY_GAIN = 1.0
"""move_cube: each carry step aims the remaining distance over the remaining steps but one, times this."""
ACTION_MARGIN = 0.98
"""Commanded deltas stay below this fraction of the action bound."""


def _yaw(quat: np.ndarray) -> float:
    x, y, z, w = quat
    return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def _cap(v: np.ndarray, limit: float) -> np.ndarray:
    """Scale each 3-D block of ``v`` so its norm is at most ``limit``."""
    blocks = v.reshape(-1, 3)
    n = np.linalg.norm(blocks, axis=1, keepdims=True)
    return (blocks * np.minimum(1.0, limit / np.maximum(n, 1e-12))).reshape(-1)


class TriFingerScriptedExpert:
    """The scripted fingertip expert of one TriFinger task.

    Args:
        task: ``reach_cube`` or ``move_cube``.
    """

    name: str = "trifinger-scripted-ik-v1"

    def __init__(self, task: str):
        if task not in ("reach_cube", "move_cube"):
            raise UnknownNameError("trifinger expert task", task, ("reach_cube", "move_cube"))
        self.task = task
        self._faces: list[int] | None = None

    def reset(self, env: "TriFingerTaskEnv") -> None:
        """Forget the face assignment of the previous episode."""
        self._faces = None

    # --- targets -----------------------------------------------------------------------------
    def _reachable(self, env: "TriFingerTaskEnv", targets: np.ndarray) -> np.ndarray:
        """The fingertip positions nearest to ``targets`` that the fingers can reach (IK, then FK)."""
        q = env.inverse_kinematics(targets, env.joint_positions())
        return env.fingertips(q)

    def _reach_targets(self, env: "TriFingerTaskEnv") -> np.ndarray:
        from evalkit.envs.trifinger import CUBE_HALF_WIDTH

        plan = env.plan
        cube = env.cube_start
        goal = cube + np.array([0.0, 0.0, CUBE_HALF_WIDTH + REACH_HEIGHT])
        limit = ACTION_MARGIN * env.spec.action_high / 100.0
        step = plan[:3] + _cap(goal - plan[:3], limit)
        if np.linalg.norm(step[:2] - cube[:2]) > CUBE_HALF_WIDTH * np.sqrt(2) + TIP_RADIUS:
            step[2] = max(step[2], 2 * CUBE_HALF_WIDTH + CLEARANCE)
        targets = plan.copy()
        targets[:3] = step
        return targets

    def _face_normals(self, quat: np.ndarray) -> np.ndarray:
        yaw = _yaw(quat)
        angles = yaw + np.arange(4) * np.pi / 2
        return np.stack([np.cos(angles), np.sin(angles), np.zeros(4)], axis=1)

    def _assign_faces(self, env: "TriFingerTaskEnv", normals: np.ndarray, cube: np.ndarray) -> list[int]:
        tips = env.tip_start.reshape(3, 3)
        prefs = []
        for f in range(3):
            u = tips[f, :2] - cube[:2]
            u = u / max(np.linalg.norm(u), 1e-9)
            prefs.append(normals[:, :2] @ u)
        faces: list[int] = [-1, -1, -1]
        # Most decided finger first; each takes its best face not yet taken.
        for f in sorted(range(3), key=lambda i: -float(np.max(prefs[i]))):
            for k in np.argsort(-prefs[f]):
                if int(k) not in faces:
                    faces[f] = int(k)
                    break
        return faces

    def _move_targets(self, env: "TriFingerTaskEnv") -> np.ndarray:
        from evalkit.envs.trifinger import CUBE_HALF_WIDTH

        cube, quat = env.cube_pose()
        normals = self._face_normals(quat)
        if self._faces is None:
            self._faces = self._assign_faces(env, normals, cube)
        t = env.t
        if t < APPROACH_STEPS:
            offset = CUBE_HALF_WIDTH + TIP_RADIUS + STANDOFF
            shift = np.zeros(3)
        else:
            offset = CUBE_HALF_WIDTH + TIP_RADIUS - SQUEEZE
            steps_left = env.spec.horizon - t
            if t == PRESS_STEP:
                shift = np.zeros(3)
            else:
                remaining = env.target - cube
                remaining[2] = 0.0
                shift = CARRY_GAIN * remaining / max(steps_left - 1, 1)
        centre = np.array([cube[0], cube[1], CONTACT_HEIGHT])
        targets = np.concatenate([centre + normals[k] * offset + shift for k in self._faces])
        return targets

    # --- policy ------------------------------------------------------------------------------
    def act(self, env: "TriFingerTaskEnv") -> np.ndarray:
        """The fingertip-delta action (cm) for ``env``'s current state."""
        targets = self._reach_targets(env) if self.task == "reach_cube" else self._move_targets(env)
        reachable = self._reachable(env, targets)
        if self.task == "reach_cube":
            reachable[3:] = env.plan[3:]
        limit = ACTION_MARGIN * env.spec.action_high / 100.0
        delta = _cap(reachable - env.plan, limit)
        return (100.0 * delta[: env.spec.action_dim]).astype(np.float32)
