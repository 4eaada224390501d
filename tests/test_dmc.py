"""DeepMind Control suite: names, score rule, reset, cameras, states, the planner's reward, CortexBench pickles."""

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

SUITE = make_suite("dmc")
SIZE = 64

needs_dmc = pytest.mark.skipif(importlib.util.find_spec("dm_control") is None,
                               reason="dm_control not installed: pip install 'evalkit[dmc]'")


@pytest.fixture
def make_env(suite_env, gl_backend: str):
    return lambda task, render=True: suite_env(
        SUITE, task, RenderSettings(width=SIZE, height=SIZE, backend=gl_backend) if render else None)


# --- no simulator needed -------------------------------------------------------------------
def test_module_imports_no_simulator() -> None:
    code = ("import sys, evalkit.envs as e; s = e.make_suite('dmc'); s.describe(); s.task_spec('walker_walk'); "
            "assert 'mujoco' not in sys.modules and 'dm_control' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_names_and_spec() -> None:
    assert SUITE.tasks == ("walker_stand", "walker_walk", "reacher_easy", "cheetah_run", "finger_spin")
    assert SUITE.default_camera == "camera0" and SUITE.primary_metric == "score"
    dims = {t: SUITE.task_spec(t).action_dim for t in SUITE.tasks}
    assert dims == {"walker_stand": 6, "walker_walk": 6, "reacher_easy": 2, "cheetah_run": 6, "finger_spin": 2}
    spec = SUITE.task_spec("finger_spin")
    assert (spec.horizon, spec.proprio_dim, spec.action_low, spec.action_high) == (1000, 0, -1.0, 1.0)
    assert SUITE.describe()["dm_control"]["cheetah_run"]["cortexbench_id"] == "dmc_cheetah_run-v1"
    with pytest.raises(UnknownNameError):
        SUITE.task_spec("walker_run")
    with pytest.raises(UnknownNameError):
        SUITE.check_camera("side")


def test_score_is_return_over_ten() -> None:
    m = SUITE.episode_metrics([StepResult(0.5, False)] * 1000, task="walker_stand")
    assert m == {"score": pytest.approx(50.0), "return": pytest.approx(500.0)}
    rewards = np.linspace(0.0, 1.0, 1000)
    m = SUITE.episode_metrics([StepResult(float(r), False) for r in rewards], task="walker_stand")
    assert m["return"] == pytest.approx(rewards.sum()) and m["score"] == pytest.approx(rewards.sum() / 10)
    assert SUITE.episode_metrics([StepResult(1.0, False)] * 1000, task="walker_stand")["score"] == pytest.approx(100.0)
    assert SUITE.keep_demo({"score": 0.0, "return": 0.0})  # every expert episode is kept
    with pytest.raises(EvalkitError):
        SUITE.episode_metrics([], task="walker_stand")


def test_planner_matrices() -> None:
    from evalkit.policies.experts.dmc import filter_matrices, interpolation_matrix

    w = interpolation_matrix(10, 4)
    np.testing.assert_allclose(w.sum(axis=1), 1.0)
    knots = np.array([0.0, 3.0, -3.0, 6.0])
    np.testing.assert_allclose(w @ knots, np.interp(np.arange(10), np.linspace(0, 9, 4), knots))
    f, g = filter_matrices(7, 0.3)
    u, prev = np.random.default_rng(0).normal(size=7), 0.8
    a, ref = f @ u + g * prev, []
    for x in u:
        prev = prev + 0.3 * (x - prev)
        ref.append(prev)
    np.testing.assert_allclose(a, ref)


def test_planner_iterations_config() -> None:
    from evalkit.policies.experts.dmc import PLANNERS, DMCPlannerExpert, PlannerConfig

    with pytest.raises(EvalkitError):
        PlannerConfig(iterations=0)
    # One round keeps the expert's name (and so its demo files); more rounds are named.
    assert not DMCPlannerExpert("walker_walk").name.endswith("-i1")
    assert DMCPlannerExpert("reacher_easy", PlannerConfig(iterations=3)).name.endswith("-i3")
    assert PLANNERS["finger_spin"].knots == PLANNERS["finger_spin"].horizon  # a knot per control step


# --- simulator tests -----------------------------------------------------------------------
@needs_dmc
@pytest.mark.sim
def test_versions_and_control_steps(make_env) -> None:
    v = SUITE.versions()
    tag = SUITE.benchmark_tag()
    assert v["dm-control"] in tag and v["mujoco"] in tag and "repeat1-len1000" in tag
    steps = {t: make_env(t, render=False).control_timestep for t in ("walker_walk", "cheetah_run", "reacher_easy",
                                                                      "finger_spin")}
    assert steps == pytest.approx({"walker_walk": 0.025, "cheetah_run": 0.01, "reacher_easy": 0.02,
                                   "finger_spin": 0.02})


@needs_dmc
@pytest.mark.sim
@pytest.mark.parametrize("task", SUITE.tasks)
def test_frames_not_constant_and_cameras_differ(make_env, task: str) -> None:
    env = make_env(task)
    env.reset(0)
    f0, f1 = env.render("camera0"), env.render("camera1")
    assert f0.shape == (SIZE, SIZE, 3) and f0.dtype == np.uint8
    assert f0.std() > 5 and f1.std() > 5
    assert not np.array_equal(f0, f1)
    # Camera 0 is the model's camera 0, rendered upright by MuJoCo's Renderer.
    np.testing.assert_array_equal(f0, env._frames.render(env.data, 0))
    assert env.proprio().shape == (0,)


@needs_dmc
@pytest.mark.sim
def test_camera0_upright(make_env) -> None:
    """The walker's side camera sees the floor (the grid) in the bottom half of the frame."""
    env = make_env("walker_stand")
    env.reset(0)
    f = env.render("camera0").astype(np.float64)
    sky, floor = f[: SIZE // 4], f[-SIZE // 4:]
    assert not np.allclose(sky.mean(axis=(0, 1)), floor.mean(axis=(0, 1)), atol=5)
    # The dm_control skybox is blue-ish on top; the walker's floor grid is darker below it.
    assert sky[..., 2].mean() > sky[..., 0].mean()


@needs_dmc
@pytest.mark.sim
@pytest.mark.parametrize("task", SUITE.tasks)
def test_reset_deterministic(make_env, task: str) -> None:
    env = make_env(task, render=False)
    env.reset(11)
    s = env.get_state()
    for _ in range(5):
        env.step(np.ones(env.spec.action_dim))
    env.reset(11)
    np.testing.assert_array_equal(env.get_state(), s)
    other = make_env(task, render=False)
    other.reset(11)
    np.testing.assert_array_equal(other.get_state(), s)
    other.reset(12)
    assert not np.array_equal(other.get_state(), s)


@needs_dmc
@pytest.mark.sim
@pytest.mark.parametrize("task", ["walker_walk", "reacher_easy", "finger_spin"])
def test_rerender_and_resume_from_state(make_env, task: str) -> None:
    env = make_env(task)
    rng = np.random.default_rng(0)
    env.reset(5)
    states, frames, actions, rewards = [], [], [], []
    for _ in range(12):
        states.append(env.get_state())
        frames.append(env.render("camera0"))
        actions.append(rng.uniform(-1, 1, env.spec.action_dim))
        rewards.append(env.step(actions[-1]).reward)
    end = env.get_state()
    other = make_env(task)
    other.reset(5)
    for s, f in zip(states, frames):
        other.set_state(s)
        np.testing.assert_array_equal(other.get_state(), s)
        np.testing.assert_array_equal(other.render("camera0"), f)
    other.set_state(states[6])
    resumed = [other.step(a).reward for a in actions[6:]]
    np.testing.assert_array_equal(other.get_state(), end)
    assert resumed == rewards[6:]
    with pytest.raises(EvalkitError):
        other.set_state(states[0][:-1])


def _hand_set(env, task: str) -> None:
    """Put the env in a state where the reward varies over the next steps."""
    import mujoco

    m, d = env.model, env.data
    if task == "walker_walk":
        d.qvel[m.joint("rootx").dofadr[0]] = 2.0
    elif task == "cheetah_run":
        d.qvel[m.joint("rootx").dofadr[0]] = 6.0
    elif task == "finger_spin":
        d.qvel[m.joint("hinge").dofadr[0]] = -30.0
    elif task == "reacher_easy":
        mujoco.mj_forward(m, d)
        m.geom_pos[m.geom("target").id][:2] = d.geom_xpos[m.geom("finger").id][:2]
        d.qvel[m.joint("shoulder").dofadr[0]] = 4.0  # the finger leaves the target
    mujoco.mj_forward(m, d)


@needs_dmc
@pytest.mark.sim
@pytest.mark.parametrize("task", SUITE.tasks)
def test_planner_reward_matches_dm_control(make_env, task: str) -> None:
    """The expert's reward, recomputed from rolled-out states, equals dm_control's step by step."""
    from evalkit.policies.experts.dmc import SPIN_SHAPING_CAP, DMCPlannerExpert

    env = make_env(task, render=False)
    env.reset(3)
    _hand_set(env, task)
    expert = DMCPlannerExpert(task)
    expert.reset(env)
    actions = np.random.default_rng(1).uniform(-1, 1, (2, 40, env.spec.action_dim))
    actions[1] = 0.0
    before = env.get_state()
    predicted, shaping = expert.rollout_rewards(env, actions)
    np.testing.assert_array_equal(env.get_state(), before)  # the rollout leaves the env alone
    for b in range(2):
        env.set_state(before)
        dm = []
        for t in range(40):
            env.step(actions[b, t])
            dm.append(env.dm_env.task.get_reward(env.physics))
            if task == "reacher_easy":
                assert -shaping[b, t] == pytest.approx(env.physics.finger_to_target_dist(), abs=1e-9)
            if task == "cheetah_run":
                assert shaping[b, t] == pytest.approx(env.physics.speed() / 10, abs=1e-9)
            if task == "finger_spin":
                assert shaping[b, t] == pytest.approx(np.clip(-env.physics.hinge_velocity() / 15, -1, SPIN_SHAPING_CAP), abs=1e-9)
        np.testing.assert_allclose(predicted[b], dm, atol=1e-9, rtol=0)
    assert np.ptp(predicted) > 0.05, f"{task}: the hand-set start should make the reward vary"
    expert.close()


@needs_dmc
@pytest.mark.sim
def test_expert_smooth_and_deterministic(make_env) -> None:
    from evalkit.policies.experts.dmc import DMCPlannerExpert

    runs = []
    for _ in range(2):
        env = make_env("reacher_easy", render=False)
        env.reset(1_000_000)
        expert = DMCPlannerExpert("reacher_easy")
        expert.reset(env)
        acts = []
        for _ in range(25):
            acts.append(expert.act(env))
            env.step(acts[-1])
        runs.append(np.array(acts))
        expert.close()
    np.testing.assert_array_equal(runs[0], runs[1])
    assert np.all(np.abs(runs[0]) <= 1.0)
    # The action filter bounds each change by the filter gain times the largest jump (2).
    assert np.abs(np.diff(runs[0], axis=0)).max() <= 2 * expert.config.smoothing + 1e-6


@needs_dmc
@pytest.mark.sim
def test_planner_rounds_never_worse(make_env) -> None:
    """Further sampling rounds start from the first round's best: the chosen objective is never lower."""
    from evalkit.policies.experts.dmc import DMCPlannerExpert, PlannerConfig

    env = make_env("finger_spin", render=False)
    env.reset(7)
    _hand_set(env, "finger_spin")
    start = env.get_state()
    objectives, first_actions = {}, {}
    for rounds in (1, 3):
        env.set_state(start)
        expert = DMCPlannerExpert("finger_spin", PlannerConfig(samples=8, horizon=12, knots=12, noise=(2.0, 0.5),
                                                                smoothing=0.8, shaping=1.0, iterations=rounds))
        expert.reset(env)  # same env seed: round 1 of the 3-round planner draws what the 1-round one drew
        first_actions[rounds] = expert.act(env)
        objectives[rounds] = expert.last_objective
        np.testing.assert_array_equal(env.get_state(), start)  # planning leaves the env alone
        expert.close()
    assert np.isfinite(objectives[1]) and objectives[3] >= objectives[1]
    assert np.all(np.abs(first_actions[3]) <= 1.0)


def _write_cortexbench_pickle(folder: Path, task: str, n: int = 3, t: int = 6, action_dim: int = 6) -> Path:
    rng = np.random.default_rng(0)
    paths = [{
        "observations": rng.normal(size=(t, 24)),
        "images": rng.integers(0, 255, size=(t, 16, 16, 3), dtype=np.uint8),
        "actions": rng.uniform(-1, 1, size=(t, action_dim)).astype(np.float32),
        "rewards": rng.uniform(0, 1, size=t),
        "env_infos": {"internal_state": rng.normal(size=(t, 18)), "discount": np.ones(t)},
    } for _ in range(n)]
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"dmc_{task}-v1.pickle"
    with open(path, "wb") as f:
        pickle.dump(paths, f)
    return path


def test_cortexbench_pickle_loader_and_training(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """CortexBench's DMC pickles load, embed and train a BC policy without proprioception."""
    import evalkit
    from evalkit.config import TrainConfig
    from evalkit.external_demos import external_embeddings
    from evalkit.fileio import sha256_file
    from evalkit.policies.bc import BCPolicy, BCPolicyConfig
    from evalkit.train import BCDataset, train_bc

    monkeypatch.setenv("EVALKIT_HOME", str(tmp_path / "home"))
    path = _write_cortexbench_pickle(tmp_path / "dmc-expert-v1.0", "walker_walk")
    demos = SUITE.load_external_demos(tmp_path / "dmc-expert-v1.0", "walker_walk", "camera0")
    assert len(demos.episodes) == 3 and demos.sha256 == sha256_file(path) and demos.source == "cortexbench-dmc"
    assert SUITE.load_external_demos(path, "walker_walk", "camera0").sha256 == demos.sha256  # the file itself
    with open(path, "rb") as f:
        raw = pickle.load(f)
    ep = demos.episodes[1]
    np.testing.assert_array_equal(ep.frames, raw[1]["images"])
    np.testing.assert_array_equal(ep.actions, raw[1]["actions"])
    assert ep.proprio.shape == (6, 0)
    assert demos.head(2).summary()["n"] == 2
    with pytest.raises(EvalkitError, match="camera 0"):
        SUITE.load_external_demos(tmp_path / "dmc-expert-v1.0", "walker_walk", "camera1")
    with pytest.raises(EvalkitError, match="no CortexBench DMC demo file"):
        SUITE.load_external_demos(tmp_path / "dmc-expert-v1.0", "cheetah_run", "camera0")

    backbone = evalkit.create_backbone("tiny_test")
    embs = external_embeddings(backbone, demos)
    assert len(embs) == 3 and embs[0].shape == (6, backbone.embed_dim)
    data = BCDataset.from_episodes(embs, [e.proprio for e in demos.episodes], [e.actions for e in demos.episodes])
    policy = BCPolicy(backbone.embed_dim, 0, 6, BCPolicyConfig(hidden=[16, 16]))
    assert policy.input_dim == 3 * backbone.embed_dim
    out = train_bc(policy, data, TrainConfig(unit="epoch", length=2, batch_size=8, eval_every=0, eval_at_end=False),
                   0, lambda point: None, device="cpu", progress=False)
    assert out["optimizer_steps"] == 6 and np.isfinite(out["losses"][-1])


def test_cortexbench_pickle_bad_layout(tmp_path: Path) -> None:
    path = tmp_path / "dmc_reacher_easy-v1.pickle"
    with open(path, "wb") as f:
        pickle.dump([{"images": np.zeros((2, 8, 8, 3), np.uint8), "actions": np.zeros((2, 2)),
                      "rewards": np.zeros(2)}], f)
    with pytest.raises(EvalkitError, match="lacks env_infos"):
        SUITE.load_external_demos(tmp_path, "reacher_easy", "camera0")
    with open(path, "wb") as f:
        pickle.dump([{"images": np.zeros((2, 8, 8, 3), np.uint8), "actions": np.zeros((2, 6)),
                      "rewards": np.zeros(2), "env_infos": {"internal_state": np.zeros((2, 4))}}], f)
    with pytest.raises(EvalkitError, match="actions have shape"):
        SUITE.load_external_demos(tmp_path, "reacher_easy", "camera0")


BARS = {"cheetah_run": 700, "walker_walk": 900, "walker_stand": 950, "reacher_easy": 900, "finger_spin": 800}
"""The issue's known good-RL returns; the expert must reach 80% of each."""

BELOW_BAR: dict[str, str] = {}
"""Tasks whose expert is measured below the bar (none now: cheetah_run and finger_spin reach theirs
since their planners take 2 sampling rounds and, for the finger, a knot per control step)."""


@needs_dmc
@pytest.mark.sim
@pytest.mark.slow
@pytest.mark.parametrize("task", [pytest.param(t, marks=pytest.mark.xfail(reason=BELOW_BAR[t], strict=False))
                                  if t in BELOW_BAR else t for t in SUITE.tasks])
def test_expert_return_bar(task: str) -> None:
    """One demo-seed episode of the expert reaches 80% of the good-RL return (slow: -m slow)."""
    from evalkit.demos import DEMO_SEED_BASE

    env = SUITE.make_env(task, render=None)
    expert = SUITE.make_expert(task)
    env.reset(DEMO_SEED_BASE)
    expert.reset(env)
    ret = SUITE.episode_metrics([env.step(expert.act(env)) for _ in range(1000)], task=task)["return"]
    expert.close()
    assert ret >= 0.8 * BARS[task], f"{task}: expert return {ret:.1f} < 80% of {BARS[task]}"
