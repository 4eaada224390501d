"""RLBench rebuild: names, reset determinism, state round trip, success detectors, invalid targets, experts, frames."""

from __future__ import annotations

import importlib.util
import subprocess
import sys

import numpy as np
import pytest

from evalkit.envs import make_suite
from evalkit.envs.base import StepResult
from evalkit.errors import UnknownNameError
from evalkit.render import RenderSettings

SUITE = make_suite("rlbench")

needs_assets = pytest.mark.skipif(
    importlib.util.find_spec("gymnasium_robotics") is None,
    reason="gymnasium-robotics (the Panda assets) not installed: pip install 'evalkit[rlbench]'",
)


@pytest.fixture
def make_env(suite_env):
    return lambda task: suite_env(SUITE, task, None)


# --- no simulator needed -------------------------------------------------------------------
def test_module_imports_no_simulator() -> None:
    code = ("import sys, evalkit.envs as e; s = e.make_suite('rlbench'); s.describe(); s.task_spec('stack_wine'); "
            "assert 'mujoco' not in sys.modules and 'gymnasium_robotics' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_names_spec_and_metrics() -> None:
    assert SUITE.tasks == ("push_button", "phone_on_base", "take_umbrella_out_of_umbrella_stand", "stack_wine",
                           "put_rubbish_in_bin")
    spec = SUITE.task_spec("push_button")
    assert (spec.horizon, spec.action_dim, spec.proprio_dim) == (10, 8, 8)
    assert SUITE.default_camera == "cam_front"
    with pytest.raises(UnknownNameError):
        SUITE.task_spec("reach_target")
    steps = [StepResult(0.0, False), StepResult(1.0, True, done=True)]
    assert SUITE.episode_metrics(steps, "stack_wine") == {"success": 1.0, "invalid_actions": 0.0}
    bad = [StepResult(0.0, False, info={"invalid_action": 1.0}, done=True)]
    assert SUITE.episode_metrics(bad, "stack_wine") == {"success": 0.0, "invalid_actions": 1.0}


# --- simulator tests -----------------------------------------------------------------------
@needs_assets
@pytest.mark.parametrize("task", SUITE.tasks)
def test_reset_is_deterministic(make_env, task: str) -> None:
    a, b = make_env(task), make_env(task)
    a.reset(3)
    b.reset(7)
    b.reset(3)
    assert np.array_equal(a.get_state(), b.get_state())
    assert a.task_pose == b.task_pose
    b.reset(4)
    assert b.task_pose != a.task_pose
    assert not a.is_success()  # no task starts solved


@needs_assets
def test_state_round_trip_keeps_the_grasp(make_env) -> None:
    env = make_env("put_rubbish_in_bin")
    expert = SUITE.make_expert("put_rubbish_in_bin")
    env.reset(0)
    expert.reset(env)
    for _ in range(3):  # above, grasp, lift
        env.step(expert.act(env))
    assert env.grasped() == ["rubbish"]
    state, action = env.get_state(), expert.act(env)
    live = env.step(action)
    after = env.get_state()
    replay = make_env("put_rubbish_in_bin")
    replay.reset(0)
    replay.set_state(state)
    assert replay.grasped() == ["rubbish"] and np.array_equal(replay.get_state(), state)
    again = replay.step(action)
    assert again.success == live.success
    np.testing.assert_allclose(replay.get_state(), after, atol=1e-9)


def _put(env, body: str, z: float, xy: np.ndarray | None = None) -> None:
    """Put a free body's origin at height ``z`` above the table (over ``xy``, default the detector's)."""
    from evalkit.envs.rlbench_scene import TABLE_Z

    m, d = env.model, env.data
    adr = m.jnt_qposadr[m.joint(f"{body}_free").id]
    if xy is None:
        xy = d.geom("success").xpos[:2]
    d.qpos[adr:adr + 3] = [xy[0], xy[1], TABLE_Z + z]
    d.qvel[:] = 0.0
    env._mj.mj_forward(m, d)


@needs_assets
def test_button_joint_threshold(make_env) -> None:
    env = make_env("push_button")
    env.reset(0)
    m, d = env.model, env.data
    adr = m.jnt_qposadr[m.joint("target_button_joint").id]
    q0 = float(d.qpos[adr])
    d.qpos[adr] = q0 - 0.0029  # RLBench's JointCondition: more than 3 mm from the start
    assert not env.is_success()
    d.qpos[adr] = q0 - 0.0031
    assert env.is_success()


@needs_assets
def test_phone_detector_and_nothing_grasped(make_env) -> None:
    env = make_env("phone_on_base")
    env.reset(0)
    top = 0.024 + 0.004  # the detector box over the pad spans 0.02-0.028 above the table
    _put(env, "phone", top - 0.001)  # the phone's bottom (its body origin) just inside
    assert env.is_success()
    _put(env, "phone", top + 0.001)  # just above
    assert not env.is_success()
    _put(env, "phone", top - 0.001)
    env.attach("phone")  # held there: RLBench's NothingGrasped fails
    assert not env.is_success()


@needs_assets
def test_umbrella_out_of_stand_volume(make_env) -> None:
    from evalkit.envs.rlbench_scene import STAND_HEIGHT

    env = make_env("take_umbrella_out_of_umbrella_stand")
    env.reset(0)
    bottom = 0.17 - 0.15 - 0.008  # the shaft's lowest point above the body origin
    _put(env, "umbrella", STAND_HEIGHT - bottom - 0.001)
    assert not env.is_success()  # the tip still in the stand's volume
    _put(env, "umbrella", STAND_HEIGHT - bottom + 0.001)
    assert env.is_success()


@needs_assets
def test_bottle_in_rack_slot(make_env) -> None:
    from evalkit.envs.rlbench_scene import SLOT_FLOOR

    env = make_env("stack_wine")
    env.reset(0)
    top = SLOT_FLOOR + 0.008 + 0.01  # the slot's detector disc spans 0.038-0.048 above the table
    _put(env, "wine_bottle", top - 0.001)
    assert env.is_success()
    _put(env, "wine_bottle", top + 0.001)
    assert not env.is_success()
    _put(env, "wine_bottle", top - 0.001, xy=env.data.geom("success").xpos[:2] + [0.0, 0.08])
    assert not env.is_success()  # at the right height beside the slot


@needs_assets
def test_rubbish_in_bin(make_env) -> None:
    env = make_env("put_rubbish_in_bin")
    env.reset(0)
    top = 0.008 + 0.05  # the bin's detector spans 0.008-0.058 above the table
    _put(env, "rubbish", top - 0.001)
    assert env.is_success()
    _put(env, "rubbish", top + 0.001)
    assert not env.is_success()


@needs_assets
def test_unreachable_targets_fail_the_step(make_env) -> None:
    from evalkit.envs.rlbench_env import DOWN, quat_xyzw
    from evalkit.envs.rlbench_scene import ACTION_ORIGIN, TABLE_Z

    env = make_env("stack_wine")
    down = quat_xyzw(DOWN)
    outside = np.concatenate([[0.99, 0.0, 0.3], down, [1.0]])  # 1.49 m out: beyond RLBench's workspace box
    in_table = np.concatenate([np.array([0.5, 0.0, TABLE_Z - 0.05]) - ACTION_ORIGIN, down, [1.0]])
    up = quat_xyzw(np.diag([1.0, 1.0, 1.0]))  # tool pointing up at the far corner: no IK solution
    no_ik = np.concatenate([np.array([0.85, 0.3, TABLE_Z + 0.05]) - ACTION_ORIGIN, up, [1.0]])
    for action in (outside, in_table, no_ik):
        env.reset(0)
        before = env.get_state()
        r = env.step(action)
        assert (r.success, r.done, r.info["invalid_action"]) == (False, True, 1.0)
        assert np.array_equal(env.get_state(), before)  # nothing moved
    assert SUITE.episode_metrics([r], "stack_wine")["invalid_actions"] == 1.0


@needs_assets
@pytest.mark.parametrize("task", SUITE.tasks)
def test_expert_solves_two_resets(make_env, task: str) -> None:
    env, expert = make_env(task), SUITE.make_expert(task)
    for seed in (0, 1):
        env.reset(seed)
        expert.reset(env)
        steps = []
        for _ in range(SUITE.task_spec(task).horizon):
            steps.append(env.step(expert.act(env)))
            if steps[-1].done:
                break
        assert SUITE.episode_metrics(steps, task)["success"] == 1.0


@needs_assets
@pytest.mark.sim
def test_front_camera_renders(suite_env, gl_backend: str) -> None:
    env = suite_env(SUITE, "push_button", RenderSettings(width=64, height=64, backend=gl_backend))
    env.reset(0)
    img = env.render("cam_front")
    assert img.shape == (64, 64, 3) and img.dtype == np.uint8 and img.std() > 5


@needs_assets
def test_step_template_guards_and_clips(make_env) -> None:
    from evalkit.errors import EvalkitError

    env = make_env("push_button")
    with pytest.raises(EvalkitError, match="call reset"):
        env.step(np.zeros(8))
    env.reset(3)
    with pytest.raises(EvalkitError, match="action must have 8 entries"):
        env.step(np.zeros(9))
    env.reset(3)
    big = env.step(np.full(8, 10.0))  # clipped to 1: (1.5, 1, 1.75) m is outside the workspace
    assert big.done and big.info["invalid_action"] == 1.0
