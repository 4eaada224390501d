"""Every suite task as a Gymnasium environment: ids, spaces, seeding, truncation, success, check_env."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import evalkit.gym_env as ge
from evalkit.envs import get_suite_class, list_suites

ALL = [(s, t) for s in list_suites() for t in get_suite_class(s).tasks]
def test_every_task_of_every_suite_has_an_id():
    ids = ge.register_envs()
    assert len(ids) == len(ALL) and len(set(ids)) == len(ids)
    assert "evalkit/FrankaKitchen-light_on-v0" in gymnasium.registry
    assert "evalkit/MetaWorld-button-press-topdown-v0" in gymnasium.registry
    assert all(i in gymnasium.registry for i in ids)


@pytest.mark.sim
@pytest.mark.parametrize("suite,task", ALL)
def test_check_env_passes(suite, task, gl_backend):
    from evalkit.errors import MissingExtraError

    try:
        get_suite_class(suite)().check_available()
    except MissingExtraError:
        pytest.skip(f"{suite} is not installed")
    env = gymnasium.make(ge.env_id(suite, task), width=32, height=32).unwrapped
    try:
        check_env(env, skip_render_check=False)
        assert env.metadata["render_fps"] == pytest.approx(1.0 / env._env.dt)
    finally:
        env.close()


@pytest.mark.sim
def test_episode_truncates_at_the_horizon_and_reports_the_suites_success(gl_backend):
    env = gymnasium.make("evalkit.gym_env:evalkit/FrankaKitchen-light_on-v0", width=32, height=32)
    spec = get_suite_class("franka_kitchen")().task_spec("light_on")
    assert env.action_space.shape == (spec.action_dim,) and env.action_space.dtype == np.float32
    assert set(env.observation_space.spaces) == {"pixels", "proprio"}
    obs, info = env.reset(seed=7)
    assert obs["pixels"].shape == (32, 32, 3) and obs["pixels"].dtype == np.uint8 and info["episode_seed"] == 7
    inner = env.unwrapped._env
    expert = get_suite_class("franka_kitchen")().make_expert("light_on")
    expert.reset(inner)
    for t in range(spec.horizon):
        obs, reward, terminated, truncated, info = env.step(expert.act(inner))
        assert not terminated and truncated == (t == spec.horizon - 1)
    assert info["is_success"] is True and info["episode_metrics"]["success"] == 1.0

    again = gymnasium.make("evalkit/FrankaKitchen-light_on-v0", width=32, height=32, pixels=False)
    first, _ = again.reset(seed=7)
    assert set(first) == {"proprio"}
    np.testing.assert_array_equal(first["proprio"], env.reset(seed=7)[0]["proprio"])  # the suite's seed 7


@pytest.mark.sim
def test_a_vector_env_steps_several_tasks_copies(gl_backend):
    envs = gymnasium.make_vec("evalkit/MetaWorld-button-press-topdown-v0", num_envs=2, vectorization_mode="sync",
                              width=32, height=32)
    try:
        obs, _ = envs.reset(seed=[0, 1])
        assert obs["pixels"].shape == (2, 32, 32, 3) and obs["proprio"].shape == (2, 4)
        obs, reward, terminated, truncated, _ = envs.step(envs.action_space.sample())
        assert reward.shape == (2,) and not terminated.any() and not truncated.any()
    finally:
        envs.close()
