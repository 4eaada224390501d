"""MetaWorld suite: determinism, rendering, stored-state re-rendering, scoring, names."""

from __future__ import annotations

import importlib.util
import subprocess
import sys

import numpy as np
import pytest

from evalkit.envs import make_suite
from evalkit.envs.base import StepResult
from evalkit.errors import EvalkitError, UnknownNameError
from evalkit.render import RenderSettings, SceneRenderer

SUITE = make_suite("metaworld")
TASKS = SUITE.tasks
SIZE = 64


# find_spec, not import: importing metaworld imports MuJoCo, which must not happen at
# collection time (it fixes the GL backend and fails outright on a bad MUJOCO_GL).
needs_metaworld = pytest.mark.skipif(
    importlib.util.find_spec("metaworld") is None,
    reason="metaworld not installed: pip install 'evalkit[metaworld]'",
)


@pytest.fixture
def settings(gl_backend: str) -> RenderSettings:
    return RenderSettings(width=SIZE, height=SIZE, backend=gl_backend)


@pytest.fixture
def make_env(request: pytest.FixtureRequest, suite_env, gl_backend: str):
    """Make envs, closed after the test (any use skips the test if GL does not work)."""

    def _make(task: str, render: RenderSettings | None | str = "default"):
        if render == "default":
            render = request.getfixturevalue("settings")
        return suite_env(SUITE, task, render)

    return _make


def _expert_steps(env, expert, n: int) -> None:
    for _ in range(n):
        env.step(expert.act(env))


# --- no simulator needed -------------------------------------------------------------------
def test_module_imports_no_simulator() -> None:
    code = (
        "import sys, evalkit.envs as e; s = e.make_suite('metaworld'); s.describe(); "
        "s.task_spec('hammer'); "
        "assert 'metaworld' not in sys.modules and 'mujoco' not in sys.modules, "
        "sorted(m for m in sys.modules if m.startswith(('metaworld', 'mujoco')))"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_names_and_spec() -> None:
    assert SUITE.default_camera == SUITE.cameras[0] == "top_cap2"
    assert SUITE.primary_metric == "success"
    spec = SUITE.task_spec("drawer-open")
    assert (spec.horizon, spec.action_dim, spec.proprio_dim) == (500, 4, 4)
    assert (spec.action_low, spec.action_high) == (-1.0, 1.0)
    with pytest.raises(UnknownNameError):
        SUITE.task_spec("drawer-close")
    with pytest.raises(UnknownNameError):
        SUITE.make_env("drawer-close")
    with pytest.raises(UnknownNameError):
        SUITE.make_expert("drawer-close")
    with pytest.raises(UnknownNameError):
        SUITE.check_camera("top_cap")


@pytest.mark.parametrize(
    "flags, success, success_any",
    [
        ([False, True, False], 0.0, 1.0),  # succeeded, then drifted away: last step counts
        ([False, False, True], 1.0, 1.0),
        ([True, True, True], 1.0, 1.0),
        ([False, False, False], 0.0, 0.0),
    ],
)
def test_episode_metrics_last_vs_any(flags: list[bool], success: float, success_any: float) -> None:
    steps = [StepResult(reward=0.0, success=f) for f in flags]
    metrics = SUITE.episode_metrics(steps, task="button-press-topdown")
    assert metrics == {"success": success, "success_any": success_any}
    assert SUITE.keep_demo(metrics) == (success > 0)


# --- simulator tests -----------------------------------------------------------------------
@needs_metaworld
@pytest.mark.sim
def test_versions_and_tag() -> None:
    v = SUITE.versions()
    assert set(v) == {"metaworld", "mujoco"}
    assert SUITE.benchmark_tag() == f"metaworld{v['metaworld']}-mujoco{v['mujoco']}"


@needs_metaworld
@pytest.mark.sim
@pytest.mark.parametrize("task", TASKS)
def test_frames_not_constant(task: str, make_env) -> None:
    env = make_env(task)
    env.reset(0)
    for camera in SUITE.cameras:
        frame = env.render(camera)
        assert frame.shape == (SIZE, SIZE, 3) and frame.dtype == np.uint8, camera
        assert frame.max() != frame.min(), f"{camera}: constant frame"
        assert frame.mean() > 10, f"{camera}: (nearly) black frame"


@needs_metaworld
@pytest.mark.sim
@pytest.mark.parametrize("task", TASKS)
def test_reset_deterministic_and_seed_dependent(task: str, make_env) -> None:
    env = make_env(task)
    expert = SUITE.make_expert(task)

    np.random.seed(1)
    env.reset(5)
    state, obs, frame = env.get_state(), env.observation(), env.render("top_cap2")

    _expert_steps(env, expert, 5)
    env.reset(6)
    other_obs, other_frame = env.observation(), env.render("top_cap2")

    np.random.seed(2)  # the global NumPy RNG must not matter
    env.reset(5)
    np.testing.assert_array_equal(env.get_state(), state)
    np.testing.assert_array_equal(env.observation(), obs)
    np.testing.assert_array_equal(env.render("top_cap2"), frame)

    fresh = make_env(task)  # another instance, another history
    fresh.reset(9)
    fresh.reset(5)
    np.testing.assert_array_equal(fresh.get_state(), state)
    np.testing.assert_array_equal(fresh.render("top_cap2"), frame)

    # Object or goal placement differs between seeds (drawer and button placements live in
    # the model, not in qpos, so compare observations and frames rather than states).
    assert not np.array_equal(other_obs, obs)
    assert not np.array_equal(other_frame, frame)


@needs_metaworld
@pytest.mark.sim
@pytest.mark.parametrize("task", TASKS)
def test_rerender_and_resume_from_state(task: str, make_env) -> None:
    env = make_env(task)
    expert = SUITE.make_expert(task)
    seed = 11
    env.reset(seed)
    expert.reset(env)
    states, frames, actions = [], [], []
    for t in range(21):
        if t:
            actions.append(expert.act(env))
            env.step(actions[-1])
        states.append(env.get_state())
        frames.append({c: env.render(c) for c in SUITE.cameras})
    assert not np.array_equal(frames[0]["top_cap2"], frames[-1]["top_cap2"]), "nothing moved"

    env.reset(seed + 1)  # another episode in between, as when re-rendering a demo file
    env.step(np.ones(4))
    env.reset(seed)
    for t, (state, live) in enumerate(zip(states, frames)):
        env.set_state(state)
        np.testing.assert_array_equal(env.get_state(), state)
        for camera in SUITE.cameras:
            np.testing.assert_array_equal(env.render(camera), live[camera], err_msg=f"step {t} {camera}")

    # Stepping on from a restored state reproduces the live run bit for bit.
    env.set_state(states[10])
    for t in range(10, 20):
        env.step(actions[t])
        np.testing.assert_array_equal(env.get_state(), states[t + 1], err_msg=f"step {t + 1}")


@needs_metaworld
@pytest.mark.sim
@pytest.mark.parametrize("task", TASKS)
def test_proprio_and_observation(task: str, make_env) -> None:
    env = make_env(task, None)
    env.reset(0)
    env.step(np.array([0.3, -0.2, 0.1, 1.0]))
    p = env.proprio()
    assert p.shape == (4,) and p.dtype == np.float32
    obs = env.observation()
    assert obs.shape == (39,)
    np.testing.assert_array_equal(p, obs[:4].astype(np.float32))


@needs_metaworld
@pytest.mark.sim
@pytest.mark.parametrize("task", TASKS)
def test_top_cap2_matches_compiled_camera(task: str, make_env, settings: RenderSettings) -> None:
    """``TargetBodyCamera`` gives the same pixels as the fork's camera compiled into the model."""
    import mujoco

    env = make_env(task)
    expert = SUITE.make_expert(task)
    env.reset(3)
    _expert_steps(env, expert, 10)
    ours = env.render("top_cap2")

    spec = mujoco.MjSpec.from_file(env.unwrapped.model_name)
    spec.worldbody.add_camera(
        name="top_cap2",
        mode=mujoco.mjtCamLight.mjCAMLIGHT_TARGETBODY,
        targetbody="tablelink",
        pos=[0.0, 0.9, 0.6],
    )
    model = spec.compile()
    # The camera adds nothing but itself; copy the per-episode model edits MetaWorld makes
    # in reset_model (object and goal placements) and the full simulator state.
    assert (model.nbody, model.nsite, model.ngeom) == (env.model.nbody, env.model.nsite, env.model.ngeom)
    model.body_pos[:] = env.model.body_pos
    model.body_quat[:] = env.model.body_quat
    model.site_pos[:] = env.model.site_pos
    data = mujoco.MjData(model)
    mujoco.mj_setState(model, data, env.get_state(), mujoco.mjtState.mjSTATE_INTEGRATION)
    mujoco.mj_forward(model, data)
    renderer = SceneRenderer(model, settings)
    try:
        theirs = renderer.render(data, "top_cap2")
    finally:
        renderer.close()
    # Exact equality holds here (same eye, look-at point and fovy); no tolerance needed.
    np.testing.assert_array_equal(ours, theirs)


@needs_metaworld
@pytest.mark.sim
def test_errors_and_no_path_limit(make_env) -> None:
    env = make_env("button-press-topdown", None)
    with pytest.raises(EvalkitError):
        env.step(np.zeros(4))  # before reset
    env.reset(0)
    with pytest.raises(EvalkitError, match="without render settings"):
        env.render("top_cap2")
    with pytest.raises(EvalkitError):
        env.step(np.zeros(3))
    with pytest.raises(EvalkitError):
        env.set_state(np.zeros(3))
    # MetaWorld raises after max_path_length steps; evalkit counts steps itself.
    for _ in range(SUITE.task_spec("button-press-topdown").horizon + 1):
        env.step(np.array([0.0, 0.0, 0.0, 2.0]))  # also out of bounds: clipped


@needs_metaworld
@pytest.mark.sim
def test_unknown_camera(make_env) -> None:
    env = make_env("hammer")
    env.reset(0)
    with pytest.raises(UnknownNameError):
        env.render("left_cap2")
