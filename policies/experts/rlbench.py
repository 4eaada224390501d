"""Key-pose experts of the RLBench rebuild: a few tool poses per task from the scene's known object poses.

RLBench's demos come from waypoints placed in each task's scene file (``waypoint0``, ``waypoint1``, ...),
followed by its planner. The scene files are CoppeliaSim binaries, so the waypoints here are evalkit's own:
top-down approaches above an object, a descent to grasp, a lift, a move above the goal and a release,
each one pose action (:class:`evalkit.envs.rlbench_env.RLBenchTaskEnv`), computed once per episode from
the object poses after ``reset``; a pose that places a held object is shifted, when it is played, by where
the object sits in the hand.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from evalkit.envs.rlbench_env import DOWN, RLBenchTaskEnv, quat_xyzw, yaw_matrix
from evalkit.envs.rlbench_scene import (ACTION_ORIGIN, BUTTON_TOP, SLOT_FLOOR, STAND_HEIGHT, TABLE_Z)

OPEN, CLOSED = 1.0, 0.0
TIP_BELOW_TCP = 0.025
"""The fingertips reach this far below the tool centre point (m)."""
ABOVE = 0.1
"""Approach height above a grasp or place pose (m)."""


def _wrap_half_turn(yaw: float) -> float:
    """The yaw of the same top-down grasp (symmetric under a half turn) closest to 0."""
    return (yaw + math.pi / 2) % math.pi - math.pi / 2


def _action(pos: np.ndarray, yaw: float, gripper: float) -> np.ndarray:
    """A pose action: the tool at ``pos`` (world), pointing down, turned by ``yaw``, the gripper."""
    rot = yaw_matrix(_wrap_half_turn(yaw)) @ DOWN
    return np.concatenate([np.asarray(pos) - ACTION_ORIGIN, quat_xyzw(rot), [gripper]])


@dataclass(frozen=True)
class _Carry:
    """A key pose that places a held object: its xy is corrected by where the object sits in the hand."""

    action: np.ndarray
    body: str


def _carry(action: np.ndarray, body: str) -> _Carry:
    return _Carry(action, body)


def _up(p: np.ndarray, dz: float) -> np.ndarray:
    return np.asarray(p, dtype=np.float64) + np.array([0.0, 0.0, dz])


def _push_button(env: RLBenchTaskEnv) -> list[np.ndarray]:
    pos, yaw = env.body_pose("push_button_target")
    press = np.array([pos[0], pos[1], TABLE_Z + BUTTON_TOP + TIP_BELOW_TCP - 0.009])  # 9 mm down
    return [_action(_up(press, ABOVE), yaw, CLOSED), _action(press, yaw, CLOSED)]


def _phone_on_base(env: RLBenchTaskEnv) -> list[np.ndarray]:
    phone, yaw = env.body_pose("phone")
    base, base_yaw = env.body_pose("phone_base")
    grasp = np.array([phone[0], phone[1], TABLE_Z + 0.003 + TIP_BELOW_TCP])
    place = np.array([base[0], base[1], grasp[2] + 0.02 + 0.004])  # onto the pad (0.02 high), 4 mm drop
    return [_action(_up(grasp, ABOVE), yaw, OPEN), _action(grasp, yaw, CLOSED), _action(_up(grasp, 0.12), yaw, CLOSED),
            _carry(_action(_up(place, 0.1), base_yaw, CLOSED), "phone"), _carry(_action(place, base_yaw, OPEN), "phone")]


def _umbrella(env: RLBenchTaskEnv) -> list[np.ndarray]:
    pos, yaw = env.body_pose("umbrella")
    grasp = np.array([pos[0], pos[1], pos[2] + 0.35])
    return [_action(_up(grasp, ABOVE), yaw, OPEN), _action(grasp, yaw, CLOSED),
            _action(_up(grasp, STAND_HEIGHT + 0.07), yaw, CLOSED)]


def _stack_wine(env: RLBenchTaskEnv) -> list[np.ndarray]:
    bottle, yaw = env.body_pose("wine_bottle")
    rack, _ = env.body_pose("wine_rack")
    grasp = np.array([bottle[0], bottle[1], bottle[2] + 0.25])
    place = np.array([rack[0], rack[1], TABLE_Z + SLOT_FLOOR + 0.008 + 0.005 + 0.25])
    return [_action(_up(grasp, ABOVE), yaw, OPEN), _action(grasp, yaw, CLOSED), _action(_up(grasp, 0.12), yaw, CLOSED),
            _carry(_action(_up(place, 0.09), yaw, CLOSED), "wine_bottle"), _carry(_action(place, yaw, OPEN), "wine_bottle")]


def _rubbish(env: RLBenchTaskEnv) -> list[np.ndarray]:
    rubbish, _ = env.body_pose("rubbish")
    bin_pos, _ = env.body_pose("bin")
    yaw = env.task_pose[2]  # fingers across the row of rubbish and tomatoes
    grasp = np.array([rubbish[0], rubbish[1], TABLE_Z + 0.004 + TIP_BELOW_TCP])
    over_bin = np.array([bin_pos[0], bin_pos[1], TABLE_Z + 0.22])
    return [_action(_up(grasp, ABOVE), yaw, OPEN), _action(grasp, yaw, CLOSED),
            _action(np.array([grasp[0], grasp[1], over_bin[2]]), yaw, CLOSED), _carry(_action(over_bin, yaw, OPEN), "rubbish")]


_PLANS = {"push_button": _push_button, "phone_on_base": _phone_on_base,
          "take_umbrella_out_of_umbrella_stand": _umbrella, "stack_wine": _stack_wine,
          "put_rubbish_in_bin": _rubbish}
KEY_POSES = {"push_button": 2, "phone_on_base": 5, "take_umbrella_out_of_umbrella_stand": 3, "stack_wine": 5,
             "put_rubbish_in_bin": 4}
"""How many pose actions each task's expert takes."""


class RLBenchExpert:
    """Plays the task's key poses in order (then holds the last one).

    Args:
        task: An RLBench task name.
    """

    def __init__(self, task: str):
        self.task = task
        self.name = "rlbench_keypose"
        self._plan: list[np.ndarray | _Carry] = []
        self._i = 0

    def reset(self, env: RLBenchTaskEnv) -> None:
        """Compute the key poses from the object poses after ``env.reset``."""
        self._plan = _PLANS[self.task](env)
        self._i = 0

    def act(self, env: RLBenchTaskEnv) -> np.ndarray:
        """The next key pose; a placing pose shifted so that the held object, not the tool, lands on the goal."""
        key = self._plan[min(self._i, len(self._plan) - 1)]
        self._i += 1
        if isinstance(key, _Carry):
            a = key.action.copy()
            if key.body in env.grasped():
                obj, _ = env.body_pose(key.body)
                a[:2] += (env.tool_pose().pos - obj)[:2]
            key = a
        return np.clip(key, -1.0, 1.0)
