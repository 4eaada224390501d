"""Predictive-sampling MPC expert for the DeepMind Control tasks, on the simulator's own state.

No demonstration dataset can be downloaded (CortexBench's came from URLB's DDPG agents), so
the demos are made by a sampling-based model-predictive controller whose model is the
simulator itself:

1. Read the env's full physics state (``mjSTATE_FULLPHYSICS`` and the solver warm start).
2. The plan is ``knots`` control knots over ``horizon`` control steps, linearly
   interpolated. Sample ``samples - 1`` plans around the current one (Gaussian noise on
   every knot, clipped to [-1, 1], the samples split evenly between the stds in ``noise``:
   a large std explores, a small one refines); the current plan is sample 0.
3. Turn each plan into actions through the expert's action filter
   ``a_k = a_{k-1} + smoothing * (u_k - a_{k-1})`` (starting from the last executed
   action), repeat each action over the task's physics substeps and roll all samples out
   from the current state with MuJoCo's batched rollout (``mujoco.rollout.Rollout``,
   ``threads`` threads). With ``iterations > 1`` this is repeated: each further round
   samples around the previous round's best plan (which stays in as sample 0, so the best
   objective never gets worse), a few sequential refinements per control step.
4. Recompute the task's reward at the end of every control step from the rolled-out
   states and sensors (:class:`TaskReward` per task, in :mod:`.dmc_rewards`, which the tests
   check against dm_control's own reward step by step), add the planning-only shaping term
   (and ``terminal`` times the last step's value, a stand-in for the value of the final
   state), and keep the best sample ("predictive sampling": the best sample, not an MPPI
   average, which did worse here).
5. Execute the first ``replan_every`` filtered actions of the best plan, shift the plan
   in time and start again.

The action filter is part of the planned dynamics, so the planner optimises exactly the
actions that are executed; it makes the demonstrations smooth (clonable): without it the
best sample's first action jumps from step to step. The model is exact and deterministic,
so executing ``replan_every > 1`` steps of a plan open-loop gets the predicted reward.
The random numbers of the sampler come from ``np.random.default_rng(env seed)``: a demo
depends on its seed only.

Shaping (planning objective only, never in the recorded reward): ``reacher_easy``'s reward is
1 inside the target and 0 outside, so the planner also sees ``-shaping * distance``;
``finger_spin``'s is 1 while the spinner turns at <= -15 rad/s, so the planner also sees
``shaping * clip(-hinge_velocity / 15, -1, 3)``; ``cheetah_run``'s shaping is the unclipped
speed / 10 (the reward is clipped to [0, 1]).

Budgets. ``finger_spin`` needs a knot at every control step: the spinner's damping
(time constant ~0.4 s) brings a flicked spinner from ~25 back to 15 rad/s in ~10 steps,
so the finger has to strike each passing arm in phase, a bang-bang motion that knots 4
steps apart cannot express (with them the expert flicked once every ~45 steps and got
~290); large knot noise (std 2, clipped to [-1, 1]) samples such strikes. ``cheetah_run``
and ``finger_spin`` take 2 sampling rounds per replanning (``iterations``), which raised
cheetah_run from ~550 to ~650. The action filter gain is 0.8 for both, as before; the
finger's actions still change more from step to step than the other tasks' (the motion
itself is bang-bang).
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from evalkit.errors import EvalkitError, UnknownNameError
from evalkit.policies.experts.dmc_rewards import (REWARDS, SPIN_SHAPING_CAP, CheetahRunReward, FingerSpinReward,
                                                  ReacherReward, TaskReward, WalkerReward, WalkerWalkReward,
                                                  task_reward)

if TYPE_CHECKING:
    from evalkit.envs.dmc import DMCTaskEnv

__all__ = ["PLANNERS", "REWARDS", "SPIN_SHAPING_CAP", "CheetahRunReward", "DMCPlannerExpert", "FingerSpinReward",
           "PlannerConfig", "ReacherReward", "TaskReward", "WalkerReward", "WalkerWalkReward", "filter_matrices",
           "interpolation_matrix", "task_reward"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PlannerConfig:
    """Budget and shape of the predictive-sampling planner for one task.

    Attributes:
        samples: Plans rolled out per replanning (the current plan included).
        horizon: Planning horizon in control steps.
        knots: Control knots over the horizon (linear interpolation between them).
        noise: Stds of the Gaussian noise added to every knot; the noisy samples are split
            evenly between them (a large std explores, a small one refines the current plan).
        smoothing: Gain of the action filter (1 = no filtering).
        replan_every: Control steps executed from one plan before replanning.
        shaping: Weight of the planning-only shaping term (0 = the task reward alone).
        terminal: Extra weight of the last step's reward + shaping (a stand-in for the value
            of the state reached at the end of the horizon).
        threads: Threads of the batched rollout.
        iterations: Rounds of sampling per replanning, each around the previous round's best.
    """

    samples: int = 64
    horizon: int = 16
    knots: int = 4
    noise: tuple[float, ...] = (0.3,)
    smoothing: float = 0.5
    replan_every: int = 1
    shaping: float = 0.0
    terminal: float = 0.0
    threads: int = 2
    iterations: int = 1

    def __post_init__(self) -> None:
        if (self.samples < 1 or self.horizon < 1 or self.knots < 2 or self.replan_every < 1
                or self.iterations < 1):
            raise EvalkitError(f"invalid planner config {self}")
        if self.replan_every > self.horizon:
            raise EvalkitError(f"replan_every {self.replan_every} exceeds the horizon {self.horizon}")
        if not self.noise or min(self.noise) <= 0:
            raise EvalkitError(f"planner noise stds must be positive, got {self.noise}")
        if not 0.0 < self.smoothing <= 1.0:
            raise EvalkitError(f"planner smoothing must be in (0, 1], got {self.smoothing}")


PLANNERS: dict[str, PlannerConfig] = {
    "walker_stand": PlannerConfig(samples=32, horizon=20, knots=4, noise=(0.8,), smoothing=0.8, replan_every=2),
    "walker_walk": PlannerConfig(samples=32, horizon=20, knots=4, noise=(0.8,), smoothing=0.8, replan_every=2),
    "reacher_easy": PlannerConfig(samples=32, horizon=20, knots=3, noise=(0.4,), smoothing=0.5, replan_every=1,
                                  shaping=2.0),
    "cheetah_run": PlannerConfig(samples=128, horizon=40, knots=8, noise=(1.0, 0.3), smoothing=0.8, replan_every=2,
                                 terminal=10.0, iterations=2),
    "finger_spin": PlannerConfig(samples=128, horizon=24, knots=24, noise=(2.0, 1.0, 0.3), smoothing=0.8,
                                 replan_every=1, shaping=1.0, iterations=2),
}
"""Per-task planner budgets (measured returns and per-episode times in the README and the closing note)."""



def interpolation_matrix(horizon: int, knots: int) -> np.ndarray:
    """``[horizon, knots]`` weights of linear interpolation between evenly spaced knots."""
    times = np.linspace(0.0, horizon - 1, knots)
    w = np.zeros((horizon, knots))
    for k in range(horizon):
        j = min(int(np.searchsorted(times, k, side="right")) - 1, knots - 2)
        f = (k - times[j]) / (times[j + 1] - times[j])
        w[k, j], w[k, j + 1] = 1.0 - f, f
    return w


def filter_matrices(horizon: int, gain: float) -> tuple[np.ndarray, np.ndarray]:
    """``F [H, H]``, ``g [H]`` with ``a = F u + g a_prev`` for ``a_k = a_{k-1} + gain (u_k - a_{k-1})``."""
    k = np.arange(horizon)
    diff = k[:, None] - k[None, :]
    f = np.where(diff >= 0, gain * (1.0 - gain) ** np.maximum(diff, 0), 0.0)
    g = (1.0 - gain) ** (k + 1)
    return f, g


class DMCPlannerExpert:
    """Predictive sampling over control knots with MuJoCo's batched rollout (see the module docstring).

    Args:
        task: evalkit task name.
        config: Planner budget; ``None`` takes :data:`PLANNERS` ``[task]``.
    """

    def __init__(self, task: str, config: PlannerConfig | None = None):
        if task not in PLANNERS:
            raise UnknownNameError("dmc task", task, list(PLANNERS))
        self.task = task
        self.config = config or PLANNERS[task]
        c = self.config
        self.name = (f"mpc-ps-k{c.samples}-h{c.horizon}-n{c.knots}-s{'_'.join(f'{x:g}' for x in c.noise)}"
                     f"-f{c.smoothing:g}"
                     f"-r{c.replan_every}-w{c.shaping:g}-t{c.terminal:g}"
                     + (f"-i{c.iterations}" if c.iterations > 1 else ""))
        self._w = interpolation_matrix(c.horizon, c.knots)
        self._f, self._g = filter_matrices(c.horizon, c.smoothing)
        self._times = np.linspace(0.0, c.horizon - 1, c.knots)
        self._stds = np.resize(np.asarray(c.noise, dtype=np.float64), max(c.samples - 1, 0))
        self._rollout: Any = None
        self._datas: list[Any] = []
        self._model: Any = None
        self.reward: TaskReward | None = None
        self.last_objective = float("nan")
        """Planning objective of the plan chosen at the last replanning (diagnostics, tests)."""

    def describe(self) -> dict[str, Any]:
        """The planner's settings, for records."""
        return {"name": self.name, "task": self.task, **asdict(self.config)}

    # --- episode -------------------------------------------------------------------------
    def reset(self, env: "DMCTaskEnv") -> None:
        """Start a new episode in ``env`` (after ``env.reset``)."""
        import mujoco
        from mujoco import rollout

        if env.seed is None:
            raise EvalkitError("dmc expert: reset the env before the expert")
        if self._rollout is None:
            self._rollout = rollout.Rollout(nthread=self.config.threads)
        if self._model is not env.model:
            self._model = env.model
            self._datas = [mujoco.MjData(env.model) for _ in range(max(1, self.config.threads))]
        self.reward = task_reward(self.task, env.model)
        self._rng = np.random.default_rng(env.seed)
        self._nu = int(env.model.nu)
        self._nsub = int(env.n_sub_steps)
        self._spec = int(mujoco.mjtState.mjSTATE_FULLPHYSICS)
        self._plan = np.zeros((self.config.knots, self._nu))
        self._prev = np.zeros(self._nu)
        self._queue: list[np.ndarray] = []

    def act(self, env: "DMCTaskEnv") -> np.ndarray:
        """The next action: replan when the current plan's executed part is used up."""
        if self.reward is None:
            raise EvalkitError("dmc expert: call reset(env) before act(env)")
        if not self._queue:
            self._replan(env)
        a = self._queue.pop(0)
        self._prev = a
        return a.astype(np.float32)

    def close(self) -> None:
        """Stop the rollout thread pool."""
        if self._rollout is not None:
            self._rollout.close()
            self._rollout = None

    def __del__(self) -> None:  # the pool's threads must not outlive the expert
        try:
            self.close()
        except Exception:
            pass

    # --- planning ------------------------------------------------------------------------
    def current_state(self, env: "DMCTaskEnv") -> tuple[np.ndarray, np.ndarray]:
        """The env's ``mjSTATE_FULLPHYSICS`` state and solver warm start."""
        import mujoco

        state = np.empty(int(mujoco.mj_stateSize(env.model, self._spec)))
        mujoco.mj_getState(env.model, env.data, state, self._spec)
        return state, env.data.qacc_warmstart.copy()

    def rollout_rewards(self, env: "DMCTaskEnv", actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Roll out action sequences ``[B, T, nu]`` from the env's state (the env is not changed).

        Returns:
            ``(rewards [B, T], shaping [B, T])`` at the end of each control step.
        """
        actions = np.asarray(actions, dtype=np.float64)
        b, t, _ = actions.shape
        state, warm = self.current_state(env)
        ctrl = np.repeat(actions, self._nsub, axis=1)
        ctrl = np.concatenate([ctrl, ctrl[:, -1:]], axis=1)  # one more substep: sensors of the last state
        states, sensors = self._rollout.rollout(self._model, self._datas, state[None], ctrl,
                                                initial_warmstart=warm[None])
        ends = np.arange(1, t + 1) * self._nsub
        s_end = states[:, ends - 1]
        sens_end = sensors[:, ends] if sensors.shape[-1] else np.zeros((b, t, 0))
        return self.reward.rewards(s_end, sens_end), self.reward.shaping(s_end, sens_end)

    def _replan(self, env: "DMCTaskEnv") -> None:
        c = self.config
        center = self._plan
        for _ in range(c.iterations):
            knots = np.repeat(center[None], c.samples, axis=0)
            knots[1:] += self._stds[:, None, None] * self._rng.standard_normal((c.samples - 1, c.knots, self._nu))
            knots = np.clip(knots, -1.0, 1.0)
            u = np.einsum("hp,kpu->khu", self._w, knots)
            a = np.einsum("hj,kju->khu", self._f, u) + self._g[None, :, None] * self._prev[None, None, :]
            rewards, shaping = self.rollout_rewards(env, a)
            per_step = rewards + c.shaping * shaping
            objective = per_step.sum(axis=1) + c.terminal * per_step[:, -1]
            best = int(np.argmax(objective))
            center, actions = knots[best], a[best]  # sample 0 of the next round
        self.last_objective = float(objective[best])
        self._queue = [actions[i].copy() for i in range(c.replan_every)]
        # Shift the best plan by the executed steps (holding its last knot value).
        shifted = self._times + c.replan_every
        self._plan = np.stack([np.interp(shifted, self._times, center[:, j]) for j in range(self._nu)], axis=1)
