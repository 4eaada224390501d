"""The suite's kitchen expert: plans each episode by simulating script variants from its start state."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from evalkit.errors import EvalkitError, UnknownNameError
from evalkit.policies.experts.franka_kitchen.params import (
    HOOK_RANGES, HOOK_VARIANTS, N_REFINE, N_VARIANTS, REFINE_GATE, REFINE_WIDTH, VARIANT_RANGES, VARIANT_SEED)
from evalkit.policies.experts.franka_kitchen.scripted import KitchenScriptedExpert

if TYPE_CHECKING:
    from evalkit.envs.base import TaskEnv


def refine_ranges(task: str, script: str) -> dict[str, tuple[float, float]]:
    """The ranges within which a refinement perturbs ``script``'s parameters: :data:`HOOK_RANGES` for
    the hook scripts, :data:`VARIANT_RANGES` otherwise."""
    if script == "hook":
        return HOOK_RANGES.get(task, {})
    return VARIANT_RANGES.get(task, {}).get(script, {})


def script_variants(task: str, n: int | None = None, seed: int = VARIANT_SEED) -> list[dict[str, Any]]:
    """Each of the task's scripts in turn (:data:`N_VARIANTS`): its defaults (``{"script": name}``),
    then its :data:`HOOK_VARIANTS` (``hook``) or parameter sets drawn uniformly from its
    :data:`VARIANT_RANGES` by a generator seeded with ``seed``; the first ``n`` of that list
    (``None``: all)."""
    if task not in N_VARIANTS:
        raise UnknownNameError("franka_kitchen expert task", task, tuple(N_VARIANTS))
    if n is not None and int(n) < 1:
        raise EvalkitError(f"franka_kitchen planning expert: need at least 1 variant, got {n}")
    variants: list[dict[str, Any]] = []
    for script, count in N_VARIANTS[task].items():
        if script == "hook":
            variants += [{"script": script, **kw} for kw in [{}, *HOOK_VARIANTS[task]][:count]]
            continue
        ranges = VARIANT_RANGES.get(task, {}).get(script, {})
        if count > 1 and not ranges:
            raise EvalkitError(f"franka_kitchen planning expert: {task}'s {script} script has no variant ranges")
        rng = np.random.default_rng(seed)
        variants.append({"script": script})
        variants += [{"script": script, **{k: float(rng.uniform(lo, hi)) for k, (lo, hi) in ranges.items()}}
                     for _ in range(count - 1)]
    return variants if n is None else variants[:int(n)]


class KitchenPlanningExpert:
    """Plans each episode by simulating script variants from its start state.

    At :meth:`reset` the expert saves the env's simulator state, runs the scripted controller
    (:class:`KitchenScriptedExpert`) with each parameter set of :func:`script_variants` for the
    whole episode on the env itself, restoring the saved state after each, and keeps the first
    variant whose episode succeeds (solved on more than 5 steps). If none does, it refines: up to
    :data:`N_REFINE` times it perturbs the parameters of the variant that came closest (most solved
    steps, then the smallest error of the task's goal joint; later the closest perturbed copy so far)
    within :func:`refine_ranges` (each by a normal step of :data:`REFINE_WIDTH` x its range;
    whole-number parameters are kept) and simulates that, until one succeeds; only when the closest
    variant came within :data:`REFINE_GATE` x the solved tolerance of the goal. Otherwise it keeps
    the closest variant. :meth:`act` then runs the chosen
    parameters' controller, which repeats the simulated episode exactly (the env's transition
    depends on the restored MuJoCo state only). The scripts' failures depend on the reset (desk
    shift, arm pose) more than on chance, so a variant tuned differently often solves a reset the
    defaults fail. The refinement's generator is seeded with :data:`VARIANT_SEED` at every reset,
    so the same start state always gets the same plan.

    Args:
        task: One of the suite's tasks.
        n_variants: Variants to try at most; ``None``: :data:`N_VARIANTS` for the task.
        n_refine: Refinements to try at most; ``None``: :data:`N_REFINE` for the task.
    """

    name: str = "kitchen-dls-v6-plan2"
    """v5: the doors' hook scripts, tried before v4's grasp scripts (plan2 of v4: the knob variants'
    approach tolerances take effect); plan2 of v5: the refinement of the closest variant; v6:
    light_on's sweep starts 3 cm before its corner and takes a fifth of the demo noise."""

    def __init__(self, task: str, n_variants: int | None = None, n_refine: int | None = None):
        from evalkit.envs.franka_kitchen import HORIZON, SOLVED_STEPS_TO_SUCCEED

        self.task = task
        self.variants = script_variants(task, n_variants)
        self.n_refine = N_REFINE.get(task, 0) if n_refine is None else int(n_refine)
        self._horizon, self._need = HORIZON, SOLVED_STEPS_TO_SUCCEED
        self.plan: dict[str, Any] = dict(self.variants[0])
        """The parameters the current episode runs (``script`` and its overrides)."""
        self._expert = self._make(self.plan)
        self.chosen: int = 0
        """Index (in :attr:`variants`) of the variant the current episode runs, or of the variant
        that its refinement perturbed."""
        self.refined: int | None = None
        """Which refinement (0-based) the current episode runs; ``None``: a variant as listed."""
        self.planned_solved_steps: int = 0
        """Solved steps of the chosen parameters' simulated episode."""

    def _make(self, plan: dict[str, Any]) -> KitchenScriptedExpert:
        params = dict(plan)
        ex = KitchenScriptedExpert(self.task, script=params.pop("script"))
        ex.set_params(params)
        return ex

    def _simulate(self, env: "TaskEnv", start: np.ndarray, plan: dict[str, Any]) -> tuple[int, float]:
        """Solved steps and the smallest goal-joint error (in solved tolerances) of ``plan``'s
        episode from ``start``; the env is put back to ``start``."""
        ex = self._make(plan)
        ex.reset(env)
        solved, closest = 0, np.inf
        try:
            for _ in range(self._horizon):
                result = env.step(ex.act(env))
                solved += bool(result.success)
                closest = min(closest, float(result.info["goal_error"]))
        finally:
            env.set_state(start)
        return solved, closest / env.goal_tolerance

    def _perturbed(self, plan: dict[str, Any], defaults: KitchenScriptedExpert,
                   rng: np.random.Generator) -> dict[str, Any]:
        """``plan`` with each parameter of its script's refinement ranges perturbed (``defaults``:
        an expert of that script with its default parameters, for those ``plan`` leaves out)."""
        out = dict(plan)
        for key, (lo, hi) in refine_ranges(self.task, plan["script"]).items():
            value = plan[key] if key in plan else defaults.get_param(key)
            if isinstance(value, (int, np.integer)):
                continue
            out[key] = float(np.clip(value + rng.normal(0.0, REFINE_WIDTH * (hi - lo)), lo, hi))
        return out

    def reset(self, env: "TaskEnv") -> None:
        """Simulate the variants (and refinements) from ``env``'s current (start) state and pick one."""
        start = env.get_state()
        self.refined = None
        scores: list[tuple[int, float]] = []  # (solved steps, closest) of each variant simulated
        for plan in self.variants:
            scores.append(self._simulate(env, start, plan))
            if scores[-1][0] > self._need:
                break
        self.chosen = max(range(len(scores)), key=lambda i: (scores[i][0], -scores[i][1]))  # the first best
        (solved, closest), self.plan = scores[self.chosen], dict(self.variants[self.chosen])
        if solved <= self._need and self.n_refine > 0 and closest < REFINE_GATE:
            rng = np.random.default_rng(VARIANT_SEED)
            centre, score = self.plan, (solved, -closest)
            defaults = KitchenScriptedExpert(self.task, script=self.plan["script"])
            for k in range(self.n_refine):
                plan = self._perturbed(centre, defaults, rng)
                trial, near = self._simulate(env, start, plan)
                if trial > self._need:
                    self.plan, self.refined, solved = plan, k, trial
                    break
                if (trial, -near) > score:
                    centre, score = plan, (trial, -near)
        self.planned_solved_steps = solved
        self._expert = self._make(self.plan)
        self._expert.reset(env)

    def act(self, env: "TaskEnv") -> np.ndarray:
        """The chosen parameters' action, ``float32 [9]``."""
        return self._expert.act(env)

    @property
    def noise_scale(self) -> float:
        """The fraction of the demo noise that the last action gets (its phase's ``noise``)."""
        return self._expert.noise_scale
