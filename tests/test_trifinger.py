"""TriFinger suite: names, scores, reset, cameras, states, goal images, experts, CortexBench demo files."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from evalkit.envs import make_suite
from evalkit.envs.base import StepResult
from evalkit.envs.trifinger import CUBE_HALF_WIDTH, STATE_SIZE, move_scaled_success, reach_scaled_success
from evalkit.envs.trifinger_demos import load_cortexbench_demos
from evalkit.errors import EvalkitError, UnknownNameError
from evalkit.render import RenderSettings
import forked_cli

SUITE = make_suite("trifinger")
SIZE = 64

needs_trifinger = pytest.mark.skipif(
    importlib.util.find_spec("trifinger_simulation") is None,
    reason="trifinger_simulation not installed: pip install 'evalkit[trifinger]'",
)


@pytest.fixture
def make_env(suite_env):
    return lambda task, render=True: suite_env(SUITE, task, RenderSettings(width=SIZE, height=SIZE) if render else None)


# --- no simulator needed -------------------------------------------------------------------
def test_module_imports_no_simulator() -> None:
    code = ("import sys, evalkit.envs as e; s = e.make_suite('trifinger'); s.describe(); s.task_spec('move_cube'); "
            "assert 'pybullet' not in sys.modules and 'trifinger_simulation' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_names_and_spec() -> None:
    assert SUITE.tasks == ("reach_cube", "move_cube")
    assert SUITE.default_camera == "image_60" and set(SUITE.cameras) == {"image_60", "image_180", "image_300"}
    reach, move = SUITE.task_spec("reach_cube"), SUITE.task_spec("move_cube")
    assert (reach.horizon, reach.action_dim, reach.proprio_dim, reach.action_high) == (5, 3, 9, 5.0)
    assert (move.horizon, move.action_dim, move.proprio_dim, move.action_high) == (10, 9, 9, 8.0)
    assert move.goal_image and not reach.goal_image
    assert SUITE.primary_metric == "scaled_success"
    with pytest.raises(UnknownNameError):
        SUITE.task_spec("lift_cube")
    with pytest.raises(UnknownNameError):
        SUITE.check_camera("top_cap2")


def test_reach_score_rule() -> None:
    cube = np.array([0.0, 0.0, CUBE_HALF_WIDTH])
    start = cube + np.array([0.0, 0.0, CUBE_HALF_WIDTH + 0.10])  # 10 cm above the top face
    assert reach_scaled_success(start, start, cube) == pytest.approx(0.0)
    halfway = cube + np.array([0.0, 0.0, CUBE_HALF_WIDTH + 0.05])
    assert reach_scaled_success(halfway, start, cube) == pytest.approx(0.5)
    on_face = cube + np.array([0.0, 0.0, CUBE_HALF_WIDTH])
    assert reach_scaled_success(on_face, start, cube) == pytest.approx(1.0)
    farther = cube + np.array([0.0, 0.0, CUBE_HALF_WIDTH + 0.2])
    assert reach_scaled_success(farther, start, cube) == 0.0  # clipped at 0


def test_move_score_rule() -> None:
    start, goal = np.array([0.0, 0.0, 0.03]), np.array([0.1, 0.0, 0.03])
    assert move_scaled_success(start, start, goal) == pytest.approx(0.0)
    assert move_scaled_success(np.array([0.075, 0.0, 0.03]), start, goal) == pytest.approx(0.75)
    assert move_scaled_success(goal, start, goal) == pytest.approx(1.0)
    assert move_scaled_success(np.array([-0.2, 0.0, 0.03]), start, goal) == 0.0


def test_episode_metrics_use_the_last_step_and_keep_rule() -> None:
    def step(score: float, dist: float, **extra: float) -> StepResult:
        return StepResult(reward=score, success=False, info={"scaled_success": score, "distance_cm": dist, **extra})

    m = SUITE.episode_metrics([step(0.9, 4.0), step(0.4, 7.0)], task="reach_cube")
    assert m == {"scaled_success": 0.4, "distance_cm": 7.0}
    assert not SUITE.keep_demo(m)
    assert SUITE.keep_demo({"scaled_success": 0.9, "distance_cm": 100 * CUBE_HALF_WIDTH + 1.2})
    moved = SUITE.episode_metrics([step(1.0, 0.0, target_scaled_success=0.9, target_distance_cm=1.0)], task="reach_cube")
    assert moved["target_distance_cm"] == 1.0 and SUITE.keep_demo(moved)
    assert not SUITE.keep_demo({**moved, "target_distance_cm": 3.0})
    with pytest.raises(EvalkitError):
        SUITE.episode_metrics([], task="reach_cube")


def _write_cortexbench_demo(path: Path, steps: int, size: int, seed: int) -> dict[str, np.ndarray]:
    import torch

    rng = np.random.default_rng(seed)
    demo = {
        "t": np.arange(steps, dtype=np.float64),
        "ft_pos_cur": rng.normal(0, 0.05, (steps, 9)),
        "delta_ftpos": rng.normal(0, 0.01, (steps, 9)),
        "o_pos_cur": rng.normal(0, 0.05, (steps, 3)),
        "robot_pos": rng.normal(0, 1, (steps, 9)),
        "image_60": rng.integers(0, 256, (steps, size, size, 3), dtype=np.uint8),
        "image_180": rng.integers(0, 256, (steps, size, size, 3), dtype=np.uint8),
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(demo, path)
    return demo


def test_cortexbench_demo_files_load(tmp_path: Path) -> None:
    root = tmp_path / "data"
    written = [_write_cortexbench_demo(root / "trifinger-demos" / "move" / f"demo-{i:04d}" / "dts-0p4" /
                                       "downsample.pth", steps=6, size=16, seed=i) for i in range(3)]
    _write_cortexbench_demo(root / "trifinger-demos" / "reach" / "demo-0000" / "dts-0p4" / "downsample.pth",
                            steps=4, size=16, seed=9)
    demos = SUITE.load_external_demos(root, "move_cube", "image_60")
    assert demos.source == "cortexbench-trifinger" and len(demos.episodes) == 3 and len(demos.sha256) == 64
    for ep, d in zip(demos.episodes, written):
        assert ep.frames.shape == (5, 16, 16, 3) and ep.frames.dtype == np.uint8
        np.testing.assert_array_equal(ep.frames, d["image_60"][:-1])
        np.testing.assert_array_equal(ep.goal_frame, d["image_60"][-1])  # the last image is the goal image
        np.testing.assert_allclose(ep.proprio, 100 * d["ft_pos_cur"][:-1], rtol=1e-6)  # cm, as CortexBench
        np.testing.assert_allclose(ep.actions, 100 * d["delta_ftpos"][:-1], rtol=1e-6)
    reach = load_cortexbench_demos(root / "trifinger-demos", "reach_cube", "image_180")
    assert reach.episodes[0].actions.shape == (3, 3)  # finger 0 only
    assert demos.head(2).episodes[1].index == 1
    with pytest.raises(EvalkitError, match="lacks image_300"):
        SUITE.load_external_demos(root, "move_cube", "image_300")
    with pytest.raises(EvalkitError, match="no CortexBench TriFinger demos"):
        SUITE.load_external_demos(tmp_path / "nowhere", "move_cube", "image_60")


def test_goal_embeddings_go_between_frames_and_proprio() -> None:
    import torch

    from evalkit.train import BCDataset

    emb = [np.ones((2, 4), np.float32), 2 * np.ones((3, 4), np.float32)]
    prop = [np.zeros((2, 9), np.float32), np.zeros((3, 9), np.float32)]
    act = [np.zeros((2, 9), np.float32), np.zeros((3, 9), np.float32)]
    goals = [np.full(4, 7.0, np.float32), np.full(4, 8.0, np.float32)]
    data = BCDataset.from_episodes(emb, prop, act, goals)
    cond = data.conditioning()
    assert cond.shape == (5, 13)
    assert torch.equal(cond[:2, :4], torch.full((2, 4), 7.0)) and torch.equal(cond[2:, :4], torch.full((3, 4), 8.0))
    assert BCDataset.from_episodes(emb, prop, act).conditioning().shape == (5, 9)


# --- simulator -----------------------------------------------------------------------------
@needs_trifinger
@pytest.mark.sim
def test_frames_not_constant_every_camera(make_env) -> None:
    env = make_env("reach_cube")
    env.reset(0)
    for cam in SUITE.cameras:
        frame = env.render(cam)
        assert frame.shape == (SIZE, SIZE, 3) and frame.dtype == np.uint8
        assert frame.std() > 10, cam
    assert not np.array_equal(env.render("image_60"), env.render("image_180"))


@needs_trifinger
@pytest.mark.sim
def test_reset_is_deterministic_and_depends_on_seed(make_env) -> None:
    a, b = make_env("move_cube"), make_env("move_cube")
    a.reset(3)
    a.step(np.full(9, 2.0))  # an episode in between must not matter
    a.reset(5)
    b.reset(5)
    np.testing.assert_array_equal(a.get_state(), b.get_state())
    np.testing.assert_array_equal(a.goal, b.goal)
    np.testing.assert_array_equal(a.render("image_60"), b.render("image_60"))
    np.testing.assert_array_equal(a.goal_frame("image_60"), b.goal_frame("image_60"))
    b.reset(6)
    assert not np.array_equal(a.cube_start, b.cube_start)
    assert a.get_state().shape == (STATE_SIZE,)
    # The same seed again after a short step: the cube still rests at the start, so contact
    # points of that step would still be valid (pybullet's restoreState keeps them).
    c, fresh = make_env("move_cube"), make_env("move_cube")
    c.reset(7)
    c.step(np.full(9, 0.5))
    c.reset(7)
    fresh.reset(7)
    np.testing.assert_array_equal(c.goal, fresh.goal)
    np.testing.assert_array_equal(c.get_state(), fresh.get_state())


@needs_trifinger
@pytest.mark.sim
def test_state_rerenders_identically(make_env) -> None:
    live, replay = make_env("move_cube"), make_env("move_cube")
    expert = SUITE.make_expert("move_cube")
    live.reset(11)
    expert.reset(live)
    states, frames, proprio = [], [], []
    for _ in range(4):
        states.append(live.get_state())
        frames.append(live.render("image_60"))
        proprio.append(live.proprio())
        live.step(expert.act(live))
    replay.reset(11)
    for state, frame, prop in zip(states, frames, proprio):
        replay.set_state(state)
        # pybullet renormalises the cube's quaternion on reset: equal to the last bit or so.
        np.testing.assert_allclose(replay.get_state(), state, rtol=1e-12, atol=1e-15)
        np.testing.assert_array_equal(replay.render("image_60"), frame)
        np.testing.assert_array_equal(replay.proprio(), prop)
    assert not np.array_equal(frames[0], frames[-1])  # the fingers moved
    with pytest.raises(EvalkitError):
        replay.set_state(np.zeros(5))


@needs_trifinger
@pytest.mark.sim
def test_success_rule_on_hand_set_states(make_env) -> None:
    reach = make_env("reach_cube", render=False)
    reach.reset(2)
    assert reach.scaled_success() == pytest.approx(0.0, abs=1e-9)  # at the start
    move = make_env("move_cube", render=False)
    move.reset(2)
    state = move.get_state()
    assert move.scaled_success() == pytest.approx(0.0, abs=1e-9)
    at_goal = state.copy()
    at_goal[18:21] = move.goal
    move.set_state(at_goal)
    assert move.scaled_success() == pytest.approx(1.0)
    halfway = state.copy()
    halfway[18:21] = 0.5 * (move.cube_start + move.goal)
    move.set_state(halfway)
    assert move.scaled_success() == pytest.approx(0.5)
    # Proprioception is the fingertip forward kinematics in cm.
    np.testing.assert_allclose(move.proprio(), 100 * move.fingertips(state[:9]), rtol=1e-5)


@needs_trifinger
@pytest.mark.sim
def test_goal_frame_shows_the_expert_end(make_env) -> None:
    reach, move = make_env("reach_cube"), make_env("move_cube")
    reach.reset(0)
    assert reach.goal_frame("image_60") is None
    move.reset(0)
    before = move.get_state()
    goal = move.goal_frame("image_60")
    np.testing.assert_array_equal(move.get_state(), before)  # rendering the goal leaves the state alone
    assert goal.shape == (SIZE, SIZE, 3) and not np.array_equal(goal, move.render("image_60"))
    assert np.linalg.norm(move.goal - move.cube_start) > 0.01


@needs_trifinger
@pytest.mark.sim
def test_experts_reach_the_cube(make_env) -> None:
    from evalkit.demos import record_episode

    for task in SUITE.tasks:
        env = make_env(task, render=False)
        ep = record_episode(SUITE, env, SUITE.make_expert(task), task, 1_000_000)
        assert SUITE.keep_demo(ep.metrics), (task, ep.metrics)
        assert ep.states.shape == (SUITE.task_spec(task).horizon, STATE_SIZE)


@needs_trifinger
@pytest.mark.slow
def test_expert_success_over_seeds(make_env) -> None:
    from evalkit.demos import record_episode

    for task in SUITE.tasks:
        env = make_env(task, render=False)
        kept = sum(SUITE.keep_demo(record_episode(SUITE, env, SUITE.make_expert(task), task, 2_000_000 + i).metrics)
                   for i in range(20))
        assert kept >= 16, (task, kept)


@needs_trifinger
@pytest.mark.sim
def test_shrunk_move_cube_run_conditions_on_the_goal(tmp_path: Path, gl_backend: str) -> None:
    args = ["run", "backbone=tiny_test", "suite=trifinger", "task=move_cube", "protocol=quick", "protocol.demos=1",
            "protocol.eval.episodes=1", "protocol.train.length=2", "protocol.train.eval_every=1",
            "protocol.train.eval_offset=0", "protocol.eval.max_steps=20", "protocol.demo_max_steps=20",
            "render.width=32", "render.height=32", f"results_dir={tmp_path / 'res'}"]
    env = {**os.environ, "EVALKIT_HOME": str(tmp_path / "home")}
    out = forked_cli.run(args, cwd=tmp_path, env=env)
    assert out.returncode == 0, out.stderr[-3000:]
    (path,) = sorted((tmp_path / "res" / "runs").glob("*.json"))
    rec = json.loads(path.read_text())
    dim = rec["backbone"]["embed_dim"]
    assert rec["policy"]["input_dim"] == 2 * dim + 9  # [frame ++ goal image ++ fingertips]
    assert rec["embedding_cache"]["computed"] == 2  # the demo's frames and its goal image
    assert rec["policy"]["batchnorm"] is False and rec["policy"]["hidden"] == [2000, 2000]
    assert set(rec["final"]) >= {"scaled_success", "distance_cm"}
    assert rec["benchmark_id"].startswith("trifinger-cortexbench-trifingersim")
    assert "|render=32x32-tinyrenderer|" in rec["benchmark_id"]  # not MuJoCo's scene settings


def test_external_demos_give_goal_embeddings(tmp_path: Path) -> None:
    from types import SimpleNamespace

    from evalkit import create_backbone
    from evalkit.runner import external_goal_embeddings

    root = tmp_path / "data"
    for i in range(2):
        _write_cortexbench_demo(root / "move" / f"demo-{i:04d}" / "dts-0p4" / "downsample.pth", steps=3, size=32, seed=i)
    demos = SUITE.load_external_demos(root, "move_cube", "image_60")
    backbone = create_backbone("tiny_test")
    spec = SimpleNamespace(backbone=backbone, suite=SUITE, task="move_cube")
    goals = external_goal_embeddings(spec, demos)
    assert len(goals) == 2 and goals[0].shape == (backbone.embed_dim,)
    assert not np.allclose(goals[0], goals[1])
