"""Experts for the Adroit suite, made here (no DAPG policies or demo files are downloadable).

relocate: :class:`RelocateScriptedExpert`, a scripted grasp-lift-carry primitive. The arm's
6 joints follow damped-least-squares inverse kinematics of the ``S_grasp`` site (the palm);
the hand closes to a fixed power grasp. Phases (positions relative to the ball):

1. ``approach``: the palm 12 cm above the ball, 3 cm back in ``y``, fingers open;
2. ``descend``: to ball + (0, -0.03, 0);
3. ``close``: fingers ramp to the grasp over 25 steps (``J3..J0 = 0, 1.4, 1.2, 1.0`` on the
   four fingers, ``LFJ4 = 0.3``, thumb ``THJ4..THJ0 = 1.0, 1.3, 0.2, 0.5, -1.0``);
4. ``lift``: 10 cm up;
5. ``carry``: the palm moves so that the ball (held at its measured offset) sits on the target.

The arm actuators are not plain position servos (``force = 500 ctrl - 200 q``): the expert
computes the force it wants (gravity and Coriolis compensation ``qfrc_bias`` plus PD
feedback towards the IK target) and inverts the actuator model for ``ctrl``. ``ARRx`` is
pulled towards a downward tilt of the hand (the translation joints alone cannot bring the
palm down to the table).

pen: :class:`PenPlannerExpert`, sampling-based model-predictive control on the simulator's
own state: around the current plan (6 control knots, linearly interpolated over a 20-step
horizon) it samples candidate action sequences (plus the current plan and "hold the hand
where it is"), rolls them all out from the current full state with ``mujoco.rollout``,
scores them with the task's goal terms (``1 - cos`` of the pen-to-target axis angle,
``20 d^2`` of the pen's distance to its place, a drop penalty and mj_envs' reward bonuses
for being near the goal) and keeps the best; a second sampling round per control step
samples around that best plan (kept as sample 0, so the objective never gets worse). It
executes the first action of the best and warm-starts the next plan from it.

Budget (``PenPlannerConfig``; name ``adroit-pen-mpc-v2``): 64 samples x 20 steps, 6 knots,
knot noise std 0.4, 2 rounds. Measured on demo seeds ``DEMO_SEED_BASE + 0..29``: 27 of 30
succeed (18 of the first 20; v1's 64 x 16, 4 knots, std 0.15, 1 round: 9 of the first
20). v1's episodes mostly turned the pen to the target and then let it slide along its
axis off the palm; heavier distance and pen-velocity costs did not stop that on the seeds
tried, the wider knot noise with a second round did. The 3 failures are all large rotations
(113-128 degrees; 3 of the 6 seeds above 110 degrees fail), so kept demos still lean a
little towards easier targets (mean required rotation 77.7 degrees kept, 81.8 over all
attempts). About 50 s per episode on 2 shared cores (``nthread`` 2).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from evalkit.errors import UnknownNameError

if TYPE_CHECKING:
    from evalkit.envs.adroit import AdroitTaskEnv

log = logging.getLogger(__name__)

# --- relocate ---------------------------------------------------------------------------------
OPEN_HAND: dict[str, float] = {}
"""Fingers open: every hand joint at 0 (its default)."""

GRASP: dict[str, float] = {
    **{f"{f}J3": 0.0 for f in ("FF", "MF", "RF", "LF")},
    **{f"{f}J2": 1.4 for f in ("FF", "MF", "RF", "LF")},
    **{f"{f}J1": 1.2 for f in ("FF", "MF", "RF", "LF")},
    **{f"{f}J0": 1.0 for f in ("FF", "MF", "RF", "LF")},
    "LFJ4": 0.3,
    "THJ4": 1.0, "THJ3": 1.3, "THJ2": 0.2, "THJ1": 0.5, "THJ0": -1.0,
}
"""Finger joint targets of the power grasp (radians)."""


@dataclass(frozen=True)
class RelocateGains:
    """Tuning of the relocate primitive (data, so it is recorded with the expert's name)."""

    above: float = 0.12
    back: float = 0.03
    grasp_height: float = 0.0
    lift: float = 0.10
    close_steps: int = 25
    approach_tol: float = 0.02
    descend_tol: float = 0.012
    phase_timeout: int = 60
    ik_damping: float = 0.05
    ik_step: float = 0.1
    carry_step: float = 0.06
    rot_bias: tuple[float, float, float] = (0.22, 0.0, 0.0)
    rot_bias_gain: float = 0.2
    kp: tuple[float, ...] = (2000.0, 2000.0, 2000.0, 300.0, 300.0, 300.0)
    kd: tuple[float, ...] = (40.0, 40.0, 40.0, 0.0, 0.0, 0.0)


class RelocateScriptedExpert:
    """Grasp-lift-carry primitive for ``relocate`` (see the module docstring).

    Args:
        gains: Tuning.
    """

    name: str = "adroit-relocate-scripted-v1"

    def __init__(self, gains: RelocateGains | None = None):
        import mujoco

        self._mujoco = mujoco
        self.gains = gains or RelocateGains()
        self.name = _versioned(RelocateScriptedExpert.name, self.gains, RelocateGains())
        self.phase = "approach"
        self._t = 0
        self._phase_t = 0
        self._grip_offset = np.zeros(3)
        self._lift_target = np.zeros(3)
        self._rot_hold: np.ndarray | None = None
        self._ids: dict[str, Any] | None = None

    def _setup(self, env: "AdroitTaskEnv") -> None:
        m = env.model
        arm = [m.joint(j) for j in ("ARTx", "ARTy", "ARTz", "ARRx", "ARRy", "ARRz")]
        self._ids = {
            "arm_q": np.array([m.jnt_qposadr[j.id] for j in arm]),
            "arm_v": np.array([m.jnt_dofadr[j.id] for j in arm]),
            "arm_act": np.array([m.actuator(f"A_{j}").id for j in ("ARTx", "ARTy", "ARTz", "ARRx", "ARRy", "ARRz")]),
            "gain": m.actuator_gainprm[:6, 0].copy(),
            "bias": m.actuator_biasprm[:6, 1].copy(),
            "range": m.jnt_range[[j.id for j in arm]].copy(),
            "hand_act": {m.actuator(i).name[2:]: i for i in range(6, m.nu)},
        }

    def reset(self, env: "AdroitTaskEnv") -> None:
        """Start from the approach phase."""
        self._setup(env)
        self.phase = "approach"
        self._t = 0
        self._phase_t = 0
        self._rot_hold = None

    def _goto(self, phase: str) -> None:
        log.debug("relocate expert: %s -> %s at step %d", self.phase, phase, self._t)
        self.phase = phase
        self._phase_t = 0

    def _arm_ctrl(self, env: "AdroitTaskEnv", p_des: np.ndarray, step: float) -> np.ndarray:
        """Arm ``ctrl`` that drives ``S_grasp`` towards ``p_des`` (DLS IK + inverted actuator model)."""
        mj, m, d, ids, g = self._mujoco, env.model, env.data, self._ids, self.gains
        jacp = np.zeros((3, m.nv))
        mj.mj_jacSite(m, d, jacp, None, env.grasp_sid)
        J = jacp[:, ids["arm_v"]]
        err = p_des - d.site_xpos[env.grasp_sid]
        n = float(np.linalg.norm(err))
        if n > step:
            err = err * (step / n)
        q = d.qpos[ids["arm_q"]]
        dq = J.T @ np.linalg.solve(J @ J.T + g.ik_damping ** 2 * np.eye(3), err)
        # Null-space pull of the rotations towards the bias pose (hand tilted down), and
        # once the ball is held towards the rotations at the grasp (turning loosens it).
        null = np.eye(6) - np.linalg.pinv(J) @ J
        pull = np.zeros(6)
        rot_goal = np.asarray(g.rot_bias) if self._rot_hold is None else self._rot_hold
        pull[3:] = g.rot_bias_gain * (rot_goal - q[3:])
        q_des = np.clip(q + dq + null @ pull, ids["range"][:, 0], ids["range"][:, 1])
        qd = d.qvel[ids["arm_v"]]
        force = d.qfrc_bias[ids["arm_v"]] + np.asarray(g.kp) * (q_des - q) - np.asarray(g.kd) * qd
        # actuator force = gain * ctrl + bias * q  =>  ctrl = (force - bias * q) / gain
        return (force - ids["bias"] * q) / ids["gain"]

    def _hand_ctrl(self, env: "AdroitTaskEnv", closed: float) -> np.ndarray:
        """Hand ``ctrl`` (joint targets) between open (0) and the grasp (1)."""
        ctrl = np.zeros(env.model.nu - 6)
        for joint, value in GRASP.items():
            ctrl[self._ids["hand_act"][joint] - 6] = closed * value
        return ctrl

    def act(self, env: "AdroitTaskEnv") -> np.ndarray:
        """The action for the current state, ``float32 [30]`` in ``[-1, 1]``."""
        if self._ids is None:
            self._setup(env)
        g, d = self.gains, env.data
        ball = d.xpos[env.obj_bid].copy()
        palm = d.site_xpos[env.grasp_sid].copy()
        target = d.site_xpos[env.target_sid].copy()
        closed = 0.0
        if self.phase == "approach":
            p_des = ball + np.array([0.0, -g.back, g.above])
            if np.linalg.norm(palm - p_des) < g.approach_tol or self._phase_t > g.phase_timeout:
                self._goto("descend")
        if self.phase == "descend":
            p_des = ball + np.array([0.0, -g.back, g.grasp_height])
            if np.linalg.norm(palm - p_des) < g.descend_tol or self._phase_t > g.phase_timeout // 2:
                self._goto("close")
        if self.phase == "close":
            p_des = ball + np.array([0.0, -g.back, g.grasp_height])
            closed = min(1.0, (self._phase_t + 1) / g.close_steps)
            if self._phase_t + 1 >= g.close_steps + 3:
                self._grip_offset = palm - ball
                self._lift_target = palm + np.array([0.0, 0.0, g.lift])
                self._rot_hold = d.qpos[self._ids["arm_q"][3:]].copy()
                self._goto("lift")
        if self.phase == "lift":
            closed = 1.0
            p_des = self._lift_target
            if np.linalg.norm(palm - p_des) < g.approach_tol or self._phase_t > 25:
                self._goto("carry")
        if self.phase == "carry":
            closed = 1.0
            p_des = target + self._grip_offset
        step = g.carry_step if self.phase in ("lift", "carry") else g.ik_step
        ctrl = np.concatenate([self._arm_ctrl(env, p_des, step), self._hand_ctrl(env, closed)])
        self._t += 1
        self._phase_t += 1
        return np.clip((ctrl - env.act_mid) / env.act_rng, -1.0, 1.0).astype(np.float32)


# --- pen --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PenPlannerConfig:
    """Budget and cost of the pen planner (data, so it is recorded with the expert's name).

    Attributes:
        samples: Plans rolled out per sampling round (the current plan and, with
            ``hold_candidate``, "hold the hand where it is" included).
        horizon: Planning horizon in control steps.
        knots: Control knots over the horizon (linear interpolation between them).
        noise: Std of the Gaussian noise on every knot (actions in ``[-1, 1]``).
        iterations: Sampling rounds per control step, each around the previous round's best
            plan (kept as sample 0, so the best objective never gets worse).
        orientation_weight, distance_weight, velocity_weight: Per-step cost weights of
            ``1 - cos`` (pen axis to target axis), the squared pen-to-``eps_ball`` distance
            and the pen's squared translational velocity.
        margin, margin_weight: Extra squared-distance cost beyond ``margin``.
        bonus_weight: Weight of mj_envs' near-goal reward bonuses (10 and 50).
        action_rate_weight: Weight of the squared change between consecutive actions of a
            plan, the first one measured from the action executed last (0: none, the
            default). Larger values give smoother actions and hold back the large rotations
            (the README has the figures measured at 0.2).
        hold_candidate: Sample 1 holds the hand at its current joint angles.
        drop_penalty, drop_height: Per-step cost while the pen is below ``drop_height``.
        nthread: Threads of ``mujoco.rollout``.
        seed: Sampler seed, combined with the env's reset seed.
    """

    samples: int = 64
    horizon: int = 20
    knots: int = 6
    noise: float = 0.4
    iterations: int = 2
    orientation_weight: float = 1.0
    distance_weight: float = 20.0
    velocity_weight: float = 0.0
    margin: float = 0.04
    margin_weight: float = 0.0
    bonus_weight: float = 1.0
    action_rate_weight: float = 0.0
    hold_candidate: bool = True
    drop_penalty: float = 50.0
    drop_height: float = 0.075
    nthread: int = 2
    seed: int = 0


class PenPlannerExpert:
    """Sampling MPC over control knots for ``pen`` (see the module docstring).

    Args:
        config: Budget and cost.
    """

    name: str = "adroit-pen-mpc-v2"
    """v2: the 64 x 20 step, 6-knot, noise 0.4, 2-round budget (v1: 64 x 16, 4 knots, 0.15, 1 round)."""

    def __init__(self, config: PenPlannerConfig | None = None):
        import mujoco
        from mujoco import rollout

        self._mujoco = mujoco
        self._rollout_mod = rollout
        self.config = config or PenPlannerConfig()
        self.name = _versioned(PenPlannerExpert.name, self.config, PenPlannerConfig())
        self._plan: np.ndarray | None = None
        self._rng = np.random.default_rng(self.config.seed)
        self._roll: Any = None
        self._datas: list[Any] = []

    def reset(self, env: "AdroitTaskEnv") -> None:
        """Start from a plan that holds the hand at its start pose; reseed the sampling noise per episode."""
        import mujoco

        c = self.config
        m = env.model
        self._plan = np.tile(np.clip((env.data.qpos[:m.nu] - env.act_mid) / env.act_rng, -1, 1), (c.horizon, 1))
        self._last = self._plan[0].copy()  # the action "executed" before the first: the hold pose
        seed = getattr(env, "_seed", None)
        self._rng = np.random.default_rng([c.seed, 0 if seed is None else int(seed) & 0xFFFFFFFF])
        if self._roll is None:
            self._roll = self._rollout_mod.Rollout(nthread=c.nthread)
            self._datas = [mujoco.MjData(m) for _ in range(c.nthread)]
        self._spec = int(mujoco.mjtState.mjSTATE_FULLPHYSICS)
        self._state = np.empty(mujoco.mj_stateSize(m, self._spec))
        # Pen pose from its joints: slides along, then hinges about, the body's own axes.
        obj = env.obj_bid
        self._pen_qadr = int(m.jnt_qposadr[m.joint("OBJTx").id])
        self._pen_dofadr = int(m.jnt_dofadr[m.joint("OBJTx").id])
        self._pen_pos0 = m.body_pos[obj].copy()
        R0 = np.empty(9)
        mujoco.mju_quat2Mat(R0, m.body_quat[obj])
        self._pen_R0 = R0.reshape(3, 3)
        Rt = np.empty(9)
        mujoco.mju_quat2Mat(Rt, m.body_quat[env.target_bid])
        self._target_axis = Rt.reshape(3, 3)[:, 2].copy()
        self._eps_ball = m.site_pos[env.eps_ball_sid].copy()

    def pen_pose(self, pen_q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pen body origin and unit axis from its 6 joint values ``[..., 6]`` (matches ``xpos`` and the sites)."""
        tx, rx, ry = pen_q[..., :3], pen_q[..., 3], pen_q[..., 4]
        local = np.stack([np.sin(ry), -np.sin(rx) * np.cos(ry), np.cos(rx) * np.cos(ry)], axis=-1)
        return self._pen_pos0 + tx @ self._pen_R0.T, local @ self._pen_R0.T

    def _noise(self, k: int, nu: int) -> np.ndarray:
        """``[k, horizon, nu]`` smooth perturbations: Gaussian at the knots, linearly interpolated."""
        c = self.config
        knots = self._rng.standard_normal((k, c.knots, nu)) * c.noise
        t = np.linspace(0.0, c.knots - 1, c.horizon)
        i0 = np.floor(t).astype(int).clip(0, c.knots - 2)
        w = (t - i0)[None, :, None]
        return knots[:, i0] * (1 - w) + knots[:, i0 + 1] * w

    def _cost(self, states: np.ndarray, m: Any) -> np.ndarray:
        """Cost of each rollout from its per-physics-step ``mjSTATE_FULLPHYSICS`` states ``[K, H*5, S]``."""
        from evalkit.envs.adroit import FRAME_SKIP

        c = self.config
        s = states[:, FRAME_SKIP - 1::FRAME_SKIP]
        pen_q = s[..., 1 + self._pen_qadr:1 + self._pen_qadr + 6]
        pos, axis = self.pen_pose(pen_q)
        sim = axis @ self._target_axis
        dist = np.linalg.norm(pos - self._eps_ball, axis=-1)
        vel = s[..., 1 + m.nq + self._pen_dofadr:1 + m.nq + self._pen_dofadr + 3]
        cost = c.orientation_weight * (1.0 - sim) + c.distance_weight * dist ** 2
        cost = cost + c.velocity_weight * np.sum(vel ** 2, axis=-1)
        cost = cost + c.margin_weight * np.maximum(dist - c.margin, 0.0) ** 2
        cost = cost + c.drop_penalty * (pos[..., 2] < c.drop_height)
        # mj_envs' bonuses: 10 when within 0.075 at similarity > 0.9, 50 more above 0.95.
        near = dist < 0.075
        cost = cost - c.bonus_weight * near * (10.0 * (sim > 0.9) + 50.0 * (sim > 0.95))
        return cost.sum(axis=1)

    def act(self, env: "AdroitTaskEnv") -> np.ndarray:
        """The first action of the best sampled plan, ``float32 [24]`` in ``[-1, 1]``."""
        import mujoco

        from evalkit.envs.adroit import FRAME_SKIP

        if self._plan is None:
            self.reset(env)
        c, m = self.config, env.model
        mujoco.mj_getState(m, env.data, self._state, self._spec)
        for _ in range(c.iterations):
            cand = np.clip(self._plan[None] + self._noise(c.samples, m.nu), -1.0, 1.0)
            cand[0] = self._plan
            if c.hold_candidate:  # keep the hand where it is: what holds a pen once it is in place
                cand[1] = np.clip((env.data.qpos[:m.nu] - env.act_mid) / env.act_rng, -1.0, 1.0)
            ctrl = env.act_mid + cand * env.act_rng
            ctrl = np.repeat(ctrl, FRAME_SKIP, axis=1)
            states, _ = self._roll.rollout(m, self._datas, self._state[None], ctrl)
            cost = self._cost(states, m)
            if c.action_rate_weight:
                steps = np.diff(cand, axis=1, prepend=np.broadcast_to(self._last, cand[:, :1].shape))
                cost = cost + c.action_rate_weight * np.sum(steps ** 2, axis=(1, 2))
            best = int(np.argmin(cost))
            self._plan = cand[best]
        action = self._plan[0].copy()
        self._last = action
        self._plan = np.concatenate([self._plan[1:], self._plan[-1:]])
        return action.astype(np.float32)

    def close(self) -> None:
        """Shut the rollout thread pool down."""
        if self._roll is not None:
            self._roll.close()
            self._roll = None


def _versioned(name: str, settings: Any, default: Any) -> str:
    """``name``, plus a hash of ``settings`` when they are not the defaults (demo files key on the name)."""
    if settings == default:
        return name
    from dataclasses import asdict

    from evalkit.fileio import stable_hash

    return f"{name}-{stable_hash(asdict(settings))[:8]}"


def make_adroit_expert(task: str) -> Any:
    """The expert of ``task``."""
    if task == "relocate":
        return RelocateScriptedExpert()
    if task == "pen":
        return PenPlannerExpert()
    raise UnknownNameError("adroit expert task", task, ("pen", "relocate"))
