"""The TriFinger simulator-facing env: constants, per-task facts and :class:`TriFingerTaskEnv`.

:class:`TriFingerTaskEnv` runs one task on its own trifinger_simulation (pybullet) client:
the impedance controller that tracks the fingertip plan, the episode start, the state vector
and the cameras. The two task envs, their scores and the suite are in
:mod:`evalkit.envs.trifinger`, whose docstring describes the simulation, control and state.
"""

from __future__ import annotations

import abc
import contextlib
import io
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from evalkit.envs.base import StepResult, TaskEnv
from evalkit.errors import EvalkitError
from evalkit.render import RenderSettings

if TYPE_CHECKING:
    from evalkit.envs.trifinger import TriFingerSuite

SIM_DT = 0.004
"""Simulation step (s), as CortexBench."""
STEP_SIZE = 100
"""Simulation steps per policy step (0.4 s)."""
TRAJ_SCALE = 100.0
"""Actions and proprioception are in cm (CortexBench's ``traj_scale``)."""
CUBE_HALF_WIDTH = 0.065 / 2
"""Half the cube's width (m), ``trifinger_simulation.tasks.move_cube._CUBE_WIDTH / 2``."""
Q_INIT = np.array([-0.08, 1.15, -1.5] * 3)
"""Start joint positions (CortexBench's ``q_nominal``)."""
CLEAR_HEIGHT = 50.0
"""Where a reset puts the cube (m above the stage) for one collision pass, out of every contact."""
START_RADIUS = 0.09
"""Cube start xy is uniform in a disc of this radius (m)."""
GOAL_RADIUS = 0.12
"""move_cube target xy is uniform in a disc of this radius (m)."""
MIN_GOAL_DISTANCE = 0.02
"""move_cube targets closer than this to the start are redrawn (m)."""
KP, KV, MAX_X_ERR = 300.0, 5.0, 0.01
"""Impedance controller gains (per axis) and the per-finger position-error clip (m)."""
FINGER_TYPE = "trifingeredu"
"""trifinger_simulation finger model (kinematics of CortexBench's ``trifinger_meta``)."""


@dataclass(frozen=True)
class TaskFacts:
    """What differs between the two tasks."""

    horizon: int
    fingers: int
    max_action: float
    fixed_cube: bool
    goal_image: bool


TASKS: dict[str, TaskFacts] = {
    "reach_cube": TaskFacts(horizon=5, fingers=1, max_action=5.0, fixed_cube=True, goal_image=False),
    "move_cube": TaskFacts(horizon=10, fingers=3, max_action=8.0, fixed_cube=False, goal_image=True),
}

CAMERAS = {"image_60": 0, "image_180": 1, "image_300": 2}
"""evalkit camera name -> index in ``TriFingerCameras`` (camera60, camera180, camera300)."""

STATE_SIZE = 9 + 9 + 3 + 4 + 3 + 3 + 9 + 1


def _import_sim() -> Any:
    """Import trifinger_simulation (its old-gym dependency prints a notice on import)."""
    with contextlib.redirect_stderr(io.StringIO()), contextlib.redirect_stdout(io.StringIO()):
        import trifinger_simulation  # noqa: F401
        import trifinger_simulation.camera  # noqa: F401
        import trifinger_simulation.sim_finger  # noqa: F401
        import trifinger_simulation.trifingerpro_limits  # noqa: F401
    return trifinger_simulation


class TriFingerTaskEnv(TaskEnv):
    """One TriFinger task on its own pybullet client, deterministic for a reset seed.

    Args:
        suite: The suite that made it.
        task: ``reach_cube`` or ``move_cube``.
        render: Render settings, or ``None`` for an env that cannot render.
    """

    def __init__(self, suite: "TriFingerSuite", task: str, render: RenderSettings | None = None):
        suite.check_task(task)
        suite.check_available()
        tfs = _import_sim()
        import pybullet

        self._pb = pybullet
        self._suite = suite
        self.task = task
        self.facts = TASKS[task]
        self.spec = suite.task_spec(task)
        self._render_settings = render
        self._finger = tfs.sim_finger.SimFinger(FINGER_TYPE, time_step=SIM_DT, enable_visualization=False)
        self._client = self._finger._pybullet_client_id
        self._kin = self._finger.kinematics
        self._joints = list(self._finger.pybullet_joint_indices)
        self._torque_limit = np.asarray(tfs.trifingerpro_limits.robot_torque.high, dtype=np.float64)
        cube_urdf = tfs.get_data_dir() / "cube_v2" / "cube_v2.urdf"
        # Sorted broadphase pairs: contacts are solved in the same order whatever ran before.
        pybullet.setPhysicsEngineParameter(deterministicOverlappingPairs=1, physicsClientId=self._client)
        self._cube = pybullet.loadURDF(str(cube_urdf), basePosition=[0, 0, CUBE_HALF_WIDTH],
                                       baseOrientation=[0, 0, 0, 1], useFixedBase=self.facts.fixed_cube,
                                       physicsClientId=self._client)
        self._cameras = None
        if render is not None:
            self._cameras = tfs.camera.TriFingerCameras(pybullet_client_id=self._client,
                                                        image_size=(render.width, render.height))
        self._finger.reset_finger_positions_and_velocities(Q_INIT)
        # A snapshot with nothing in contact: every reset restores it first, so contact
        # caches never carry over from an earlier episode.
        self._blank = pybullet.saveState(physicsClientId=self._client)
        self._plan = np.zeros(9)
        self._t = 0
        self._seed: int | None = None
        self.cube_start = np.zeros(3)
        self.cube_start_quat = np.array([0.0, 0.0, 0.0, 1.0])
        self.tip_start = np.zeros(9)
        self.target = np.zeros(3)
        self.goal = np.zeros(3)
        self._goal_state: np.ndarray | None = None

    # --- kinematics and control ------------------------------------------------------------
    def fingertips(self, q: np.ndarray | None = None) -> np.ndarray:
        """Fingertip positions (m, world frame) ``[9]`` for joint positions ``q`` (default: now)."""
        q = self.joint_positions() if q is None else q
        return np.concatenate(self._kin.forward_kinematics(np.asarray(q, dtype=np.float64)))

    def joint_positions(self) -> np.ndarray:
        """The 9 joint positions now."""
        return np.array([s[0] for s in self._pb.getJointStates(self._finger.finger_id, self._joints,
                                                                 physicsClientId=self._client)])

    def _joint_state(self) -> tuple[np.ndarray, np.ndarray]:
        states = self._pb.getJointStates(self._finger.finger_id, self._joints, physicsClientId=self._client)
        return np.array([s[0] for s in states]), np.array([s[1] for s in states])

    def inverse_kinematics(self, targets: np.ndarray, q_guess: np.ndarray | None = None) -> np.ndarray:
        """Joint positions placing the fingertips at ``targets`` ``[9]`` (m), as close as reachable."""
        q_guess = self.joint_positions() if q_guess is None else np.asarray(q_guess, dtype=np.float64)
        q, _err = self._kin.inverse_kinematics(list(np.asarray(targets).reshape(3, 3)), q_guess,
                                               tolerance=1e-4, max_iterations=200)
        return np.asarray(q, dtype=np.float64)

    def _torque(self, x_des: np.ndarray, dx_des: np.ndarray, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """Impedance control toward fingertip positions ``x_des`` and velocities ``dx_des``."""
        import pinocchio

        model, data = self._kin.robot_model, self._kin.data
        pinocchio.computeJointJacobians(model, data, q)
        pinocchio.framesForwardKinematics(model, data, q)
        jac = np.zeros((9, 9))
        x = np.zeros(9)
        for f, frame in enumerate(self._kin.tip_link_ids):
            jac[3 * f:3 * f + 3] = pinocchio.getFrameJacobian(
                model, data, frame, pinocchio.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:3]
            x[3 * f:3 * f + 3] = data.oMf[frame].translation
        err = (x_des - x).reshape(3, 3)
        norms = np.linalg.norm(err, axis=1, keepdims=True)
        err = np.where(norms > MAX_X_ERR, err / np.maximum(norms, 1e-12) * MAX_X_ERR, err).reshape(9)
        force = KV * (dx_des - jac @ dq) + KP * err
        gravity = pinocchio.rnea(model, data, q, np.zeros(9), np.zeros(9))
        return jac.T @ force + gravity

    # --- episode ---------------------------------------------------------------------------
    def _sample_start(self, seed: int) -> None:
        rng = np.random.default_rng(int(seed))
        r, th = START_RADIUS * np.sqrt(rng.uniform()), rng.uniform(0, 2 * np.pi)
        yaw = rng.uniform(0, 2 * np.pi)
        self.cube_start = np.array([r * np.cos(th), r * np.sin(th), CUBE_HALF_WIDTH])
        self.cube_start_quat = np.array([0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2)])
        self.target = self._sample_target(rng)

    def _sample_target(self, rng: np.random.Generator) -> np.ndarray:
        """Where the task wants the cube (after the start is drawn from ``rng``)."""
        return self.cube_start.copy()

    def _place_start(self) -> None:
        pb = self._pb
        pb.restoreState(self._blank, physicsClientId=self._client)
        self._finger.reset_finger_positions_and_velocities(Q_INIT)
        # restoreState keeps Bullet's contact manifolds, and a contact point still valid at the
        # start (the cube resting where the last step left it) would warm-start the first solve
        # with an impulse of another episode. With the cube out of reach for one collision pass
        # every stale point is dropped, as in a fresh env: each start depends on the seed only.
        pb.resetBasePositionAndOrientation(self._cube, [0.0, 0.0, CLEAR_HEIGHT], [0.0, 0.0, 0.0, 1.0],
                                           physicsClientId=self._client)
        pb.performCollisionDetection(physicsClientId=self._client)
        pb.resetBasePositionAndOrientation(self._cube, self.cube_start.tolist(), self.cube_start_quat.tolist(),
                                           physicsClientId=self._client)
        pb.resetBaseVelocity(self._cube, [0, 0, 0], [0, 0, 0], physicsClientId=self._client)
        self.tip_start = self.fingertips(Q_INIT)
        self._plan = self.tip_start.copy()
        self._t = 0

    def _reset(self, seed: int) -> None:
        """Start an episode whose cube start (and move_cube goal) depends only on ``seed``.

        For move_cube the scripted expert is run once from the start state: its final cube
        position is the goal and its final state is what :meth:`goal_frame` renders.
        """
        self._sample_start(seed)
        self._place_start()
        self._seed = int(seed)
        self.goal = self.cube_start.copy()
        self._goal_state = None
        self._make_goal()

    def _make_goal(self) -> None:
        """Set the episode's goal (after the start is placed); reach_cube's is the cube itself."""

    def _advance(self, action: np.ndarray) -> None:
        """One policy step: ``action`` in cm (clipped), tracked for :data:`STEP_SIZE` simulation steps."""
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (self.spec.action_dim,):
            raise EvalkitError(f"trifinger {self.task} action must have {self.spec.action_dim} entries, "
                               f"got {a.shape[0]}")
        a = np.clip(np.nan_to_num(a), self.spec.action_low, self.spec.action_high) / TRAJ_SCALE
        delta = np.zeros(9)
        delta[:a.shape[0]] = a
        finger = self._finger
        for i in range(STEP_SIZE):
            q, dq = self._joint_state()
            x_des = self._plan + (i + 1) * delta / STEP_SIZE
            tau = self._torque(x_des, delta / (STEP_SIZE * SIM_DT), q, dq)
            tau = np.clip(tau, -self._torque_limit, self._torque_limit)
            finger.append_desired_action(finger.Action(torque=tau))
        self._plan = self._plan + delta
        self._t += 1

    @property
    def dt(self) -> float:
        """Simulated seconds per step (:data:`STEP_SIZE` x :data:`SIM_DT`: 0.4)."""
        return STEP_SIZE * SIM_DT

    def _step(self, action: np.ndarray) -> StepResult:
        """Apply one fingertip-delta action (cm) for 0.4 s; the step's score is CortexBench's scaled success."""
        self._advance(action)
        return self._result()

    def cube_position(self) -> np.ndarray:
        """The cube's centre now (m)."""
        return np.array(self._pb.getBasePositionAndOrientation(self._cube, physicsClientId=self._client)[0])

    def cube_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """The cube's centre (m) and quaternion (x, y, z, w) now."""
        pos, quat = self._pb.getBasePositionAndOrientation(self._cube, physicsClientId=self._client)
        return np.array(pos), np.array(quat)

    @abc.abstractmethod
    def scaled_success(self) -> float:
        """CortexBench's scaled success now (see the table in :mod:`evalkit.envs.trifinger`)."""

    @abc.abstractmethod
    def _scores(self, score: float) -> dict[str, float]:
        """The step's metrics: ``scaled_success`` (``score``), ``distance_cm`` and the task's own."""

    def _result(self) -> StepResult:
        score = self.scaled_success()
        return StepResult(reward=score, success=score >= 1.0, info=self._scores(score))

    def proprio(self) -> np.ndarray:
        """The 9 fingertip positions in cm, ``float32 [9]``."""
        return (TRAJ_SCALE * self.fingertips()).astype(np.float32)

    def observation(self) -> np.ndarray:
        """Fingertips (m, 9), fingertip plan (m, 9), cube position (3), quaternion (4), goal (3), target (3)."""
        pos, quat = self.cube_pose()
        return np.concatenate([self.fingertips(), self._plan, pos, quat, self.goal, self.target])

    @property
    def plan(self) -> np.ndarray:
        """The fingertip plan ``x_des`` (m) the next action is added to."""
        return self._plan.copy()

    @property
    def t(self) -> int:
        """Policy steps taken in this episode."""
        return self._t

    # --- state -----------------------------------------------------------------------------
    def get_state(self) -> np.ndarray:
        """Joints, cube pose and velocity, fingertip plan and step index (see :mod:`evalkit.envs.trifinger`)."""
        q, dq = self._joint_state()
        pb = self._pb
        pos, quat = pb.getBasePositionAndOrientation(self._cube, physicsClientId=self._client)
        lin, ang = pb.getBaseVelocity(self._cube, physicsClientId=self._client)
        return np.concatenate([q, dq, pos, quat, lin, ang, self._plan, [self._t]]).astype(np.float64)

    def set_state(self, state: np.ndarray) -> None:
        """Restore a state from :meth:`get_state` (after ``reset`` with the episode's seed)."""
        s = np.asarray(state, dtype=np.float64).reshape(-1)
        if s.shape[0] != STATE_SIZE:
            raise EvalkitError(f"trifinger {self.task}: state has {s.shape[0]} entries, expected {STATE_SIZE}")
        pb = self._pb
        for i, j in enumerate(self._joints):
            pb.resetJointState(self._finger.finger_id, j, s[i], s[9 + i], physicsClientId=self._client)
        pb.resetBasePositionAndOrientation(self._cube, s[18:21].tolist(), s[21:25].tolist(),
                                           physicsClientId=self._client)
        pb.resetBaseVelocity(self._cube, s[25:28].tolist(), s[28:31].tolist(), physicsClientId=self._client)
        self._plan = s[31:40].copy()
        self._t = int(round(s[40]))

    # --- rendering -------------------------------------------------------------------------
    def render(self, camera: str) -> np.ndarray:
        """The current frame from ``camera`` (TinyRenderer), ``uint8 [H, W, 3]``, upright."""
        self._suite.check_camera(camera)
        if self._cameras is None:
            raise EvalkitError(f"trifinger {self.task}: this env was made without render settings "
                               "(make_env(task, render=RenderSettings(...)) to render)")
        img = self._cameras.cameras[CAMERAS[camera]].get_image(renderer=self._pb.ER_TINY_RENDERER)
        return np.ascontiguousarray(np.asarray(img, dtype=np.uint8).reshape(
            self._render_settings.height, self._render_settings.width, -1)[:, :, :3])

    def goal_frame(self, camera: str) -> np.ndarray | None:
        """move_cube: the last frame of the expert's episode from this start (CortexBench's goal image)."""
        if self._goal_state is None:
            return None
        now = self.get_state()
        self.set_state(self._goal_state)
        try:
            return self.render(camera)
        finally:
            self.set_state(now)

    def close(self) -> None:
        """Disconnect the pybullet client."""
        if self._finger is not None:
            with contextlib.suppress(Exception):
                self._pb.disconnect(physicsClientId=self._client)
            self._finger = None
