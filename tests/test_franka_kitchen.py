"""Franka Kitchen suite: names, success rule, goal mapping, reset, cameras, states, R3M pickles."""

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
from evalkit.envs.mujoco_state import forward_keeping_warmstart
from evalkit.errors import EvalkitError, UnknownNameError
from evalkit.render import RenderSettings

SUITE = make_suite("franka_kitchen")
SIZE = 64

needs_kitchen = pytest.mark.skipif(
    importlib.util.find_spec("gymnasium_robotics") is None,
    reason="gymnasium-robotics not installed: pip install 'evalkit[kitchen]'",
)


@pytest.fixture
def make_env(suite_env, gl_backend: str):
    return lambda task, render=True: suite_env(
        SUITE, task, RenderSettings(width=SIZE, height=SIZE, backend=gl_backend) if render else None)


# --- no simulator needed -------------------------------------------------------------------
def test_module_imports_no_simulator() -> None:
    code = (
        "import sys, evalkit.envs as e; s = e.make_suite('franka_kitchen'); s.describe(); "
        "s.task_spec('knob1_on'); "
        "assert 'mujoco' not in sys.modules and 'gymnasium_robotics' not in sys.modules"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_names_and_spec() -> None:
    assert SUITE.tasks == ("knob1_on", "light_on", "sdoor_open", "ldoor_open", "micro_open")
    assert SUITE.default_camera == "left_cap2" and {"left_cap2", "right_cap2"} <= set(SUITE.cameras)
    spec = SUITE.task_spec("light_on")
    assert (spec.horizon, spec.action_dim, spec.proprio_dim) == (50, 9, 9)
    with pytest.raises(UnknownNameError):
        SUITE.task_spec("rdoor_open")
    with pytest.raises(UnknownNameError):
        SUITE.check_camera("top_cap2")


@pytest.mark.parametrize("n_solved, success", [(0, 0.0), (5, 0.0), (6, 1.0), (50, 1.0)])
def test_episode_metrics_more_than_five(n_solved: int, success: float) -> None:
    steps = [StepResult(0.0, i < n_solved) for i in range(50)]
    m = SUITE.episode_metrics(steps, task="light_on")
    assert m == {"success": success, "solved_steps": float(n_solved)}
    assert SUITE.keep_demo(m) == (success > 0)


# --- simulator tests -----------------------------------------------------------------------
@needs_kitchen
@pytest.mark.sim
def test_versions_tag_and_control_step(make_env) -> None:
    v = SUITE.versions()
    tag = SUITE.benchmark_tag()
    assert v["gymnasium-robotics"] in tag and v["mujoco"] in tag and "kitchen" in tag
    env = make_env("light_on", render=False)
    assert env.dt == pytest.approx(0.08)  # frame_skip 40 x 0.002 s, as the original
    assert env.action_scale == pytest.approx(2 * np.pi)  # the original vel_range +-4 pi / 2
    env.reset(0)
    t0, q0 = env.data.time, env.data.qpos[:9].copy()
    env.step(np.zeros(9))
    assert env.data.time - t0 == pytest.approx(0.08)
    # The servo target of an action is q + 2 pi a dt (clipped to pos_bound).
    a = np.full(9, 0.01)
    q = env.data.qpos[:9].copy()
    env.step(a)
    np.testing.assert_allclose(env.data.ctrl[:7], q[:7] + 2 * np.pi * 0.01 * 0.08, atol=1e-9)
    assert not np.allclose(env.data.qpos[:7], q0[:7])


@needs_kitchen
@pytest.mark.sim
def test_added_cameras_at_original_poses(make_env) -> None:
    """left_cap2 / right_cap2 at the original world positions; both models share the frame."""
    env = make_env("knob1_on", render=False)
    m, d = env.model, env.data
    robot_base = m.body(int(m.body("panda0_link0").parentid[0]))
    np.testing.assert_allclose(m.body_pos[robot_base.id], (0.0, 0.0, 1.8))  # as the original
    np.testing.assert_allclose(m.body("desk").pos, (-0.1, 0.75, 0.0))
    np.testing.assert_allclose(m.body("microwave").pos, (-0.75, -0.025, 1.6))
    for name, pos, target in (("left_cap2", (-1.4, -1.0, 1.8), "knob 1"),
                              ("right_cap2", (1.3, -0.7, 3.4), "microwave")):
        cam = m.camera(name)
        np.testing.assert_allclose(m.cam_pos[cam.id], pos)
        assert m.body(m.cam_targetbodyid[cam.id]).name == target
    env.reset(4)
    # Target-body cameras look at their body: it projects onto the optical axis (-z of the camera).
    for name, body in (("left_cap2", "knob 1"), ("right_cap2", "microwave")):
        cam = m.camera(name)
        view = d.xpos[m.body(body).id] - d.cam_xpos[cam.id]
        axis = -d.cam_xmat[cam.id].reshape(3, 3)[:, 2]
        assert np.dot(view, axis) / np.linalg.norm(view) > 0.999, name
    assert {"left_cap", "right_cap"} <= {m.camera(i).name for i in range(m.ncam)}


@needs_kitchen
@pytest.mark.sim
def test_goal_mapping(make_env) -> None:
    """Each task's goal joint is the original's physical object, with the original goal."""
    expected = {  # task: (joint, body it moves, goal, range)
        "knob1_on": ("knob_Joint_1", "knob 1", -1.57, (-1.57, 0.0)),
        "light_on": ("light_switch", "lightswitchroot", -0.7, (-0.7, 0.0)),
        "sdoor_open": ("slide_cabinet", "slidelink", 0.44, (0.0, 0.44)),
        "ldoor_open": ("left_hinge_cabinet", "hingeleftdoor", -1.25, (-1.57, 0.0)),
        "micro_open": ("microwave", "microdoorroot", -1.25, (-2.094, 0.0)),
    }
    for task, (joint, body, goal, rng) in expected.items():
        env = make_env(task, render=False)
        m = env.model
        j = m.joint(joint)
        assert env.goal_joint == joint
        assert m.body(m.jnt_bodyid[j.id]).name == body
        np.testing.assert_allclose(m.jnt_range[j.id], rng, atol=1e-6)
        env.reset(0)
        errs = env.goal_errors()
        assert errs.shape == (9,)
        # Only the task's joint is away from its goal at the start.
        idx = int(np.argmax(np.abs(errs)))
        assert abs(errs[idx]) == pytest.approx(abs(goal), abs=1e-3)
    # left_cap2 looks at knob 1, the task knob of knob1_on.
    env = make_env("knob1_on", render=False)
    cam = env.model.camera("left_cap2")
    assert env.model.body(env.model.cam_targetbodyid[cam.id]).name == "knob 1"
    cam = env.model.camera("right_cap2")
    assert env.model.body(env.model.cam_targetbodyid[cam.id]).name == "microwave"


def _set_goal_joint(env, value: float) -> None:
    m = env.model
    env.data.qpos[m.jnt_qposadr[m.joint(env.goal_joint).id]] = value
    forward_keeping_warmstart(env.model, env.data)


@needs_kitchen
@pytest.mark.sim
def test_success_rule_on_hand_set_states(make_env) -> None:
    env = make_env("micro_open", render=False)
    env.reset(3)
    start = env.get_state()
    rng = 2.094
    _set_goal_joint(env, -1.25 + 0.149 * rng)
    assert env.is_solved()
    _set_goal_joint(env, -1.25 + 0.151 * rng)
    assert not env.is_solved()
    # Another object away from its start by more than 0.15 x its range: not solved.
    _set_goal_joint(env, -1.25)
    m = env.model
    env.data.qpos[m.jnt_qposadr[m.joint("slide_cabinet").id]] = 0.2
    forward_keeping_warmstart(env.model, env.data)
    assert not env.is_solved()

    def episode(n_solved: int) -> dict[str, float]:
        steps = []
        for t in range(50):
            env.set_state(start)
            if t < n_solved:
                _set_goal_joint(env, -1.25)
            steps.append(StepResult(0.0, env.is_solved()))
        return SUITE.episode_metrics(steps, task=env.task)

    assert episode(5)["success"] == 0.0
    assert episode(6)["success"] == 1.0


@needs_kitchen
@pytest.mark.sim
def test_reset_deterministic_and_noise_bounds(make_env) -> None:
    env = make_env("sdoor_open")
    np.random.seed(1)
    env.reset(5)
    state, frame, shift = env.get_state(), env.render("left_cap2"), env.desk_shift.copy()
    env.step(np.ones(9))
    env.reset(6)
    other_state, other_frame = env.get_state(), env.render("left_cap2")
    np.random.seed(2)  # the global RNG must not matter
    env.reset(5)
    np.testing.assert_array_equal(env.get_state(), state)
    np.testing.assert_array_equal(env.render("left_cap2"), frame)
    fresh = make_env("sdoor_open")
    fresh.reset(9)
    fresh.reset(5)
    np.testing.assert_array_equal(fresh.get_state(), state)
    np.testing.assert_array_equal(fresh.render("left_cap2"), frame)
    assert not np.array_equal(other_state, state) and not np.array_equal(other_frame, frame)
    # Noise bounds: robot joints within +-2.5% of range of the original's start pose, desk within +-0.1.
    from evalkit.envs.franka_kitchen import ORIGINAL_START_QPOS, ORIGINAL_START_QVEL

    key = ORIGINAL_START_QPOS
    span = env.model.jnt_range[:9, 1] - env.model.jnt_range[:9, 0]
    for seed in range(8):
        env.reset(seed)
        assert np.all(np.abs(env.data.qpos[:9] - key) <= 0.025 * span + 1e-9)
        np.testing.assert_array_equal(env.data.qvel[:9], ORIGINAL_START_QVEL)
        assert np.all(env.data.qpos[7:9] > 0.035)  # the fingers start open, as the original's
        assert np.all(np.abs(env.desk_shift) <= 0.1) and env.data.ncon <= 4
    assert np.all(np.abs(shift) <= 0.1)


@needs_kitchen
@pytest.mark.sim
def test_frames_not_constant_and_cameras_differ(make_env) -> None:
    env = make_env("knob1_on")
    env.reset(0)
    frames = {}
    for camera in SUITE.cameras:
        f = env.render(camera)
        assert f.shape == (SIZE, SIZE, 3) and f.dtype == np.uint8
        assert f.max() != f.min() and f.mean() > 10, camera
        frames[camera] = f
    assert not np.array_equal(frames["left_cap2"], frames["right_cap2"])
    assert np.abs(frames["left_cap2"].astype(int) - frames["right_cap2"].astype(int)).mean() > 10


@needs_kitchen
@pytest.mark.sim
def test_rerender_and_resume_from_state(make_env) -> None:
    env = make_env("light_on")
    expert = SUITE.make_expert("light_on")
    seed = 11
    env.reset(seed)
    expert.reset(env)
    states, frames, actions = [], [], []
    for t in range(16):
        if t:
            actions.append(expert.act(env))
            env.step(actions[-1])
        states.append(env.get_state())
        frames.append({c: env.render(c) for c in ("left_cap2", "right_cap2")})
    assert not np.array_equal(frames[0]["right_cap2"], frames[-1]["right_cap2"]), "nothing moved"
    env.reset(seed + 1)
    env.step(np.ones(9))
    env.reset(seed)
    for t, (state, live) in enumerate(zip(states, frames)):
        env.set_state(state)
        np.testing.assert_array_equal(env.get_state(), state)
        for camera, frame in live.items():
            np.testing.assert_array_equal(env.render(camera), frame, err_msg=f"step {t} {camera}")
    env.set_state(states[5])
    for t in range(5, 15):
        env.step(actions[t])
        np.testing.assert_array_equal(env.get_state(), states[t + 1], err_msg=f"step {t + 1}")


@needs_kitchen
@pytest.mark.sim
def test_envs_sharing_the_model_keep_their_own_desk(make_env) -> None:
    """Two envs of one process share the kitchen MjModel; stepped and rendered in turns, each
    gives the same states, observations and frames as an env run alone."""
    def episode(env, seed: int, t: int, actions: np.ndarray) -> tuple:
        if t == 0:
            env.reset(seed)
        else:
            env.step(actions[t - 1])
        return env.get_state(), env.observation(), env.render("left_cap2")

    actions = np.random.default_rng(0).uniform(-1, 1, size=(6, 9))
    a, b = make_env("light_on"), make_env("light_on")
    assert a.model is b.model, "kitchen envs of a process share one model"
    together = {3: [], 4: []}
    for t in range(7):
        for env, seed in ((a, 3), (b, 4)):
            together[seed].append(episode(env, seed, t, actions))
    light = 42 + 3 * 4  # the light switch's offset from the end effector (observation layout)
    switch = {seed: together[seed][0][1][39:42] + together[seed][0][1][light:light + 3] for seed in (3, 4)}
    assert np.abs(switch[3] - switch[4]).min() > 1e-3, "the two desks coincide"
    for seed in (3, 4):
        alone = make_env("light_on")
        for t, (state, obs, frame) in enumerate(together[seed]):
            s, o, f = episode(alone, seed, t, actions)
            np.testing.assert_array_equal(s, state, err_msg=f"seed {seed} step {t}")
            np.testing.assert_array_equal(o, obs, err_msg=f"seed {seed} step {t}")
            np.testing.assert_array_equal(f, frame, err_msg=f"seed {seed} step {t}")


@needs_kitchen
@pytest.mark.sim
def test_observation_is_the_v3_envs_keys_read_in_the_shifted_kitchen(make_env) -> None:
    """The state observation: ``hand_jnt``, ``objs_jnt``, ``goal``, ``end_effector`` and one offset per
    observed site, as the original ``-v3`` envs' keys; the offsets carry this episode's desk shift."""
    from evalkit.envs.franka_kitchen_env import GOAL_JOINTS, OBSERVED_SITES

    env = make_env("sdoor_open", render=False)
    unshifted = {}
    for seed in (0, 1, 2):
        env.reset(seed)
        env.step(np.full(9, 0.05))  # off the reset: the robot moves, the sites stay with the desk
        m, d, obs = env.model, env.data, env.observation()
        assert obs.shape == (9 + 15 + 15 + 3 + 3 * len(OBSERVED_SITES),) and len(OBSERVED_SITES) == 10
        np.testing.assert_array_equal(obs[:9], d.qpos[:9])
        joints = [d.qpos[m.jnt_qposadr[m.joint(j).id]] for j in GOAL_JOINTS]
        np.testing.assert_array_equal(obs[9:18], joints)
        k = m.jnt_qposadr[m.joint("kettle").id]
        np.testing.assert_array_equal(obs[18:21], d.qpos[k:k + 3])
        assert np.abs(obs[21:24]).max() < 1e-3  # the kettle has not turned
        np.testing.assert_array_equal(obs[24:33], env.goal)
        assert obs[24 + 5] == 0.44  # slide_cabinet's goal
        np.testing.assert_array_equal(obs[39:42], d.site("end_effector").xpos)
        ee = obs[39:42]
        for i, site in enumerate(OBSERVED_SITES):
            np.testing.assert_allclose(obs[42 + 3 * i:45 + 3 * i], d.site(site).xpos - ee, atol=1e-12)
        light = obs[42 + 12:45 + 12] + ee  # the switch's world position, the desk's shift taken out:
        unshifted[seed] = light - env.desk_shift  # the same in every episode
        assert np.abs(env.desk_shift).max() > 0.01
    np.testing.assert_allclose(unshifted[1], unshifted[0], atol=1e-9)
    np.testing.assert_allclose(unshifted[2], unshifted[0], atol=1e-9)


@needs_kitchen
@pytest.mark.sim
def test_proprio_and_errors(make_env) -> None:
    env = make_env("light_on", render=False)
    with pytest.raises(EvalkitError):
        env.step(np.zeros(9))
    env.reset(0)
    p = env.proprio()
    assert p.shape == (9,) and p.dtype == np.float32
    np.testing.assert_array_equal(p, env.data.qpos[:9].astype(np.float32))
    with pytest.raises(EvalkitError, match="without render settings"):
        env.render("left_cap2")
    with pytest.raises(EvalkitError):
        env.step(np.zeros(8))
    with pytest.raises(EvalkitError):
        env.set_state(np.zeros(3))


# --- R3M demo pickles ----------------------------------------------------------------------
def _write_r3m_pickle(root: Path, camera: str, name: str, n_paths: int = 3, T: int = 6) -> Path:
    rng = np.random.default_rng(0)
    paths = [{
        "observations": rng.normal(size=(T, 30)).astype(np.float32),
        "actions": rng.uniform(-1, 1, size=(T, 9)).astype(np.float32),
        "rewards": np.zeros(T, np.float32),
        "images": rng.integers(0, 255, size=(T, 32, 32, 3), dtype=np.uint8),
    } for _ in range(n_paths)]
    (root / camera).mkdir(parents=True, exist_ok=True)
    path = root / camera / f"{name}.pickle"
    with open(path, "wb") as f:
        pickle.dump(paths, f)
    return path


def test_r3m_pickle_loader_and_training(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import evalkit
    from evalkit.config import TrainConfig
    from evalkit.external_demos import external_embeddings
    from evalkit.fileio import sha256_file
    from evalkit.policies.bc import BCPolicy, BCPolicyConfig
    from evalkit.train import BCDataset, train_bc

    monkeypatch.setenv("EVALKIT_HOME", str(tmp_path / "home"))
    path = _write_r3m_pickle(tmp_path / "data", "left_cap2", "kitchen_knob1_on-v3")
    demos = SUITE.load_external_demos(tmp_path / "data", "knob1_on", "left_cap2")
    assert len(demos.episodes) == 3 and demos.sha256 == sha256_file(path)
    ep = demos.episodes[0]
    with open(path, "rb") as f:
        raw = pickle.load(f)
    np.testing.assert_array_equal(ep.proprio, raw[0]["observations"][:, :9])
    np.testing.assert_array_equal(ep.actions, raw[0]["actions"])
    np.testing.assert_array_equal(ep.frames, raw[0]["images"])
    assert demos.head(2).summary()["n"] == 2
    with pytest.raises(EvalkitError):
        demos.head(4)
    with pytest.raises(EvalkitError):
        SUITE.load_external_demos(tmp_path / "data", "light_on", "left_cap2")

    backbone = evalkit.create_backbone("tiny_test")
    embs = external_embeddings(backbone, demos)
    assert len(embs) == 3 and embs[0].shape == (6, backbone.embed_dim)
    np.testing.assert_array_equal(external_embeddings(backbone, demos)[1], embs[1])  # from the cache
    data = BCDataset.from_episodes(embs, [e.proprio for e in demos.episodes], [e.actions for e in demos.episodes])
    policy = BCPolicy(backbone.embed_dim, 9, 9, BCPolicyConfig(hidden=[16, 16], activation="tanh"))
    out = train_bc(policy, data, TrainConfig(unit="step", length=5, batch_size=4, sampling="replacement",
                                             eval_every=0, eval_at_end=False),
                   0, lambda point: None, device="cpu", progress=False)
    # R3M's loop: whole epochs of floor(18 / 4) = 4 minibatches until the step count passes 5
    assert out["optimizer_steps"] == 8 and out["epochs"] == 2 and np.isfinite(out["losses"][-1])


def test_r3m_pickle_bad_layout(tmp_path: Path) -> None:
    (tmp_path / "right_cap2").mkdir()
    with open(tmp_path / "right_cap2" / "light_on.pickle", "wb") as f:
        pickle.dump([{"observations": np.zeros((2, 9)), "actions": np.zeros((2, 9))}], f)
    with pytest.raises(EvalkitError, match="lacks images"):
        SUITE.load_external_demos(tmp_path, "light_on", "right_cap2")


def test_png_writer_roundtrip(tmp_path: Path) -> None:
    """scripts/kitchen_pngs.py writes PNGs any decoder reads back exactly."""
    spec = importlib.util.spec_from_file_location("kitchen_pngs", Path(__file__).parents[1] / "scripts" / "kitchen_pngs.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    img = np.random.default_rng(0).integers(0, 255, size=(7, 5, 3), dtype=np.uint8)
    mod.write_png(tmp_path / "x.png", img)
    matplotlib_image = pytest.importorskip("matplotlib.image")
    back = matplotlib_image.imread(tmp_path / "x.png")
    np.testing.assert_array_equal(np.round(back[..., :3] * 255).astype(np.uint8), img)


@needs_kitchen
@pytest.mark.sim
@pytest.mark.slow
@pytest.mark.parametrize("task", SUITE.tasks)
def test_expert_success_rate(task: str) -> None:
    """The experts' bars on the first 20 demo seeds (slow: -m slow).

    Every task: >= 90%, except ldoor_open, which keeps the benchmark's definition and the
    expert's measured rate (71-76%, README): in about a fifth of its resets no arm configuration
    reaches behind the door's handle bar (:func:`hook_reach_error`). Its bars are >= 90% over
    the resets in reach and >= 70% overall.
    """
    from evalkit.demos import DEMO_SEED_BASE
    from evalkit.policies.experts.franka_kitchen import REACH_TOLERANCE, hook_reach_error

    env = SUITE.make_env(task, render=None)
    wins, in_reach, wins_in_reach = 0, 0, 0
    for i in range(20):
        env.reset(DEMO_SEED_BASE + i)
        reachable = task != "ldoor_open" or hook_reach_error(env) < REACH_TOLERANCE
        expert = SUITE.make_expert(task)
        expert.reset(env)
        win = SUITE.episode_metrics([env.step(expert.act(env)) for _ in range(50)], task=task)["success"]
        wins += win
        in_reach += reachable
        wins_in_reach += win if reachable else 0
    if task == "ldoor_open":
        assert wins_in_reach / in_reach >= 0.9, f"{task}: {wins_in_reach}/{in_reach} of the resets in reach"
        assert wins / 20 >= 0.7, f"{task}: expert success {wins}/20"
    else:
        assert wins / 20 >= 0.9, f"{task}: expert success {wins}/20"


@pytest.mark.sim
def test_run_without_camera_evaluates_both_protocol_cameras(tmp_path: Path, gl_backend: str) -> None:
    """R3M evaluates left_cap2 and right_cap2: a run without camera= writes a record for each."""
    from sweep_helpers import load, records, run_evalkit

    for camera in ("left_cap2", "right_cap2"):
        _write_r3m_pickle(tmp_path / "data", camera, "kitchen_knob1_on-v3")
    res = tmp_path / "res"
    out = run_evalkit("run", "backbone=tiny_test", "suite=franka_kitchen", "task=knob1_on", "protocol=quick",
                      f"demos_path={tmp_path / 'data'}", "protocol.demos=2", "protocol.eval.episodes=1",
                      "protocol.train.length=2", "protocol.train.eval_every=1",
                      "protocol.train.eval_offset=0", "protocol.train.batch_size=4", "protocol.eval.max_steps=20",
                      "render.width=64", "render.height=64", f"results_dir={res}", home=tmp_path / "home",
                      cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    cams = sorted(load(p)["cell"]["camera"] for p in records(res))
    assert cams == ["left_cap2", "right_cap2"]
    out = run_evalkit("run", "backbone=tiny_test", "suite=franka_kitchen", "task=knob1_on", "protocol=quick",
                      f"demos_path={tmp_path / 'data'}", "protocol.demos=2", "protocol.eval.episodes=1",
                      "protocol.train.length=2", "protocol.train.eval_every=1",
                      "protocol.train.eval_offset=0", "protocol.train.batch_size=4", "protocol.eval.max_steps=20",
                      "render.width=64", "render.height=64", "camera=right_cap2", f"results_dir={res}",
                      home=tmp_path / "home", cwd=tmp_path)
    assert out.returncode == 0 and "reused record" in out.stdout and "left_cap2" not in out.stdout, out.stdout


@needs_kitchen
@pytest.mark.sim
def test_ldoor_grasp_script_pushes_the_door_open_from_inside() -> None:
    """The left door's grasp script pulls the door by its handle only to its release angle, lets go,
    and the push from the inside does the rest (seed 12: a reset whose handle is in reach)."""
    from evalkit.policies.experts.franka_kitchen import KitchenScriptedExpert

    env = SUITE.make_env("ldoor_open", render=None)
    expert = KitchenScriptedExpert("ldoor_open", script="grasp")
    env.reset(12)
    expert.reset(env)
    qadr = env.model.jnt_qposadr[env.model.joint("left_hinge_cabinet").id]
    release = expert.ldoor["release"]
    let_go = next(i for i, ph in enumerate(expert._phases) if ph.gripper > 0 and ph.tip)  # opens after the pull
    steps, angle_when_open = [], None
    for _ in range(50):
        steps.append(env.step(expert.act(env)))
        if angle_when_open is None and expert._phase == let_go:
            angle_when_open = float(env.data.qpos[qadr])
    assert SUITE.episode_metrics(steps, task=env.task)["success"] == 1.0
    assert angle_when_open is not None and release - 0.25 < angle_when_open < release + 0.1
    assert float(env.data.qpos[qadr]) < -1.0145  # within 0.15 x range of the goal -1.25


@needs_kitchen
@pytest.mark.sim
@pytest.mark.parametrize("task, seed", [("ldoor_open", 6002), ("micro_open", 6000)])
def test_hook_script_pushes_the_handle_bar_from_behind(task: str, seed: int) -> None:
    """The hook scripts never open the gripper: the closed fingertips get in behind the handle's bar
    (between the bar and the door's face) before the door moves, and the push opens the door; the left
    door's hands over to the push from the inside after its release angle."""
    from evalkit.policies.experts.franka_kitchen import HOOK_DOORS, TIP, KitchenScriptedExpert

    env = SUITE.make_env(task, render=None)
    expert = KitchenScriptedExpert(task)
    assert expert.script == "hook"
    joint, site = HOOK_DOORS[task]
    m = env.model
    jid = m.joint(joint).id
    qadr, body = m.jnt_qposadr[jid], m.jnt_bodyid[jid]
    bar_y = -float(m.site(site).pos[1])  # the bar's axis, in front of the door (door frame: -y)

    def tip_in_front() -> float:
        """How far the fingertips are in front of the door (its frame's -y), now."""
        d = env.data
        ee = d.site("end_effector")
        tip = ee.xpos + TIP * ee.xmat.reshape(3, 3)[:, 2]
        return -float((d.xmat[body].reshape(3, 3).T @ (tip - d.xpos[body]))[1])

    env.reset(seed)
    expert.reset(env)
    steps, behind_when_moving = [], None
    for _ in range(50):
        action = expert.act(env)
        assert np.all(action[7:] == -1.0)  # closed throughout
        steps.append(env.step(action))
        if behind_when_moving is None and env.data.qpos[qadr] < -0.02:
            behind_when_moving = tip_in_front()
    assert behind_when_moving is not None and 0.03 < behind_when_moving < bar_y
    assert SUITE.episode_metrics(steps, task=env.task)["success"] == 1.0
    if "release" in expert.hook:
        inside = tip_in_front()
        assert expert._phase == len(expert._phases) - 1 and inside < 0.0  # pushing from behind the door


@needs_kitchen
@pytest.mark.sim
def test_planning_expert_repeats_the_variant_it_simulated() -> None:
    """Seed 6039: the knob script's defaults fail; the planning expert simulates variants from the
    start state until one succeeds (the fifth), restores that state, and its episode repeats the plan
    exactly."""
    from evalkit.policies.experts.franka_kitchen import KitchenPlanningExpert, KitchenScriptedExpert

    env = SUITE.make_env("knob1_on", render=None)
    env.reset(6039)
    script = KitchenScriptedExpert("knob1_on")
    script.reset(env)
    default = SUITE.episode_metrics([env.step(script.act(env)) for _ in range(50)], task=env.task)
    assert default["success"] == 0.0

    env.reset(6039)
    start = env.get_state()
    expert = SUITE.make_expert("knob1_on")
    assert isinstance(expert, KitchenPlanningExpert)
    expert.reset(env)
    np.testing.assert_array_equal(env.get_state(), start)  # planning leaves the start state as it was
    assert expert.chosen == 4 and expert.planned_solved_steps > 5
    metrics = SUITE.episode_metrics([env.step(expert.act(env)) for _ in range(50)], task=env.task)
    assert metrics["success"] == 1.0 and metrics["solved_steps"] == expert.planned_solved_steps


@needs_kitchen
@pytest.mark.sim
def test_planning_expert_refines_the_closest_variant() -> None:
    """Seed 7106 (left door): every listed variant fails, the closest comes near the goal, and a
    perturbed copy of it succeeds; the plan is within the refinement ranges, the same on a second
    planning of the same start state, and the episode repeats it. Seed 7016 (the fingers cannot get
    behind the bar): no variant comes near the goal, so nothing is refined."""
    from evalkit.policies.experts.franka_kitchen import (N_VARIANTS, KitchenPlanningExpert, refine_ranges)

    env = SUITE.make_env("ldoor_open", render=None)
    env.reset(7106)
    start = env.get_state()
    listed = KitchenPlanningExpert("ldoor_open", n_refine=0)
    listed.reset(env)
    assert listed.refined is None and listed.planned_solved_steps <= 5
    expert = KitchenPlanningExpert("ldoor_open")
    expert.reset(env)
    np.testing.assert_array_equal(env.get_state(), start)
    assert expert.refined is not None and expert.chosen == listed.chosen and expert.planned_solved_steps > 5
    ranges = refine_ranges("ldoor_open", expert.plan["script"])
    changed = {k for k, v in expert.plan.items() if expert.variants[expert.chosen].get(k) != v}
    assert changed and changed <= set(ranges)
    assert all(ranges[k][0] <= expert.plan[k] <= ranges[k][1] for k in changed)
    plan = dict(expert.plan)
    expert.reset(env)
    assert expert.plan == plan
    metrics = SUITE.episode_metrics([env.step(expert.act(env)) for _ in range(50)], task=env.task)
    assert metrics["success"] == 1.0 and metrics["solved_steps"] == expert.planned_solved_steps

    env.reset(7016)
    steps = 0
    step = env.step

    def counting_step(action: np.ndarray):
        nonlocal steps
        steps += 1
        return step(action)

    env.step = counting_step  # type: ignore[method-assign]
    expert.reset(env)
    assert expert.refined is None and expert.planned_solved_steps == 0
    assert steps == 50 * sum(N_VARIANTS["ldoor_open"].values())  # the listed variants only


def test_script_variants_are_fixed_and_within_their_ranges() -> None:
    """Each script's defaults first, then its HOOK_VARIANTS (hook) or draws from its VARIANT_RANGES, the
    same list on every call."""
    from evalkit.policies.experts.franka_kitchen import (HOOK_DEFAULTS, HOOK_RANGES, HOOK_VARIANTS, N_VARIANTS,
                                                         SCRIPTS, VARIANT_RANGES, script_variants)

    for task, counts in N_VARIANTS.items():
        assert set(counts) <= set(SCRIPTS[task])
        variants = script_variants(task)
        assert len(variants) == sum(counts.values()) and variants == script_variants(task)
        assert script_variants(task, 1) == [{"script": next(iter(counts))}]
        i = 0
        for script, count in counts.items():
            ranges = VARIANT_RANGES.get(task, {}).get(script, {})
            assert variants[i] == {"script": script}
            if script == "hook":
                assert variants[i + 1:i + count] == [{"script": "hook", **kw} for kw in HOOK_VARIANTS[task]]
                assert all(set(kw) <= set(HOOK_DEFAULTS[task]) for kw in HOOK_VARIANTS[task])
                i += count
                continue
            for kw in variants[i + 1:i + count]:
                assert kw.pop("script") == script and set(kw) == set(ranges)
                assert all(ranges[k][0] <= v <= ranges[k][1] for k, v in kw.items())
            i += count
    for task, ranges in HOOK_RANGES.items():  # the hook searches' ranges hold what they found
        for kw in [HOOK_DEFAULTS[task], *HOOK_VARIANTS[task]]:
            assert all(ranges[k][0] <= v <= ranges[k][1] for k, v in kw.items() if k in ranges)
    assert script_variants("light_on") == [{"script": "sweep"}]
    with pytest.raises(EvalkitError, match="at least 1"):
        script_variants("light_on", 0)
    with pytest.raises(UnknownNameError):
        script_variants("kettle_lift")
    from evalkit.policies.experts.franka_kitchen import KitchenScriptedExpert

    with pytest.raises(UnknownNameError, match="script"):
        KitchenScriptedExpert("knob1_on", script="hook")


@needs_kitchen
@pytest.mark.sim
def test_hook_reach_error_tells_resets_in_reach_from_the_others() -> None:
    """The README's reach measure: on seed 7106 the fingertips can get behind the left door's bar (the
    expert succeeds there), on 7016 (desk shifted left and away) no arm configuration brings them
    within 3 cm of it; the microwave's bar is in reach. The env's state is left as it was."""
    from evalkit.policies.experts.franka_kitchen import REACH_TOLERANCE, hook_reach_error

    env = SUITE.make_env("ldoor_open", render=None)
    env.reset(7106)
    start = env.get_state()
    assert hook_reach_error(env) < REACH_TOLERANCE
    np.testing.assert_array_equal(env.get_state(), start)
    env.reset(7016)
    assert hook_reach_error(env) > 0.03
    micro = SUITE.make_env("micro_open", render=None)
    micro.reset(7000)
    assert hook_reach_error(micro, "micro_open") < REACH_TOLERANCE
