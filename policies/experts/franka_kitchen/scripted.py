"""The scripted damped-least-squares controller that runs one script of one kitchen task."""

from __future__ import annotations

from dataclasses import fields, replace
from typing import TYPE_CHECKING, Any, Callable

import numpy as np

from evalkit.errors import EvalkitError, UnknownNameError
from evalkit.policies.experts.franka_kitchen.params import (
    CART_VEL_CAP, CLOSE, DOOR_PULLS, HOOK_DEFAULTS, JOINT_SPEED, LDOOR_GRASP_DEFAULTS, LIMIT_MARGIN, MICRO_DOOR_GRASP,
    REST_POSTURE, SCRIPTS, ControllerParams, DoorGraspParams, KnobParams)
from evalkit.policies.experts.franka_kitchen.scripts import KitchenScripts, Phase

if TYPE_CHECKING:
    from evalkit.envs.base import TaskEnv

PARAM_GROUPS = ("controller", "knob", "door_grasp")
"""The expert's attributes that hold its tunables as frozen dataclasses (:class:`ControllerParams`,
:class:`KnobParams`, :class:`DoorGraspParams`); their field names are distinct."""


class KitchenScriptedExpert(KitchenScripts):
    """The scripted DLS controller for one kitchen task.

    Its tunables: :attr:`controller`, :attr:`knob` and :attr:`door_grasp` (frozen dataclasses, replaced
    by :meth:`set_params`), :attr:`ldoor` (the left door's grasp script) and :attr:`hook` (the hook
    scripts). The scripts read them when built or, for the targets, every step.

    Args:
        task: One of the suite's tasks.
        script: One of the task's :data:`SCRIPTS`; ``None``: its first.
        damping: DLS damping ``lambda``.
        kp: Position gain (1/s); ``None``: 14 for the door pulls, 10 otherwise.
        kr: Orientation gain (1/s).
        max_speed: Cap of the commanded end-effector speed (m/s).
    """

    name: str = "kitchen-dls-v6"
    """v6: light_on's sweep starts 3 cm before its corner and takes a fifth of the demo noise."""

    def __init__(self, task: str, script: str | None = None, damping: float = 0.05, kp: float | None = None,
                 kr: float = 8.0, max_speed: float = 1.5):
        if task not in SCRIPTS:
            raise UnknownNameError("franka_kitchen expert task", task, tuple(SCRIPTS))
        script = SCRIPTS[task][0] if script is None else script
        if script not in SCRIPTS[task]:
            raise UnknownNameError(f"franka_kitchen {task} script", script, SCRIPTS[task])
        import mujoco

        self._mujoco = mujoco
        self.task, self.script = task, script
        if kp is None:
            kp = 14.0 if task in DOOR_PULLS else 10.0
        self.controller = ControllerParams(damping=damping, kp=kp, kr=kr, max_speed=max_speed)
        self.knob = KnobParams()
        self.door_grasp = MICRO_DOOR_GRASP if task == "micro_open" else DoorGraspParams()
        self.ldoor = dict(LDOOR_GRASP_DEFAULTS)
        self.hook = dict(HOOK_DEFAULTS[task]) if task in HOOK_DEFAULTS else {}
        self._script = self._script_builder(task, script)
        self._phases: list[Phase] = self._script()
        self._phase = 0
        self._t = 0
        self._latched: tuple[np.ndarray, np.ndarray] | None = None
        self._scratch: Any = None
        self._q_goal: np.ndarray | None = None
        self._last_dist = np.inf
        self.noise_scale = 1.0
        """The fraction of the demo noise that the last action gets: its phase's ``noise``
        (:func:`evalkit.demos.record_episode` reads it)."""

    def _script_builder(self, task: str, script: str) -> Callable[[], list[Phase]]:
        """The method that builds the phases of ``task``'s ``script``."""
        if script == "grasp" and task != "ldoor_open":
            from evalkit.envs.franka_kitchen import TASK_GOALS  # the goals as the env scores them

            return lambda: self._door_script("microhandle_site", *TASK_GOALS["micro_open"][:2])
        return {"turn": self._knob_script, "sweep": self._light_script, "slide": self._slide_script,
                "hook": self._hook_script, "grasp": self._ldoor_script}[script]

    def set_params(self, params: dict[str, float]) -> None:
        """Set script parameters (a :func:`script_variants` entry less its ``script``) and rebuild
        the phases: entries of :attr:`hook` for the hook scripts, of :attr:`ldoor` for the left
        door's grasp script, otherwise fields of :attr:`controller`, :attr:`knob` or
        :attr:`door_grasp` (each replaced by a copy with the new value); any other key is set as an
        attribute of the expert."""
        store = self._param_store()
        for key, value in params.items():
            if store is not None:
                store[key] = value
            elif (group := self._param_group(key)) is not None:
                setattr(self, group, replace(getattr(self, group), **{key: value}))
            else:
                setattr(self, key, value)
        self._phases = self._script()

    def get_param(self, key: str) -> Any:
        """The current value of a script parameter, read where :meth:`set_params` writes it."""
        store = self._param_store()
        if store is not None:
            return store[key]
        group = self._param_group(key)
        return getattr(self if group is None else getattr(self, group), key)

    def _param_store(self) -> dict[str, Any] | None:
        """The dict that holds this script's parameters (:attr:`hook`, :attr:`ldoor`); ``None``:
        the expert's parameter groups (:data:`PARAM_GROUPS`)."""
        if self.script == "hook":
            return self.hook
        return self.ldoor if self.task == "ldoor_open" else None

    def _param_group(self, key: str) -> str | None:
        """The attribute in :data:`PARAM_GROUPS` whose dataclass has the field ``key``; ``None``: none."""
        return next((g for g in PARAM_GROUPS if key in {f.name for f in fields(getattr(self, g))}), None)

    # --- control -------------------------------------------------------------------------
    def reset(self, env: "TaskEnv") -> None:
        """Start the script from its first phase."""
        self._phase = 0
        self._t = 0
        self._latched = None
        self._q_goal = None
        self._last_dist = np.inf

    def _rot_task(self, rot: np.ndarray, cur: np.ndarray, jacr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Orientation error (rotation vector) and its Jacobian rows.

        With ``controller.free_pitch`` only the finger axis (site y) is aligned with the target's: the
        rotation about it (tilting the approach up or down) is left free, which a vertical
        handle between the pads allows and which puts high or far handles within reach.
        """
        if self.controller.free_pitch:
            y_des, y_cur = rot[:, 1], cur[:, 1]
            proj = np.eye(3) - np.outer(y_des, y_des)
            return np.cross(y_cur, y_des), proj @ jacr
        quat, err_r = np.empty(4), np.empty(3)
        self._mujoco.mju_mat2Quat(quat, (rot @ cur.T).reshape(-1))
        self._mujoco.mju_quat2Vel(err_r, quat, 1.0)
        return err_r, jacr

    def _solve_ik(self, env: Any, pos: np.ndarray, rot: np.ndarray, iters: int = 80) -> np.ndarray:
        """Arm joint positions that put the end effector at ``(pos, rot)``, near the current ones.

        Damped least squares on a scratch ``MjData`` (the env's state is not touched), with a
        pull towards the current joint positions in the null space and the joint limits enforced.
        """
        mj, m = self._mujoco, env.model
        if self._scratch is None or self._scratch[0] is not m:
            self._scratch = (m, mj.MjData(m))
        d = self._scratch[1]
        d.qpos[:] = env.data.qpos
        q0 = env.data.qpos[:7].copy()
        lo, hi = m.jnt_range[:7, 0] + LIMIT_MARGIN, m.jnt_range[:7, 1] - LIMIT_MARGIN
        sid = m.site("end_effector").id
        jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        q = q0.copy()
        for _ in range(iters):
            d.qpos[:7] = q
            mj.mj_kinematics(m, d)
            mj.mj_comPos(m, d)
            err_p = pos - d.site_xpos[sid]
            mj.mj_jacSite(m, d, jacp, jacr, sid)
            err_r, jr = self._rot_task(rot, d.site_xmat[sid].reshape(3, 3), jacr[:, :7])
            if np.linalg.norm(err_p) < 5e-4 and np.linalg.norm(err_r) < 5e-3:
                break
            err = np.concatenate([err_p, 0.5 * err_r])
            free = np.ones(7)
            for _ in range(7):  # a joint at a limit that the step pushes further is taken out
                jac = np.vstack([jacp[:, :7], 0.5 * jr]) * free[None, :]
                pinv = jac.T @ np.linalg.inv(jac @ jac.T + 1e-4 * np.eye(6))
                dq = pinv @ err + (np.eye(7) - pinv @ jac) @ (0.1 * (q0 - q) * free)
                blocked = ((q <= lo + 1e-6) & (dq < 0)) | ((q >= hi - 1e-6) & (dq > 0))
                if not np.any(blocked & (free > 0)):
                    break
                free[blocked] = 0.0
            step = float(np.max(np.abs(dq)))
            if step > 0.3:
                dq *= 0.3 / step
            q = np.clip(q + dq, lo, hi)
        return q

    def _joint_action(self, env: Any, q_goal: np.ndarray) -> np.ndarray:
        """Actions that set every arm servo's target to ``q_goal`` (plus the gravity sag)."""
        m, d = env.model, env.data
        scale = float(getattr(env, "action_scale", 2.0)) * env.dt
        kp = m.actuator_gainprm[:7, 0]
        return (q_goal - d.qpos[:7] + d.qfrc_bias[:7] / kp) / scale

    def _ik(self, env: Any, pos: np.ndarray, rot: np.ndarray, max_speed: float, kp: float
            ) -> tuple[tuple[np.ndarray, np.ndarray], float]:
        mj, m, d = self._mujoco, env.model, env.data
        sid = m.site("end_effector").id
        err_p = pos - d.site_xpos[sid]
        v = kp * err_p
        speed = float(np.linalg.norm(v))
        if speed > max_speed:
            v *= max_speed / speed
        jacp = np.zeros((3, m.nv))
        jacr = np.zeros((3, m.nv))
        mj.mj_jacSite(m, d, jacp, jacr, sid)
        err_r, jacr7 = self._rot_task(rot, d.site_xmat[sid].reshape(3, 3), jacr[:, :7])
        # Task priority: position first, orientation in the null space of the position task,
        # then a pull towards the rest posture in what is left (damped least squares).
        # Joint columns are scaled by each joint's attainable speed, so the minimum-norm
        # solutions spread the motion by what each joint can do; a joint at a limit that
        # the solution would push further is taken out and the solution recomputed.
        q = d.qpos[:7]
        lo, hi = m.jnt_range[:7, 0] + LIMIT_MARGIN, m.jnt_range[:7, 1] - LIMIT_MARGIN
        free = np.ones(7)
        c = self.controller
        kr = c.kr if np.linalg.norm(err_p) < c.rot_near else c.kr * c.rot_weight_far
        lam = c.damping**2
        for _ in range(7):
            scale = JOINT_SPEED * free
            jp = jacp[:, :7] * scale[None, :]
            jr = jacr7 * scale[None, :]
            jp_pinv = jp.T @ np.linalg.inv(jp @ jp.T + lam * np.eye(3))
            x1 = jp_pinv @ v
            n1 = np.eye(7) - jp_pinv @ jp
            jr_n = jr @ n1
            jr_pinv = jr_n.T @ np.linalg.inv(jr_n @ jr_n.T + lam * np.eye(3))
            x2 = n1 @ (jr_pinv @ (kr * err_r - jr @ x1))
            n2 = n1 @ (np.eye(7) - jr_pinv @ jr_n)
            x3 = n2 @ (c.k_posture * (REST_POSTURE - q) / np.maximum(scale, 1e-9) * free)
            dq = scale * (x1 + x2 + x3)
            dq_main, dq_rest = scale * x1, scale * (x2 + x3)
            blocked = ((q <= lo) & (dq < 0)) | ((q >= hi) & (dq > 0))
            if not np.any(blocked & (free > 0)):
                break
            free[blocked] = 0.0
        return (dq_main, dq_rest), float(np.linalg.norm(err_p))

    def act(self, env: "TaskEnv") -> np.ndarray:
        """The action for ``env``'s current state, ``float32 [9]``."""
        if not hasattr(env, "model") or not hasattr(env, "data"):
            raise EvalkitError("the kitchen expert needs an env that exposes model and data")
        phase = self._phases[self._phase]
        self.noise_scale = float(phase.noise)
        if phase.latch:
            if self._t == 0 or self._latched is None:
                self._latched = phase.target(env)
            pos, rot = self._latched
        else:
            pos, rot = phase.target(env)
        if phase.tip:
            pos = pos - phase.tip * rot[:, 2]
        action = np.empty(9, dtype=np.float64)
        if phase.joint:
            if not phase.latch or self._t == 0 or self._q_goal is None:
                self._q_goal = self._solve_ik(env, pos, rot)
            action[:7] = self._joint_action(env, self._q_goal)
            dist = float(np.linalg.norm(pos - env.data.site("end_effector").xpos))
        else:
            dq, dist = self._ik(env, pos, rot, phase.speed or self.controller.max_speed, phase.kp or self.controller.kp)
            action[:7] = self._arm_action(env, dq)
        self._t += 1
        stalled = bool(phase.stall and self._t > self.controller.stall_after and self._last_dist - dist < phase.stall)
        self._last_dist = dist
        done = phase.until is not None and phase.until(env)
        if self._phase + 1 < len(self._phases) and (self._t >= phase.steps or stalled or done
                                                     or (phase.tol and dist < phase.tol)):
            self._phase += 1
            self._t = 0
            self._last_dist = np.inf
        action[7:] = CLOSE if phase.close_within and dist < phase.close_within else phase.gripper
        return np.clip(action, -1.0, 1.0).astype(np.float32)

    def _arm_action(self, env: Any, dq: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
        """Joint velocities -> actions, compensating the position servos' lag and gravity sag.

        The env sets the servo target ``q + 2 a dt``; a servo of gain ``kp`` and joint damping
        ``c`` moving at ``dq`` under bias forces ``b`` (gravity, Coriolis) lags its target by
        ``(c dq + b) / kp`` on average, and ``q`` itself moves on by ``dq dt / 2`` on average
        during the step, so the target is placed that much further on.
        ``dq`` is (position task, null-space rest); each part is scaled down as a whole
        (keeping its direction) to fit what is left of ``[-1, 1]``, the position part first.
        """
        m, d = env.model, env.data
        dt = env.dt
        scale = CART_VEL_CAP
        kp = m.actuator_gainprm[:7, 0]
        gain = (0.5 * dt + m.dof_damping[:7] / kp) / dt / scale
        ff = d.qfrc_bias[:7] / (kp * dt) / scale
        a = ff.copy()
        for part in dq:  # the position task first, then what the null space adds
            step = part * gain
            room = np.where(step > 0, 1.0 - a, -1.0 - a)
            with np.errstate(divide="ignore", invalid="ignore"):
                limits = np.where(np.abs(step) > 1e-12, room / step, np.inf)
            a = a + step * float(np.clip(np.min(limits), 0.0, 1.0))
        return a * (CART_VEL_CAP / float(getattr(env, "action_scale", CART_VEL_CAP)))
