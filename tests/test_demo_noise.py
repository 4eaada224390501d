"""Demos recorded with execution noise (``protocol.demo_noise``, DART): labels, seeding, naming, ids."""

from __future__ import annotations

import numpy as np
import pytest

from evalkit.config import ProtocolConfig, check_override
from evalkit.errors import ValueRangeError
from evalkit.demos import DEMO_SEED_BASE, NOISE_STREAM, demo_expert_name, demo_path, ensure_demos, record_episode
from evalkit.envs import get_suite_class

TASK = "light_on"


@pytest.fixture
def kitchen():
    return get_suite_class("franka_kitchen")()


def test_names_and_the_default_protocol_are_unchanged():
    assert demo_expert_name("kitchen-dls-v6-plan2") == "kitchen-dls-v6-plan2"
    assert demo_expert_name("kitchen-dls-v6-plan2", 0.05) == "kitchen-dls-v6-plan2+noise0.05"
    assert "demo_noise" not in ProtocolConfig().as_dict()  # records and ids of noise-free protocols as before
    assert ProtocolConfig(demo_noise=0.05).as_dict()["demo_noise"] == 0.05
    with pytest.raises(ValueRangeError, match="protocol.demo_noise"):
        check_override("protocol.demo_noise", "-0.1")


@pytest.mark.sim
def test_noisy_demos_store_the_experts_labels_on_the_noisy_path(kitchen, suite_env):
    env = suite_env(kitchen, TASK)
    expert = kitchen.make_expert(TASK)
    seed, sigma = DEMO_SEED_BASE, 0.05
    clean = record_episode(kitchen, env, expert, TASK, seed)
    noisy = record_episode(kitchen, env, expert, TASK, seed, noise=sigma)
    again = record_episode(kitchen, env, expert, TASK, seed, noise=sigma)
    assert np.array_equal(noisy.states, again.states) and np.array_equal(noisy.actions, again.actions)  # seeded
    assert np.array_equal(noisy.states[0], clean.states[0])  # the same reset
    assert not np.allclose(noisy.states[1:], clean.states[1:])  # another path

    spec = kitchen.task_spec(TASK)
    rng = np.random.default_rng([seed, NOISE_STREAM])
    env.reset(seed)
    expert.reset(env)
    scales = []
    for t, a in enumerate(noisy.actions):  # stored action + the episode's noise reproduces every state
        assert np.array_equal(env.get_state(), noisy.states[t]), f"step {t}"
        assert np.array_equal(expert.act(env), a), f"step {t}"  # the expert's label at that state
        scales.append(expert.noise_scale)  # the phase's share of the noise
        executed = np.clip(a + scales[-1] * sigma * rng.standard_normal(a.shape), spec.action_low, spec.action_high)
        env.step(executed.astype(np.float32))
    sweep = scales.index(0.2)  # light_on's sweep takes a fifth of the noise, its approach all of it
    assert set(scales) == {1.0, 0.2} and sweep > 5 and all(x == 0.2 for x in scales[sweep:])
    rng = np.random.default_rng([seed, NOISE_STREAM])
    env.reset(seed)
    for t, a in enumerate(noisy.actions[:sweep + 2]):  # the full noise in the sweep is another path
        env.step(np.clip(a + sigma * rng.standard_normal(a.shape), spec.action_low, spec.action_high).astype(np.float32))
        assert np.array_equal(env.get_state(), noisy.states[t + 1]) == (t < sweep), f"step {t}"
    env.reset(seed)
    for a in noisy.actions[:10]:  # the stored actions alone do not: they are the expert's labels
        env.step(a)
    assert not np.allclose(env.get_state(), noisy.states[10])


@pytest.mark.sim
def test_noisy_demos_are_stored_apart_and_named_in_the_benchmark_id(kitchen, tmp_path, monkeypatch):
    from evalkit.render import RenderSettings
    from evalkit.runner import CellSpec

    monkeypatch.setenv("EVALKIT_HOME", str(tmp_path))
    noisy = ensure_demos(kitchen, TASK, 1, progress=False, noise=0.05)
    name = kitchen.make_expert(TASK).name
    assert noisy.expert == f"{name}+noise0.05" and noisy.summary()["expert"] == f"{name}+noise0.05"
    assert noisy.path == demo_path(kitchen, TASK, f"{name}+noise0.05") and noisy.path.exists()
    assert not demo_path(kitchen, TASK, name).exists()  # the noise-free file is another one

    def bench(noise: float) -> str:
        spec = CellSpec(suite=kitchen, task=TASK, camera="default", backbone=_Pixels(), render=RenderSettings(),
                        protocol=ProtocolConfig(demo_noise=noise), reference_protocol=ProtocolConfig(),
                        policy=None, policy_name="r3m", seed=0, results_dir=tmp_path)
        return spec.bench_id

    assert bench(0.05).endswith(f"|demos={name}+noise0.05") and bench(0.0).endswith(f"|demos={name}")
    assert bench(0.05).split("|settings=")[1] != bench(0.0).split("|settings=")[1]


class _Pixels:
    """What ``CellSpec.bench_id`` reads of a backbone."""

    inputs, precision, arch = "pixels", "fp32", "vit"


def test_correlated_noise_is_a_stationary_ar1_process_named_in_the_demos_name():
    from evalkit.config import validate
    from evalkit.demos import DemoNoise
    from evalkit.errors import EvalkitError

    white, drift = DemoNoise(0.05), DemoNoise(0.05, 0.9)
    assert demo_expert_name("x", white) == demo_expert_name("x", 0.05) == "x+noise0.05"
    assert demo_expert_name("x", drift) == "x+noise0.05corr0.9" and demo_expert_name("x", DemoNoise()) == "x"
    rng = np.random.default_rng([7, NOISE_STREAM])  # corr 0: the independent draws of before, bitwise
    draw = white.stream(7)
    assert all(np.array_equal(draw((9,)), 0.05 * rng.standard_normal(9)) for _ in range(5))
    series = np.array([DemoNoise(1.0, 0.9).stream(s)((1,))[0] for s in range(4000)])  # n_0 of many seeds
    assert abs(series.std() - 1.0) < 0.05  # a stationary start: n_0 already has the process's spread
    draw = DemoNoise(1.0, 0.9).stream(0)
    path = np.array([draw((1,))[0] for _ in range(20000)])
    lag1 = np.corrcoef(path[:-1], path[1:])[0, 1]
    assert abs(lag1 - 0.9) < 0.02 and abs(path.std() - 1.0) < 0.1
    assert ProtocolConfig(demo_noise=0.05, demo_noise_corr=0.9).as_dict()["demo_noise_corr"] == 0.9
    assert "demo_noise_corr" not in ProtocolConfig(demo_noise=0.05).as_dict()
    with pytest.raises(ValueRangeError, match="protocol.demo_noise_corr"):
        check_override("protocol.demo_noise_corr", "1")
    with pytest.raises(EvalkitError, match="set protocol.demo_noise > 0"):
        validate(protocol=ProtocolConfig(demo_noise_corr=0.9))
    with pytest.raises(EvalkitError, match=r"in \[0, 1\)"):
        DemoNoise(0.05, 1.0)
