"""Rendering settings, the GL check, and the GL-then-triton crash guard."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from evalkit.render import RenderSettings


def test_render_tag_names_quality_not_backend():
    a = RenderSettings(width=224, height=224)
    assert a.tag() == "224x224-nosh-norefl-ms0"
    assert RenderSettings(shadows=True, offsamples=4).tag() == "256x256-sh-norefl-ms4"
    assert RenderSettings(backend="osmesa").tag() == RenderSettings().tag()
    assert "backend" not in a.quality()


def test_training_after_a_gl_context_does_not_crash(gl_backend):
    # Mesa's llvmpipe loaded before triton used to segfault the first optimiser step.
    code = (
        "from evalkit.render import check_gl, RenderSettings\n"
        f"check_gl(RenderSettings(backend={gl_backend!r}))\n"
        "import torch\n"
        "p = torch.nn.Linear(3, 3); opt = torch.optim.Adam(p.parameters())\n"
        "p(torch.randn(2, 3)).sum().backward(); opt.step(); print('ok')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr[-2000:]


def _renderer_frame(model, data, camera, settings):
    """The frame ``mujoco.Renderer`` draws (a context of its own, the model's own framebuffer and
    shadow map sizes) with evalkit's quality settings: what evalkit's renders must equal."""
    import mujoco

    from evalkit.render import TargetBodyCamera

    model.vis.quality.offsamples = settings.offsamples
    if isinstance(camera, TargetBodyCamera):  # MetaWorld's top_cap2: a free camera at the fork's fovy
        model.vis.global_.fovy, camera = camera.fovy, camera.to_mjv(model, data)
    with mujoco.Renderer(model, height=settings.height, width=settings.width) as r:
        r.update_scene(data, camera=camera)
        r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = settings.shadows
        r.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = settings.reflections
        return r.render().copy()


@pytest.mark.sim
@pytest.mark.parametrize("suite_name,task", [("franka_kitchen", "light_on"), ("metaworld", "drawer-open")])
def test_environments_of_a_task_share_one_context_and_render_as_mujocos_renderer(suite_name, task, gl_backend):
    from evalkit import gl_contexts
    from evalkit.envs import make_suite
    from evalkit.errors import MissingExtraError

    suite = make_suite(suite_name)
    try:
        suite.check_available()
    except MissingExtraError:
        pytest.skip(f"{suite_name} is not installed")
    settings = RenderSettings(width=64, height=48, backend=gl_backend)
    before = gl_contexts.live_contexts()
    envs = [suite.make_env(task, render=settings) for _ in range(2)]
    camera = suite.default_camera
    try:
        frames = []
        for seed, env in enumerate(envs):
            env.reset(seed + 3)
            frames.append(env.render(camera))
        assert gl_contexts.live_contexts() == before + 1  # one context for both environments
        assert not np.array_equal(frames[0], frames[1])  # two different states were drawn
        for env, frame in zip(envs, frames):
            np.testing.assert_array_equal(frame, _renderer_frame(env.model, env.data, env.render_camera(camera),
                                                                 settings))
    finally:
        for env in envs:
            env.close()
    assert gl_contexts.live_contexts() == before  # the last one out freed it
