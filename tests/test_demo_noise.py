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
    assert demo_expert_name("kitchen-dls-v5-plan2") == "kitchen-dls-v5-plan2"
    assert demo_expert_name("kitchen-dls-v5-plan2", 0.05) == "kitchen-dls-v5-plan2+noise0.05"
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
    for t, a in enumerate(noisy.actions):  # stored action + the episode's noise reproduces every state
        assert np.array_equal(env.get_state(), noisy.states[t]), f"step {t}"
        executed = np.clip(a + sigma * rng.standard_normal(a.shape), spec.action_low, spec.action_high)
        env.step(executed.astype(np.float32))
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
