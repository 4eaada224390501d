"""``evalkit bench pool``: evalkit's rollout workers and Gymnasium's AsyncVectorEnv step the same
episodes (the same frames come back) and both rates are printed."""

from __future__ import annotations

import math

import numpy as np
import pytest

from evalkit.bench_pool import PoolArgs, fixed_actions, measure_all, report


def _rows(lines: list[str]) -> list[list[str]]:
    return [[c.strip() for c in ln.strip("|").split("|")] for ln in lines if ln.startswith("| ") and "---" not in ln]


@pytest.mark.sim
def test_bench_pool_steps_the_same_episodes_in_every_pool_and_prints_their_rates(gl_backend):
    pytest.importorskip("metaworld")
    # 1 worker, 2 envs: AsyncVectorEnv at equal process count needs a ChunkEnv of 2 envs; per_env: 2 processes
    opts = PoolArgs(envs=2, workers=1, steps=3, width=32, height=32, backend=gl_backend)
    rows, task, camera = measure_all(opts)
    assert [(r.name, r.processes, r.per_process) for r in rows] == [
        ("WorkerEnvs", 1, 2), ("AsyncVectorEnv", 1, 2), ("AsyncVectorEnv", 2, 1), ("LocalEnvs", 0, 2)]
    base = rows[0]
    assert base.first.shape == base.last.shape == (2, 32, 32, 3) and base.first.dtype == np.uint8
    assert not np.array_equal(base.first[0], base.first[1])  # two seeds: two different scenes
    assert not np.array_equal(base.first, base.last)  # the actions moved the arm: the frames show it
    for r in rows[1:]:  # the same seeds and actions: the same frames, after the reset and after the last step
        np.testing.assert_array_equal(r.first, base.first, err_msg=r.label)
        np.testing.assert_array_equal(r.last, base.last, err_msg=r.label)
        assert r.env_steps == base.env_steps == 2 * 3

    lines = report(opts, rows, task, camera)
    header, *table = _rows(lines)
    assert header[:6] == ["pool", "processes", "envs per process", "start-up s", "loop s", "env-steps/s"]
    rates = [float(r[5]) for r in table]
    assert len(rates) == 4 and all(math.isfinite(x) and x > 0 for x in rates)
    assert float(table[0][6]) == 1.0 and "AsyncVectorEnv(shared_memory=True)" in table[1][0]
    assert any(ln.startswith("frames after the reset and after the last step: identical") for ln in lines)
    verdict = next(ln for ln in lines if ln.startswith("faster at equal process count (1 process): "))
    ratio = float(verdict.split("pool / async ")[1].split("x")[0])
    assert ratio == pytest.approx(rates[0] / rates[1], rel=0.02)


def test_fixed_actions_are_seeded_and_inside_the_action_box():
    from evalkit.envs import make_suite

    spec = make_suite("metaworld").task_spec("button-press-topdown")
    a = fixed_actions(spec, envs=3, steps=4, seed=0)
    assert a.shape == (4, 3, spec.action_dim) and a.dtype == np.float32
    assert np.array_equal(a, fixed_actions(spec, envs=3, steps=4, seed=0))
    assert (a >= np.float32(spec.action_low)).all() and (a <= np.float32(spec.action_high)).all()


@pytest.mark.parametrize("args, words", [
    (["pool", "envs=5", "workers=2"], "workers must be a divisor of envs=5"),
    (["pool", "steps=0"], "steps must be an integer >= 1, got 0"),
    (["pool", "worker=2"], "unknown key 'worker' (did you mean 'workers'?)"),
])
def test_bench_pool_errors_are_one_line(args, words, capsys):
    from evalkit.cli import main  # in this process: the arguments are checked before any work

    assert main(["bench", *args]) == 2
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(lines) == 1 and words in lines[0], lines
