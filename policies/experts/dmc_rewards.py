"""The DeepMind Control tasks' rewards as the MPC expert (:mod:`.dmc`) recomputes them from rolled-out
states and sensor readings: dm_control's reward per task (:class:`TaskReward`, one subclass per task)
and the planning-only shaping terms.
"""

from __future__ import annotations

import abc
from typing import Any

import numpy as np

from evalkit.errors import EvalkitError, UnknownNameError


SPIN_SHAPING_CAP = 3.0
"""``finger_spin``'s shaping rewards spinner speeds up to 3 x 15 rad/s (stored spin lasts longer)."""


class TaskReward(abc.ABC):
    """A task's dm_control reward, recomputed from rolled-out states and sensor readings; one
    subclass per task.

    Args:
        model: The env's ``mujoco.MjModel`` (per-episode model changes, e.g. the reacher's
            target, are read when the object is made: make one per episode).
    """

    def __init__(self, model: Any):
        self.nq, self.nv = int(model.nq), int(model.nv)
        self.qpos0 = 1  # mjSTATE_FULLPHYSICS: [time, qpos, qvel, act, ...]
        self.qvel0 = 1 + self.nq
        self._bind(model)

    @staticmethod
    def qadr(model: Any, joint: str) -> int:
        return int(model.jnt_qposadr[model.joint(joint).id])

    @staticmethod
    def vadr(model: Any, joint: str) -> int:
        return int(model.jnt_dofadr[model.joint(joint).id])

    @staticmethod
    def sensor(model: Any, name: str) -> int:
        return int(model.sensor_adr[model.sensor(name).id])

    def _bind(self, model: Any) -> None:
        """Read the addresses and model values the reward needs."""

    @abc.abstractmethod
    def rewards(self, states: np.ndarray, sensors: np.ndarray) -> np.ndarray:
        """dm_control's reward for each state.

        Args:
            states: ``[..., nstate]`` ``mjSTATE_FULLPHYSICS`` states (after a control step).
            sensors: ``[..., nsensordata]`` the sensor readings *of those states* (what
                dm_control reads after its step).
        """

    def shaping(self, states: np.ndarray, sensors: np.ndarray) -> np.ndarray:
        """The planning-only shaping term (unweighted); zero for the dense tasks."""
        return np.zeros(states.shape[:-1])


class WalkerReward(TaskReward):
    """walker_stand (``move_speed`` 0) and walker_walk (1): standing, upright, moving."""

    move_speed = 0.0

    def _bind(self, model: Any) -> None:
        self.rootz, self.rooty = self.qadr(model, "rootz"), self.qadr(model, "rooty")
        self.torso_z0 = float(model.body_pos[model.body("torso").id][2])
        self.speed_sensor = self.sensor(model, "torso_subtreelinvel")

    def rewards(self, states: np.ndarray, sensors: np.ndarray) -> np.ndarray:
        from dm_control.utils import rewards as dm_rewards

        height = self.torso_z0 + states[..., self.qpos0 + self.rootz]
        upright = np.cos(states[..., self.qpos0 + self.rooty])
        standing = dm_rewards.tolerance(height, bounds=(1.2, float("inf")), margin=0.6)
        stand = (3.0 * standing + (1.0 + upright) / 2.0) / 4.0
        if self.move_speed == 0.0:
            return stand
        move = dm_rewards.tolerance(sensors[..., self.speed_sensor], bounds=(self.move_speed, float("inf")),
                                    margin=self.move_speed / 2, value_at_margin=0.5, sigmoid="linear")
        return stand * (5.0 * move + 1.0) / 6.0


class WalkerWalkReward(WalkerReward):
    move_speed = 1.0


class CheetahRunReward(TaskReward):
    """cheetah_run: forward speed up to 10 m/s; shaping: the speed itself."""

    def _bind(self, model: Any) -> None:
        self.speed_sensor = self.sensor(model, "torso_subtreelinvel")

    def rewards(self, states: np.ndarray, sensors: np.ndarray) -> np.ndarray:
        from dm_control.utils import rewards as dm_rewards

        return dm_rewards.tolerance(sensors[..., self.speed_sensor], bounds=(10.0, float("inf")), margin=10.0,
                                    value_at_margin=0.0, sigmoid="linear")

    def shaping(self, states: np.ndarray, sensors: np.ndarray) -> np.ndarray:
        return sensors[..., self.speed_sensor] / 10.0


class ReacherReward(TaskReward):
    """reacher_easy: the finger inside the target; shaping: minus the distance (planar kinematics)."""

    def _bind(self, model: Any) -> None:
        for body in ("arm", "hand", "finger"):
            if not np.allclose(model.body_quat[model.body(body).id], [1, 0, 0, 0]):
                raise EvalkitError(f"reacher: body {body} is rotated; the planar kinematics assume not")
        self.arm_pos = model.body_pos[model.body("arm").id][:2].copy()
        self.hand_pos = model.body_pos[model.body("hand").id][:2].copy()
        self.finger_pos = (model.body_pos[model.body("finger").id][:2]
                           + model.geom_pos[model.geom("finger").id][:2])
        self.shoulder, self.wrist = self.qadr(model, "shoulder"), self.qadr(model, "wrist")
        self.target = model.geom_pos[model.geom("target").id][:2].copy()
        self.radii = float(model.geom_size[model.geom("target").id][0] + model.geom_size[model.geom("finger").id][0])

    def _distance(self, states: np.ndarray) -> np.ndarray:
        q0 = states[..., self.qpos0 + self.shoulder]
        q1 = q0 + states[..., self.qpos0 + self.wrist]
        c0, s0, c1, s1 = np.cos(q0), np.sin(q0), np.cos(q1), np.sin(q1)
        hx, hy = self.hand_pos
        fx, fy = self.finger_pos
        x = self.arm_pos[0] + c0 * hx - s0 * hy + c1 * fx - s1 * fy
        y = self.arm_pos[1] + s0 * hx + c0 * hy + s1 * fx + c1 * fy
        return np.hypot(self.target[0] - x, self.target[1] - y)

    def rewards(self, states: np.ndarray, sensors: np.ndarray) -> np.ndarray:
        from dm_control.utils import rewards as dm_rewards

        return dm_rewards.tolerance(self._distance(states), bounds=(0.0, self.radii))

    def shaping(self, states: np.ndarray, sensors: np.ndarray) -> np.ndarray:
        return -self._distance(states)


class FingerSpinReward(TaskReward):
    """finger_spin: the spinner faster than 15 rad/s (clockwise); shaping: its speed, capped."""

    def _bind(self, model: Any) -> None:
        self.hinge_vel = self.vadr(model, "hinge")

    def rewards(self, states: np.ndarray, sensors: np.ndarray) -> np.ndarray:
        return (states[..., self.qvel0 + self.hinge_vel] <= -15.0).astype(np.float64)

    def shaping(self, states: np.ndarray, sensors: np.ndarray) -> np.ndarray:
        return np.clip(-states[..., self.qvel0 + self.hinge_vel] / 15.0, -1.0, SPIN_SHAPING_CAP)


REWARDS: dict[str, type[TaskReward]] = {
    "walker_stand": WalkerReward, "walker_walk": WalkerWalkReward, "reacher_easy": ReacherReward,
    "cheetah_run": CheetahRunReward, "finger_spin": FingerSpinReward,
}
"""Task -> its reward."""


def task_reward(task: str, model: Any) -> TaskReward:
    """The reward of ``task`` for the episode whose model is ``model``."""
    if task not in REWARDS:
        raise UnknownNameError("dmc task", task, list(REWARDS))
    return REWARDS[task](model)
