"""The TaskEnv template every suite shares: reset guard, action-size check and clip, in one place;
and every task's episodes depend on their seed only."""

from __future__ import annotations

import numpy as np
import pytest

from evalkit.envs import get_suite_class, list_suites
from evalkit.errors import EvalkitError, MissingExtraError

CELLS = [("metaworld", "button-press-topdown"), ("franka_kitchen", "light_on"), ("adroit", "pen"),
         ("dmc", "walker_stand"), ("trifinger", "reach_cube")]


@pytest.mark.sim
@pytest.mark.parametrize("suite_name,task", CELLS)
def test_step_is_guarded_checked_and_clipped_by_the_template(suite_name, task, suite_env):
    suite = get_suite_class(suite_name)()
    if task not in suite.tasks:
        pytest.skip(f"{suite_name} has no {task}")
    env = suite_env(suite, task)
    spec = env.spec
    with pytest.raises(EvalkitError, match=rf"{suite_name} {task}: call reset\(seed\) before step\(\)"):
        env.step(np.zeros(spec.action_dim))
    env.reset(3)
    with pytest.raises(EvalkitError, match=f"action must have {spec.action_dim} entries, got {spec.action_dim + 1}"):
        env.step(np.zeros(spec.action_dim + 1))
    big = np.full(spec.action_dim, 10.0 * max(abs(spec.action_low), abs(spec.action_high)))
    env.reset(3)
    env.step(big)
    after_big = env.get_state()
    env.reset(3)
    env.step(np.full(spec.action_dim, spec.action_high))  # what the template clips it to
    assert np.array_equal(after_big, env.get_state())


def _episode(env, seed: int, actions: np.ndarray) -> list[np.ndarray]:
    env.reset(seed)
    out = [env.get_state(), np.asarray(env.observation())]
    for a in actions:
        env.step(a)
        out += [env.get_state(), np.asarray(env.observation())]
    return out


ALL_TASKS = [(s, t) for s in list_suites() for t in get_suite_class(s).tasks]


def _installed(suite_name: str):
    """The suite, or a skip when its simulator extra is not installed."""
    suite = get_suite_class(suite_name)()
    try:
        suite.check_available()
    except MissingExtraError:
        pytest.skip(f"{suite_name} is not installed")
    return suite


@pytest.mark.sim
@pytest.mark.parametrize("suite_name,task", ALL_TASKS)
def test_an_episode_depends_on_its_seed_only(suite_name, task, suite_env):
    """Whatever an env ran before (another seed, a short step from this very start, the same
    seed), ``reset(seed)`` and the same actions give exactly a fresh env's states and
    observations: what lets rollout workers reuse their envs across episodes."""
    suite = _installed(suite_name)
    spec = suite.task_spec(task)
    rng = np.random.default_rng(1)
    acts, other = rng.uniform(spec.action_low, spec.action_high, size=(2, 8, spec.action_dim))
    expected = _episode(suite_env(suite, task), 5, acts)
    env = suite_env(suite, task)
    for before in ("another seed", "a short step from the start", "the same seed"):
        if before == "another seed":
            _episode(env, 9, other)
        elif before == "a short step from the start":
            env.reset(5)
            env.step(0.1 * acts[0])
        else:
            _episode(env, 5, other)
        for i, (got, want) in enumerate(zip(_episode(env, 5, acts), expected)):
            np.testing.assert_array_equal(got, want, err_msg=f"after {before}: step {i // 2}")


@pytest.mark.sim
@pytest.mark.parametrize("suite_name,task", ALL_TASKS)
def test_the_state_oracle_trains_on_what_the_live_episode_observed(suite_name, task, suite_env):
    """``state_observations`` (the state oracle's training inputs, read at stored states) equals
    ``observation()`` as a live episode read it after each reset and step (its evaluation inputs).
    It did not for finger_spin (dm_control's step left the touch sensors of the state before)
    nor for drawer-open's first step (MetaWorld's reset observation)."""
    suite = _installed(suite_name)
    spec = suite.task_spec(task)
    env = suite_env(suite, task)
    env.reset(7)
    rng = np.random.default_rng(0)
    states, live = [], []
    for _ in range(40):
        states.append(env.get_state())
        live.append(np.asarray(env.observation(), dtype=np.float64))
        env.step(rng.uniform(spec.action_low, spec.action_high, spec.action_dim).astype(np.float32))
    oracle = env.state_observations(7, np.stack(states))
    np.testing.assert_allclose(oracle, np.stack(live), rtol=0, atol=1e-12)  # TriFinger: ~2e-16 from pybullet
