"""Adroit suite: names, success rule, reset, camera, states, proprioception, experts, CortexBench pickles."""

from __future__ import annotations

import importlib.util
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from evalkit.envs import make_suite
from evalkit.envs.base import StepResult
from evalkit.errors import EvalkitError, UnknownNameError
from evalkit.render import RenderSettings

SUITE = make_suite("adroit")
SIZE = 64

needs_adroit = pytest.mark.skipif(
    importlib.util.find_spec("gymnasium_robotics") is None,
    reason="gymnasium-robotics not installed: pip install 'evalkit[adroit]'",
)


@pytest.fixture
def make_env(suite_env, gl_backend: str):
    return lambda task, render=True: suite_env(
        SUITE, task, RenderSettings(width=SIZE, height=SIZE, backend=gl_backend) if render else None)


@pytest.fixture
def make_sim_env(suite_env):
    """An env that cannot render (no GL needed)."""
    return lambda task: suite_env(SUITE, task, None)


# --- no simulator needed -------------------------------------------------------------------
def test_module_imports_no_simulator() -> None:
    code = (
        "import sys, evalkit.envs as e; s = e.make_suite('adroit'); s.describe(); s.task_spec('pen'); "
        "assert 'mujoco' not in sys.modules and 'gymnasium_robotics' not in sys.modules"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_names_and_spec() -> None:
    assert SUITE.tasks == ("pen", "relocate")
    assert SUITE.default_camera == "vil_camera" and "vil_camera" in SUITE.cameras
    pen, rel = SUITE.task_spec("pen"), SUITE.task_spec("relocate")
    assert (pen.horizon, pen.action_dim, pen.proprio_dim) == (100, 24, 24)
    assert (rel.horizon, rel.action_dim, rel.proprio_dim) == (200, 30, 30)
    with pytest.raises(UnknownNameError):
        SUITE.task_spec("door")
    with pytest.raises(UnknownNameError):
        SUITE.check_camera("top_cap2")
    d = SUITE.describe()
    assert d["proprio"]["pen"][:2] == ["WRJ1", "WRJ0"] and len(d["proprio"]["pen"]) == 24
    assert d["proprio"]["relocate"][:6] == ["ARTx", "ARTy", "ARTz", "ARRx", "ARRy", "ARRz"]
    assert len(d["proprio"]["relocate"]) == 30


@pytest.mark.parametrize("horizon, n_goal, success", [
    (100, 0, 0.0), (100, 20, 0.0), (100, 21, 1.0), (100, 100, 1.0),   # pen: more than 20 steps
    (200, 21, 0.0), (200, 25, 0.0), (200, 26, 1.0), (200, 200, 1.0),  # relocate: more than 25 steps
])
def test_episode_metrics_rule(horizon: int, n_goal: int, success: float) -> None:
    steps = [StepResult(0.0, i < n_goal) for i in range(horizon)]
    m = SUITE.episode_metrics(steps, task={100: "pen", 200: "relocate"}[horizon])
    assert m == {"success": success, "goal_steps": float(n_goal)}
    assert SUITE.keep_demo(m) == (success > 0)


def test_episode_metrics_need_a_known_task() -> None:
    with pytest.raises(EvalkitError, match="door"):
        SUITE.episode_metrics([StepResult(0.0, True)] * 50, task="door")


# --- simulator tests -----------------------------------------------------------------------
@needs_adroit
@pytest.mark.sim
def test_versions_tag_control_and_camera_pose(make_sim_env) -> None:
    v = SUITE.versions()
    tag = SUITE.benchmark_tag()
    assert v["gymnasium-robotics"] in tag and v["mujoco"] in tag and "mjenvs0" in tag
    for task in SUITE.tasks:
        env = make_sim_env(task)
        assert env.dt == pytest.approx(0.01)  # frame_skip 5 x 0.002 s
        m = env.model
        cam = m.camera("vil_camera")  # CortexBench's camera, in the model as shipped
        np.testing.assert_allclose(m.cam_pos[cam.id], (0.0, -1.2, 1.2))
        np.testing.assert_allclose(m.cam_quat[cam.id], (0.92388, 0.382683, 0.0, 0.0), atol=1e-5)
        # mj_envs' actuator gains: wrist 10 / -10 q, fingers 1 / -q.
        assert m.actuator_gainprm[m.actuator("A_WRJ0").id, 0] == 10.0
        assert m.actuator_biasprm[m.actuator("A_FFJ2").id, 1] == -1.0
        env.reset(0)
        t0 = env.data.time
        a = np.linspace(-1, 1, m.nu)
        env.step(a)
        assert env.data.time - t0 == pytest.approx(0.01)
        np.testing.assert_allclose(env.data.ctrl, env.act_mid + a * env.act_rng)


@needs_adroit
@pytest.mark.sim
def test_frames_not_constant_and_upright(make_env) -> None:
    for task in SUITE.tasks:
        env = make_env(task)
        env.reset(0)
        for camera in SUITE.cameras:
            f = env.render(camera)
            assert f.shape == (SIZE, SIZE, 3) and f.dtype == np.uint8
            assert f.max() != f.min() and f.mean() > 10, (task, camera)
        # vil_camera looks down at the table from the front: the empty sky (black) is at the
        # top of an upright frame, the lit table and floor below it.
        f = env.render("vil_camera").astype(float)
        assert f[: SIZE // 8].mean() < 5 and f[SIZE // 2:].mean() > 40, task


@needs_adroit
@pytest.mark.sim
def test_reset_deterministic_and_ranges(make_env) -> None:
    from evalkit.envs.adroit import euler2quat

    for task in SUITE.tasks:
        env = make_env(task)
        np.random.seed(1)
        env.reset(5)
        state, frame = env.get_state(), env.render("vil_camera")
        env.step(np.ones(env.spec.action_dim))
        env.reset(6)
        other = env.get_state()
        np.random.seed(2)  # the global RNG must not matter
        env.reset(5)
        np.testing.assert_array_equal(env.get_state(), state)
        np.testing.assert_array_equal(env.render("vil_camera"), frame)
        fresh = make_env(task)
        fresh.reset(9)
        fresh.reset(5)
        np.testing.assert_array_equal(fresh.get_state(), state)
        assert not np.array_equal(other, state)
        for seed in range(10):
            env.reset(seed)
            p = env.model_params()
            np.testing.assert_array_equal(env.data.qvel, 0.0)
            if task == "pen":
                rng = np.random.default_rng(seed)
                np.testing.assert_allclose(p, euler2quat([rng.uniform(-1, 1), rng.uniform(-1, 1), 0.0]))
            else:
                assert -0.15 <= p[0] <= 0.15 and -0.15 <= p[1] <= 0.3 and p[2] == pytest.approx(0.035)
                assert np.all(np.abs(p[3:5]) <= 0.2) and 0.15 <= p[5] <= 0.35


@needs_adroit
@pytest.mark.sim
@pytest.mark.parametrize("task", ["pen", "relocate"])
def test_rerender_and_resume_from_state(make_env, task: str) -> None:
    """A stored state (model values included) re-renders the live frame exactly, in any env."""
    env = make_env(task)
    rng = np.random.default_rng(0)
    seed = 11
    env.reset(seed)
    states, frames, actions = [], [], []
    for t in range(12):
        if t:
            actions.append(rng.uniform(-1, 1, env.spec.action_dim))
            env.step(actions[-1])
        states.append(env.get_state())
        frames.append({c: env.render(c) for c in SUITE.cameras})
    assert not np.array_equal(frames[0]["vil_camera"], frames[-1]["vil_camera"]), "nothing moved"
    other = make_env(task)
    other.reset(seed + 1)  # a different target: set_state must restore it
    for t, (state, live) in enumerate(zip(states, frames)):
        other.set_state(state)
        np.testing.assert_array_equal(other.get_state(), state)
        for camera, frame in live.items():
            np.testing.assert_array_equal(other.render(camera), frame, err_msg=f"step {t} {camera}")
    other.set_state(states[4])
    for t in range(4, 11):
        other.step(actions[t])
        np.testing.assert_array_equal(other.get_state(), states[t + 1], err_msg=f"step {t + 1}")
    with pytest.raises(EvalkitError):
        other.set_state(np.zeros(3))


def _set_qpos(env, values: dict[int, float]) -> None:
    state = env.get_state()
    for i, v in values.items():
        state[1 + i] = v  # mjSTATE_INTEGRATION starts with time, then qpos
    env.set_state(state)


@needs_adroit
@pytest.mark.sim
def test_pen_goal_achieved_on_hand_set_states(make_sim_env) -> None:
    import mujoco

    env = make_sim_env("pen")
    env.reset(3)
    # Make the target's orientation the pen's own: similarity 1, pen at the eps_ball.
    state = env.get_state()
    state[-4:] = env.data.xquat[env.obj_bid]
    env.set_state(state)
    g = env.goal_terms()
    assert g["orien_similarity"] == pytest.approx(1.0) and g["goal_distance"] < 0.01
    assert env.goal_achieved() and env.evaluate().success
    base = env.get_state()
    qadr = env.model.jnt_qposadr[env.model.joint("OBJTx").id]
    for shift, ok in ((0.07, True), (0.08, False)):
        env.set_state(base)
        _set_qpos(env, {qadr + 1: env.data.qpos[qadr + 1] + shift})
        d = np.linalg.norm(env.data.xpos[env.obj_bid] - env.data.site_xpos[env.eps_ball_sid])
        assert (d < 0.075) == ok and env.goal_achieved() == ok, shift
    # Tilt the target about an axis normal to the pen: cos(15 deg) > 0.95 > cos(20 deg).
    pen_axis = env.data.site_xpos[env.obj_t_sid] - env.data.site_xpos[env.obj_b_sid]
    normal = np.cross(pen_axis, (0.0, 0.0, 1.0))
    normal /= np.linalg.norm(normal)
    for deg, ok in ((15.0, True), (20.0, False)):
        env.set_state(base)
        q = np.empty(4)
        mujoco.mju_axisAngle2Quat(q, normal, np.deg2rad(deg))
        tilted = np.empty(4)
        mujoco.mju_mulQuat(tilted, q, env.data.xquat[env.obj_bid].copy())
        state = env.get_state()
        state[-4:] = tilted
        env.set_state(state)
        assert env.goal_terms()["orien_similarity"] == pytest.approx(np.cos(np.deg2rad(deg)), abs=1e-6)
        assert env.goal_achieved() == ok, deg


@needs_adroit
@pytest.mark.sim
def test_relocate_goal_achieved_on_hand_set_states(make_sim_env) -> None:
    env = make_sim_env("relocate")
    env.reset(4)
    m = env.model
    qadr = m.jnt_qposadr[m.joint("OBJTx").id]
    body = m.body_pos[env.obj_bid].copy()
    target = env.data.site_xpos[env.target_sid].copy()
    start = env.get_state()
    assert not env.goal_achieved()
    for offset, ok in ((0.0, True), (0.099, True), (0.101, False)):
        env.set_state(start)
        t = target + np.array([offset, 0.0, 0.0]) - body
        _set_qpos(env, {qadr: t[0], qadr + 1: t[1], qadr + 2: t[2]})
        assert env.goal_terms()["goal_distance"] == pytest.approx(offset, abs=1e-9)
        assert env.goal_achieved() == ok and env.evaluate().success == ok, offset


@needs_adroit
@pytest.mark.sim
def test_proprio_observation_and_errors(make_sim_env) -> None:
    for task, p_dim, o_dim in (("pen", 24, 45), ("relocate", 30, 39)):
        env = make_sim_env(task)
        with pytest.raises(EvalkitError):
            env.step(np.zeros(env.spec.action_dim))
        env.reset(0)
        env.step(np.full(env.spec.action_dim, 0.3))
        p = env.proprio()
        assert p.shape == (p_dim,) and p.dtype == np.float32
        np.testing.assert_array_equal(p, env.data.qpos[:p_dim].astype(np.float32))
        names = [env.model.joint(i).name for i in range(p_dim)]
        assert names == SUITE.describe()["proprio"][task]
        assert env.observation().shape == (o_dim,)
        np.testing.assert_array_equal(env.observation()[:p_dim], env.data.qpos[:p_dim])  # CortexBench's slice
        with pytest.raises(EvalkitError, match="without render settings"):
            env.render("vil_camera")
        with pytest.raises(EvalkitError):
            env.step(np.zeros(env.spec.action_dim + 1))


@needs_adroit
@pytest.mark.sim
def test_init_state_dict_roundtrip(make_sim_env) -> None:
    for task in SUITE.tasks:
        env = make_sim_env(task)
        env.reset(7)
        start = env.get_state()
        d = env.init_state_dict()
        assert set(d) == set(env.facts.init_state_keys)
        env.reset(8)
        env.set_init_state_dict(d)
        np.testing.assert_array_equal(env.get_state(), start)
        with pytest.raises(EvalkitError, match="lacks"):
            env.set_init_state_dict({"qpos": d["qpos"]})


@needs_adroit
@pytest.mark.sim
def test_relocate_expert_succeeds() -> None:
    from evalkit.demos import DEMO_SEED_BASE

    env = SUITE.make_env("relocate", None)
    expert = SUITE.make_expert("relocate")
    wins = 0
    for i in range(2):
        env.reset(DEMO_SEED_BASE + i)
        expert.reset(env)
        wins += SUITE.episode_metrics([env.step(expert.act(env)) for _ in range(200)], task="relocate")["success"]
    assert wins == 2


@needs_adroit
@pytest.mark.sim
def test_pen_planner_pose_model(make_sim_env) -> None:
    """The planner's pen pose from joint values equals MuJoCo's body position and site axis."""
    env = make_sim_env("pen")
    expert = SUITE.make_expert("pen")
    env.reset(2)
    expert.reset(env)
    rng = np.random.default_rng(0)
    for _ in range(15):
        env.step(rng.uniform(-1, 1, 24))
    d = env.data
    pos, axis = expert.pen_pose(d.qpos[-6:])
    np.testing.assert_allclose(pos, d.xpos[env.obj_bid], atol=1e-12)
    np.testing.assert_allclose(axis, (d.site_xpos[env.obj_t_sid] - d.site_xpos[env.obj_b_sid]) / env.pen_length,
                               atol=1e-12)
    a = expert.act(env)
    assert a.shape == (24,) and np.all(np.abs(a) <= 1.0)
    expert.close()


@needs_adroit
def test_pen_planner_name_embeds_config() -> None:
    """Stored demos key on the expert's name: the default is v2, any other config gets its own name."""
    from evalkit.policies.experts.adroit import PenPlannerConfig, PenPlannerExpert

    default = PenPlannerExpert()
    assert default.name == "adroit-pen-mpc-v2" == SUITE.make_expert("pen").name
    v1_budget = PenPlannerExpert(PenPlannerConfig(horizon=16, knots=4, noise=0.15, iterations=1))
    one_round = PenPlannerExpert(PenPlannerConfig(iterations=1))
    names = {default.name, v1_budget.name, one_round.name}
    assert len(names) == 3 and all(n.startswith("adroit-pen-mpc-v2") for n in names)
    assert PenPlannerExpert(PenPlannerConfig(iterations=1)).name == one_round.name
    assert PenPlannerExpert(PenPlannerConfig(action_rate_weight=0.0)).name == "adroit-pen-mpc-v2"  # the default
    assert PenPlannerExpert(PenPlannerConfig(action_rate_weight=0.2)).name not in names | {"adroit-pen-mpc-v2"}


# --- CortexBench demo pickles ----------------------------------------------------------------
def _write_cortexbench_pickle(env, path: Path, n_paths: int = 2, T: int = 5) -> list[dict]:
    """Paths in CortexBench's layout, recorded from ``env`` (frames from vil_camera)."""
    rng = np.random.default_rng(0)
    paths = []
    for i in range(n_paths):
        env.reset(100 + i)
        init = env.init_state_dict()
        images, actions, rewards, proprio = [], [], [], []
        for _ in range(T):
            images.append(env.render("vil_camera"))
            proprio.append(env.proprio())
            actions.append(rng.uniform(-1, 1, env.spec.action_dim).astype(np.float32))
            rewards.append(env.step(actions[-1]).reward)
        paths.append({
            "images": np.stack(images), "actions": np.stack(actions), "rewards": np.array(rewards),
            "env_infos": {"proprio": np.stack(proprio), "goal_achieved": np.zeros(T, bool)},
            "init_state_dict": init,
        })
    with open(path, "wb") as f:
        pickle.dump(paths, f)
    return paths


@needs_adroit
@pytest.mark.sim
def test_cortexbench_pickle_loader(make_env, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from evalkit.fileio import sha256_file

    monkeypatch.setenv("EVALKIT_HOME", str(tmp_path / "home"))

    env = make_env("pen")
    path = tmp_path / "pen-v0.pickle"
    raw = _write_cortexbench_pickle(env, path)
    demos = SUITE.load_external_demos(tmp_path, "pen", "vil_camera")
    assert demos.source == "cortexbench-adroit" and demos.sha256 == sha256_file(path)
    assert len(demos.episodes) == 2 and demos.head(1).summary()["n"] == 1
    for ep, p in zip(demos.episodes, raw):
        np.testing.assert_array_equal(ep.frames, p["images"])
        np.testing.assert_array_equal(ep.actions, p["actions"])
        np.testing.assert_array_equal(ep.proprio, p["env_infos"]["proprio"])
        assert ep.proprio.shape == (5, 24)
        # The path's init_state_dict puts an env at its first frame, pixel for pixel.
        other = make_env("pen")
        other.reset(0)
        other.set_init_state_dict(ep.init_state_dict)
        np.testing.assert_array_equal(other.render("vil_camera"), ep.frames[0])
    # The frames feed the embedding path `evalkit run demos_path=...` uses.
    import evalkit
    from evalkit.external_demos import external_embeddings

    backbone = evalkit.create_backbone("tiny_test")
    embs = external_embeddings(backbone, demos.head(2))
    assert [e.shape for e in embs] == [(5, backbone.embed_dim)] * 2
    # The file itself may be named; the relocate task looks for relocate-v0.pickle.
    assert len(SUITE.load_external_demos(path, "pen", "vil_camera").episodes) == 2
    with pytest.raises(EvalkitError, match="relocate-v0.pickle"):
        SUITE.load_external_demos(tmp_path, "relocate", "vil_camera")
    with pytest.raises(EvalkitError, match="vil_camera"):
        SUITE.load_external_demos(tmp_path, "pen", "fixed")


def test_cortexbench_pickle_bad_layout(tmp_path: Path) -> None:
    T = 3
    good = {"images": np.zeros((T, 8, 8, 3), np.uint8), "actions": np.zeros((T, 30), np.float32),
            "rewards": np.zeros(T), "env_infos": {"proprio": np.zeros((T, 30), np.float32)},
            "init_state_dict": {"qpos": np.zeros(36), "qvel": np.zeros(36), "obj_pos": np.zeros(3),
                                "target_pos": np.zeros(3)}}
    cases = [
        ({k: v for k, v in good.items() if k != "init_state_dict"}, "lacks init_state_dict"),
        ({**good, "env_infos": {"proprio": np.zeros((T, 24), np.float32)}}, r"proprio has shape \(3, 24\)"),
        ({**good, "actions": np.zeros((T + 1, 30), np.float32)}, "4 actions"),
        ({**good, "init_state_dict": {"qpos": np.zeros(36)}}, "init_state_dict lacks qvel"),
        ({**good, "env_infos": {}}, "no env_infos"),
    ]
    for i, (p, match) in enumerate(cases):
        folder = tmp_path / str(i)
        folder.mkdir()
        with open(folder / "relocate-v0.pickle", "wb") as f:
            pickle.dump([p], f)
        with pytest.raises(EvalkitError, match=match):
            SUITE.load_external_demos(folder, "relocate", "vil_camera")
    with open(tmp_path / "relocate.pickle", "wb") as f:
        pickle.dump([good, good], f)
    demos = SUITE.load_external_demos(tmp_path, "relocate", "vil_camera")
    assert len(demos.episodes) == 2 and demos.episodes[0].proprio.shape == (T, 30)


# --- long tests ------------------------------------------------------------------------------
@needs_adroit
@pytest.mark.sim
@pytest.mark.slow
def test_relocate_expert_success_rate() -> None:
    """The issue's bar for relocate: >= 80% of demo seeds (slow: -m slow)."""
    from evalkit.demos import DEMO_SEED_BASE

    env = SUITE.make_env("relocate", None)
    expert = SUITE.make_expert("relocate")
    wins = 0
    for i in range(20):
        env.reset(DEMO_SEED_BASE + i)
        expert.reset(env)
        wins += SUITE.episode_metrics([env.step(expert.act(env)) for _ in range(200)], task="relocate")["success"]
    assert wins / 20 >= 0.8, f"relocate expert success {wins}/20"


@needs_adroit
@pytest.mark.sim
@pytest.mark.slow
def test_pen_expert_one_episode() -> None:
    """The pen planner solves a demo seed that needs a 123 degree rotation (slow: about a minute)."""
    from evalkit.demos import DEMO_SEED_BASE

    env = SUITE.make_env("pen", None)
    expert = SUITE.make_expert("pen")
    env.reset(DEMO_SEED_BASE + 0)
    expert.reset(env)
    steps = [env.step(expert.act(env)) for _ in range(100)]
    m = SUITE.episode_metrics(steps, task="pen")
    assert m["success"] == 1.0, f"pen expert: {m['goal_steps']:.0f} goal steps on demo seed 0"
    expert.close()
