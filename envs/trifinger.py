"""TriFinger (CortexBench's ``trifinger_vc``): ``reach_cube`` and ``move_cube`` on trifinger_simulation.

The robot is simulated by ``trifinger_simulation`` (pybullet, DIRECT mode, no GUI) and
rendered by its own cameras (``TriFingerCameras``: ``camera60``, ``camera180``,
``camera300``, exposed as ``image_60``, ``image_180``, ``image_300`` like CortexBench's
demo keys) with pybullet's CPU ``ER_TINY_RENDERER``. CortexBench rendered 270x270 images
(the cameras' default size) and fed them through its backbone transform
(Resize(256) + CenterCrop(224)); the paper protocol here does the same, the quick protocol
renders 224x224 directly.

Facts taken from CortexBench (eai-vc ``cortexbench/trifinger_vc``):

============================ ==============================================================
simulation step              0.004 s; one policy step = 100 simulation steps (0.4 s, the
                             demos' ``downsample_time_step``)
horizon                      reach_cube 500 simulation steps = 5 policy steps;
                             move_cube 1000 = 10 policy steps
action                       fingertip position deltas in cm (``traj_scale`` 100), clipped
                             to +-5 (reach) / +-8 (move) like the policy's ``clip_action``;
                             reach moves finger 0 only (3-D action), move all three (9-D)
control                      the deltas are added to a fingertip *plan* ``x_des``; within the
                             step the plan is interpolated linearly and tracked by an
                             impedance controller (Kp 300, Kv 5 per axis, position error
                             clipped at 1 cm per finger, gravity compensation by RNEA),
                             torques clipped at the TriFinger limits
proprioception               the 9 fingertip positions (forward kinematics), in cm
start pose                   joints ``[-0.08, 1.15, -1.5]`` per finger; cube xy uniform in a
                             9 cm disc (CortexBench's listed positions lie within 9.0 cm),
                             on the table, random yaw; reach_cube fixes the cube's base
goal (move_cube)             a target xy uniform in a 12 cm disc (the fork's goal radius);
                             as in CortexBench's evaluation, the goal is where the expert
                             demonstration *ends* (``o_pos_cur[-1]``) and the goal image is
                             that demonstration's last frame: :meth:`TriFingerTaskEnv.reset`
                             runs the scripted expert once from the start state to get both
score                        scaled success at the last step, clipped at 0:
                             reach ``1 - max(d - h, 0) / (d0 - h)`` (finger 0's distance to the
                             cube centre, ``h`` half the cube width), move ``1 - d / d0`` (cube
                             to goal)
============================ ==============================================================

Differences from the original, all named in :meth:`TriFingerSuite.benchmark_tag`:
trifinger_simulation 2.0 from PyPI instead of the ClaireLC fork (commit b3629c6) that
CortexBench pins; its ``trifinger_meta`` finger is the EDU URDF with grey links and yellow
tips, kinematically identical to 2.0's ``trifingeredu`` used here (red/green/blue links);
demonstrations come from this module's scripted expert (the original demos are downloads),
so the start and goal distributions are the ones above.

State. :meth:`TriFingerTaskEnv.get_state` is a flat vector: joint positions and velocities
(9 + 9), cube position, quaternion, linear and angular velocity (3 + 4 + 3 + 3), the
fingertip plan (9, m) and the step index; seed-dependent facts (cube start, goal, start
distances) are restored by ``reset(seed)``. Restoring a state re-renders the frame pixel for
pixel (``get_state`` then reads it back equal up to pybullet's quaternion renormalisation,
~1e-16 relative). Sorted broadphase pairs (``deterministicOverlappingPairs``) and a
contact-free snapshot restored at every reset make an episode independent of what the
client simulated before: the expert's episode from a seed ends bitwise in the goal state.
"""

from __future__ import annotations

import abc
import contextlib
import io
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Sequence

import numpy as np

from evalkit.envs import register_suite
from evalkit.envs.base import Expert, StepResult, Suite, TaskEnv, TaskSpec
from evalkit.errors import EvalkitError, MissingExtraError
from evalkit.render import RenderSettings

log = logging.getLogger(__name__)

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


def reach_scaled_success(tip: np.ndarray, tip0: np.ndarray, cube: np.ndarray) -> float:
    """CortexBench's reach score: ``1 - min(1, max(d - h, 0) / (d0 - h))``, ``d`` finger 0 to the cube centre."""
    d = max(float(np.linalg.norm(tip - cube)) - CUBE_HALF_WIDTH, 0.0)
    d0 = float(np.linalg.norm(tip0 - cube)) - CUBE_HALF_WIDTH
    if d0 <= 0:
        d0 = float(np.linalg.norm(tip0 - cube))
    return 1.0 - min(1.0, d / d0)


def move_scaled_success(cube: np.ndarray, start: np.ndarray, goal: np.ndarray) -> float:
    """CortexBench's move score: ``max(0, 1 - |cube - goal| / |start - goal|)``."""
    d0 = float(np.linalg.norm(start - goal))
    return max(0.0, 1.0 - float(np.linalg.norm(cube - goal)) / max(d0, 1e-9))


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
        """CortexBench's scaled success now (see the module table)."""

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
        """Joints, cube pose and velocity, fingertip plan and step index (see the module docstring)."""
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


class ReachCubeEnv(TriFingerTaskEnv):
    """reach_cube: finger 0 reaches the cube, which is fixed where it starts."""

    def scaled_success(self) -> float:
        return reach_scaled_success(self.fingertips()[:3], self.tip_start[:3], self.cube_start)

    def _scores(self, score: float) -> dict[str, float]:
        dist = float(np.linalg.norm(self.fingertips()[:3] - self.cube_start))
        return {"scaled_success": score, "distance_cm": TRAJ_SCALE * dist}


class MoveCubeEnv(TriFingerTaskEnv):
    """move_cube: three fingers carry the cube to a goal; the goal is where the scripted controller
    (:mod:`evalkit.envs.trifinger_script`) carries it from this start, and its goal image is the
    frame of that final state."""

    def _sample_target(self, rng: np.random.Generator) -> np.ndarray:
        """The point the scripted controller aims at: a disc of :data:`GOAL_RADIUS`, at least
        :data:`MIN_GOAL_DISTANCE` from the start."""
        target = self.cube_start.copy()
        for _ in range(1000):
            r, th = GOAL_RADIUS * np.sqrt(rng.uniform()), rng.uniform(0, 2 * np.pi)
            target = np.array([r * np.cos(th), r * np.sin(th), CUBE_HALF_WIDTH])
            if np.linalg.norm(target[:2] - self.cube_start[:2]) >= MIN_GOAL_DISTANCE:
                break
        return target

    def _make_goal(self) -> None:
        """Run the scripted controller once from the start: its final cube position is the goal and
        its final state is what :meth:`goal_frame` renders; then place the start again."""
        from evalkit.envs.trifinger_script import TriFingerScriptedExpert

        script = TriFingerScriptedExpert(self.task)
        script.reset(self)
        for _ in range(self.spec.horizon):
            self._advance(script.act(self))
        self._goal_state = self.get_state()
        self.goal = self._goal_state[18:21].copy()
        self._place_start()

    def scaled_success(self) -> float:
        return move_scaled_success(self.cube_position(), self.cube_start, self.goal)

    def _scores(self, score: float) -> dict[str, float]:
        cube = self.cube_position()
        return {"scaled_success": score,
                "distance_cm": TRAJ_SCALE * float(np.linalg.norm(cube - self.goal)),
                "target_scaled_success": move_scaled_success(cube, self.cube_start, self.target),
                "target_distance_cm": TRAJ_SCALE * float(np.linalg.norm(cube - self.target))}


ENVS: dict[str, type[TriFingerTaskEnv]] = {"reach_cube": ReachCubeEnv, "move_cube": MoveCubeEnv}
"""Task -> its env class."""


@register_suite
class TriFingerSuite(Suite):
    """CortexBench's TriFinger tasks on trifinger_simulation (pybullet), scripted experts."""

    name: ClassVar[str] = "trifinger"
    tasks: ClassVar[tuple[str, ...]] = tuple(TASKS)
    cameras: ClassVar[tuple[str, ...]] = tuple(CAMERAS)
    default_camera: ClassVar[str] = "image_60"
    extra: ClassVar[str] = "trifinger"
    metrics: ClassVar[tuple[str, ...]] = ("scaled_success", "distance_cm")
    lower_is_better: ClassVar[tuple[str, ...]] = ("distance_cm",)
    packages: ClassVar[tuple[str, ...]] = ("trifinger-simulation", "pybullet")
    gym_name: ClassVar[str] = "TriFinger"
    policy: ClassVar[str] = "trifinger"  # MLP (2000, 2000) ReLU, no batch norm, the embedding fed straight in
    protocols: ClassVar[dict[str, dict[str, Any]]] = {
        "paper": {  # trifinger_vc bc_default.yaml + task/reach_cube.yaml, as RSP's run_train.sh calls it
            "demos": 100,  # the 100 train demos; evaluation: 25 episodes (CortexBench: the 25 test demos)
            "render_size": 270,  # the cameras' image size; vit_transforms: Resize(256, bicubic) + CenterCrop(224)
            "interpolation": "bicubic",
            "train": {
                "unit": "epoch",
                "length": 100,  # reach_cube: n_outer_iter 100, rollouts every 5 epochs ...
                "eval_every": 5,
                "eval_offset": 0,  # `(outer_i + 1) % 5 == 0`: after 5, 10, ..., 100 epochs
                "eval_at_start": True,  # ... and one before training, which counts in the maximum
                "batch_size": 32,
                "optimizer": "adamw",
                "lr": 1.0e-4,
                "weight_decay": 0.0,
                "sampling": "shuffle",
            },
            "eval": {"episodes": 25, "seed_mode": "same"},
            # trifinger_vc task/move_cube.yaml: 1000 epochs, rollouts every 25
            "tasks": {"move_cube": {"train": {"length": 1000, "eval_every": 25}}},
        },
        "quick": {
            "demos": 10,
            "train": {"unit": "epoch", "length": 100, "eval_every": 50, "eval_offset": 0, "eval_at_start": True,
                      "batch_size": 32, "optimizer": "adamw", "lr": 1.0e-4, "weight_decay": 0.0},
            "eval": {"episodes": 5, "seed_mode": "same"},
        },
    }
    uses_gl: ClassVar[bool] = False  # pybullet's CPU TinyRenderer: no EGL/OSMesa needed

    def check_available(self) -> None:
        """Import trifinger_simulation; raise :class:`MissingExtraError` if it is not installed."""
        try:
            _import_sim()
            import pinocchio  # noqa: F401
            import pybullet  # noqa: F401
        except ImportError as exc:
            raise MissingExtraError(self.name, self.extra, exc) from exc


    def benchmark_tag(self) -> str:
        """E.g. ``trifinger-cortexbench-trifingersim2.0.0-pybullet3.2.7-edu-tiny-evalkitexpert``.

        Names what differs from CortexBench: upstream trifinger_simulation (not the ClaireLC
        fork), the EDU finger model (the fork's ``trifinger_meta`` differs in colours only),
        pybullet's TinyRenderer, and demonstrations (hence start/goal distributions) from
        evalkit's scripted expert.
        """
        v = self.versions()
        return (f"trifinger-cortexbench-trifingersim{v['trifinger-simulation']}-pybullet{v['pybullet']}"
                f"-edu-tiny-evalkitexpert")

    def render_tag(self, render: RenderSettings) -> str:
        """``<w>x<h>-tinyrenderer``: MuJoCo's scene settings (shadows, reflections, samples) do not apply."""
        return f"{render.width}x{render.height}-tinyrenderer"

    def task_spec(self, task: str) -> TaskSpec:
        """reach_cube: 5 steps, 3-D actions in +-5 cm; move_cube: 10 steps, 9-D in +-8 cm, goal image."""
        self.check_task(task)
        f = TASKS[task]
        return TaskSpec(suite=self.name, name=task, horizon=f.horizon, action_dim=3 * f.fingers, proprio_dim=9,
                        action_low=-f.max_action, action_high=f.max_action,
                        goal_image=f.goal_image)

    def make_env(self, task: str, render: RenderSettings | None = None) -> TriFingerTaskEnv:
        """A new env (its own pybullet client) for ``task``."""
        return ENVS[self.check_task(task)](self, task, render)

    def make_expert(self, task: str) -> Expert:
        """The scripted fingertip expert for ``task``."""
        self.check_task(task)
        from evalkit.envs.trifinger_script import TriFingerScriptedExpert

        return TriFingerScriptedExpert(task)

    def episode_metrics(self, steps: Sequence[StepResult], task: str) -> dict[str, float]:
        """``scaled_success`` and ``distance_cm`` at the last step (move_cube adds ``target_*``: against the
        sampled target instead of the expert-defined goal)."""
        if not steps:
            raise EvalkitError("trifinger: cannot score an episode with no steps")
        last = steps[-1].info
        out = {"scaled_success": float(last["scaled_success"]), "distance_cm": float(last["distance_cm"])}
        for key in ("target_scaled_success", "target_distance_cm"):
            if key in last:
                out[key] = float(last[key])
        return out

    def keep_demo(self, metrics: dict[str, float]) -> bool:
        """Keep an expert episode that ends at the cube: reach_cube with finger 0 within 1.5 cm of the top
        face, move_cube with the cube within 2 cm of the sampled target (its ``scaled_success`` is 1 by
        construction: its own end is the goal)."""
        if "target_distance_cm" in metrics:
            return bool(metrics["target_distance_cm"] <= KEEP_MOVE_CM)
        return bool(metrics["distance_cm"] <= TRAJ_SCALE * CUBE_HALF_WIDTH + KEEP_REACH_CM)

    def describe(self) -> dict[str, Any]:
        """Tasks, cameras, metrics and per-task facts."""
        out = super().describe()
        out["tasks_facts"] = {t: f.__dict__ for t, f in TASKS.items()}
        return out

    def load_external_demos(self, path: Path, task: str, camera: str) -> Any:
        """CortexBench's TriFinger demos (``downsample.pth`` per demo), see :func:`evalkit.envs.trifinger_demos.load_cortexbench_demos`."""
        from evalkit.envs.trifinger_demos import load_cortexbench_demos

        return load_cortexbench_demos(path, task, camera)


KEEP_REACH_CM = 1.5
"""reach_cube demos: finger 0's point ends within this of the cube's top face (touching it reads ~1.2)."""
KEEP_MOVE_CM = 2.0
"""move_cube demos: the cube ends within this of the sampled target."""
