"""The TaskEnv template every suite shares: reset guard, action-size check and clip, in one place."""

from __future__ import annotations

import numpy as np
import pytest

from evalkit.envs import get_suite_class
from evalkit.errors import EvalkitError

CELLS = [("metaworld", "button-press-topdown"), ("franka_kitchen", "light_on"), ("adroit", "pen"),
         ("dmc", "walker_stand"), ("trifinger", "reach_cube")]


@pytest.mark.sim
@pytest.mark.parametrize("suite_name,task", CELLS)
def test_step_is_guarded_checked_and_clipped_by_the_template(suite_name, task, suite_env):
    suite = get_suite_class(suite_name)()
    if task not in suite.tasks:
        pytest.skip(f"{suite_name} has no {task}")
    env = suite_env(suite, task)
    spec = env.spec
    with pytest.raises(EvalkitError, match=rf"{suite_name} {task}: call reset\(seed\) before step\(\)"):
        env.step(np.zeros(spec.action_dim))
    env.reset(3)
    with pytest.raises(EvalkitError, match=f"action must have {spec.action_dim} entries, got {spec.action_dim + 1}"):
        env.step(np.zeros(spec.action_dim + 1))
    big = np.full(spec.action_dim, 10.0 * max(abs(spec.action_low), abs(spec.action_high)))
    env.reset(3)
    env.step(big)
    after_big = env.get_state()
    env.reset(3)
    env.step(np.full(spec.action_dim, spec.action_high))  # what the template clips it to
    assert np.array_equal(after_big, env.get_state())
