"""Rollouts in worker processes give the same episodes as rollouts in this process; a worker
that fails or dies fails the evaluation, naming it."""

from __future__ import annotations

import os

import numpy as np
import pytest
import torch

from evalkit.backbones import create_backbone
from evalkit.envs import make_suite
from evalkit.errors import EvalkitError
from evalkit.policies.bc import BCPolicy, BCPolicyConfig
from evalkit.render import RenderSettings
from evalkit.rollout import Evaluator
from evalkit.workers import WorkerEnvs, resolve_num_workers

pytestmark = pytest.mark.sim


class WobblingPolicy(BCPolicy):
    """Adroit pen: swings the wrist every 10 steps until the pen drops (the env says done at step 59)."""

    calls = 0

    def forward(self, history: torch.Tensor, proprio: torch.Tensor | None) -> torch.Tensor:
        out = super().forward(history, proprio)  # the real network runs on the real inputs
        self.calls += 1
        wobble = torch.zeros_like(out)
        wobble[:, 0], wobble[:, 1] = (1.0 if (self.calls - 1) // 10 % 2 == 0 else -1.0), 1.0
        return wobble + 0.0 * out


def _evaluate(suite_name: str, task: str, backbone_name: str, num_workers: int, seeds: list[int],
              gl_backend: str) -> tuple[dict, Evaluator]:
    suite = make_suite(suite_name)
    suite.check_available()
    spec = suite.task_spec(task)
    render = RenderSettings(width=32, height=32, backend=gl_backend)
    backbone = create_backbone(backbone_name, weights="random", precision="fp32")
    if backbone.inputs == "state":
        env = suite.make_env(task, render=None)
        env.reset(0)
        embed_dim = int(np.asarray(env.observation()).shape[0])
        env.close()
    else:
        embed_dim = int(backbone.embed(torch.zeros(1, 3, 32, 32, dtype=torch.uint8)).shape[1])
    torch.manual_seed(0)
    policy = (WobblingPolicy if task == "pen" else BCPolicy)(embed_dim, spec.proprio_dim, spec.action_dim,
                                                          BCPolicyConfig())
    evaluator = Evaluator(suite, task, suite.default_camera, render, backbone, num_envs=len(seeds),
                          num_workers=num_workers, video_episodes=1)
    try:
        return evaluator.evaluate(policy, seeds, stop_on_done=True), evaluator
    finally:
        evaluator.close()


@pytest.mark.parametrize("suite_name, task, backbone_name", [
    ("adroit", "pen", "tiny_test"),  # frames through shared memory; the pen drops: episodes end on done
    ("franka_kitchen", "light_on", "state"),  # the state oracle: observations, no frames
])
def test_worker_rollouts_equal_in_process_rollouts(suite_name, task, backbone_name, gl_backend):
    seeds = [3, 11, 12]
    serial, ev0 = _evaluate(suite_name, task, backbone_name, 0, seeds, gl_backend)
    parallel, ev2 = _evaluate(suite_name, task, backbone_name, 2, seeds, gl_backend)
    assert parallel == serial  # every metric of every episode, and the means
    assert ev0.times.workers == 0 and ev2.times.workers == 2
    assert ev2.times.sim > 0 and ev2.times.wait > 0
    from evalkit.runner import memory_figures

    mem = memory_figures(2)  # each worker's peak, read before it was told to stop
    assert 20 < mem["worker_peak_rss_mib"] < 16 * 1024
    assert mem["total_peak_rss_mib_bound"] == pytest.approx(mem["peak_rss_mib"] + 2 * mem["worker_peak_rss_mib"])
    if backbone_name != "state":
        assert sorted(ev2.video_frames) == sorted(ev0.video_frames) == [0]
        np.testing.assert_array_equal(ev2.video_frames[0], ev0.video_frames[0])  # the same frames came back
        assert [ep["steps"] for ep in serial["episodes"]] == [59, 59, 59]  # ended on done: not rendered on


def test_num_workers_auto_is_one_per_core_at_most_one_per_env():
    assert resolve_num_workers(0, 10) == 0 and resolve_num_workers(3, 2) == 2 and resolve_num_workers(4, 10) == 4
    assert 1 <= resolve_num_workers(None, 10) <= 10
    assert resolve_num_workers(None, 1) == 0 and resolve_num_workers(1, 1) == 1  # auto: no lone worker


def test_a_process_that_cannot_spawn_steps_in_process(monkeypatch):
    """A joblib (loky) sweep's job: a spawned child cannot set up loky's start method."""
    import multiprocessing

    monkeypatch.setattr(multiprocessing, "get_start_method", lambda allow_none=False: "loky")
    assert resolve_num_workers(None, 4) == 0 and resolve_num_workers(2, 4) == 0


def test_a_worker_that_fails_or_dies_is_named(gl_backend, capfd):
    suite = make_suite("franka_kitchen")
    suite.check_available()
    render = RenderSettings(width=32, height=32, backend=gl_backend)
    capfd.readouterr()
    envs = WorkerEnvs(suite, "light_on", render, "left_cap2", True, num_envs=2, num_workers=2)
    try:
        envs.reset([0, 1])
        assert envs.inputs([0, 1]).pixels.shape == (2, 32, 32, 3)
        seen = capfd.readouterr()
        assert "Adroit" not in seen.out + seen.err  # a worker prints no other suite's import notice
        with pytest.raises(EvalkitError, match=r"rollout worker 0 .*environments 0-0\) failed while stepping: "
                                               r"EvalkitError: .*action must have 9 entries, got 2"):
            envs.step([0, 1], np.zeros((2, 2)), more=True, stop_on_done=True)
        with pytest.raises(EvalkitError, match="a rollout worker failed earlier"):
            envs.reset([0, 1])
        envs.collect_times()  # after a failure: nothing to read, and no error
    finally:
        envs.close()
    envs = WorkerEnvs(suite, "light_on", render, "left_cap2", True, num_envs=2, num_workers=2)
    try:
        envs.reset([0, 1])
        proc = envs._workers[0][0]
        proc.kill()
        proc.join(10)
        with pytest.raises(EvalkitError, match=r"rollout worker 0 \(pid \d+, franka_kitchen/light_on environments "
                                               r"0-0\) died while stepping \(exit code -9\)"):
            envs.step([0, 1], np.zeros((2, 9)), more=True, stop_on_done=True)
    finally:
        envs.close()


@pytest.mark.skipif(not os.path.exists("/proc/self/environ"), reason="reads /proc/<pid>/environ (Linux)")
def test_each_worker_renders_with_its_share_of_the_cores(monkeypatch, gl_backend):
    # One worker per core, each with llvmpipe's default of a thread per core, would oversubscribe
    # the machine: each worker starts with LP_NUM_THREADS = cores // workers, unless the user set it.
    from evalkit.demo_workers import DemoWorkers

    def worker_lp(pool) -> list[str]:
        out = []
        for proc, *_ in pool._workers:
            env = dict(kv.split(b"=", 1) for kv in open(f"/proc/{proc.pid}/environ", "rb").read().split(b"\0") if kv)
            out.append(env.get(b"LP_NUM_THREADS", b"").decode())
        return out

    suite = make_suite("metaworld")
    cores = len(os.sched_getaffinity(0))
    monkeypatch.delenv("LP_NUM_THREADS", raising=False)
    pool = WorkerEnvs(suite, "button-press-topdown", RenderSettings(width=32, height=32, backend=gl_backend), None,
                      True, num_envs=2, num_workers=2)
    try:
        assert worker_lp(pool) == [str(max(1, cores // 2))] * 2
    finally:
        pool.close()
    assert "LP_NUM_THREADS" not in os.environ  # this process's own renders keep Mesa's default
    monkeypatch.setenv("LP_NUM_THREADS", "3")
    pool = DemoWorkers(suite, "button-press-topdown", num_workers=1)
    try:
        assert worker_lp(pool) == ["3"]
    finally:
        pool.close()
