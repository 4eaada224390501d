"""One OpenGL context per process for every environment of a task: the render contexts' memory.

A MuJoCo render context (``mujoco.MjrContext`` on its ``GLContext``) holds the model's textures,
meshes and heightfields, an offscreen framebuffer of ``vis.global_.offwidth x offheight`` and a
shadow map of ``vis.quality.shadowsize``; on Mesa (llvmpipe, EGL or OSMesa) all of it is in the
process's own memory. For the Gymnasium-Robotics kitchen model that is about 390 MB a context
(its XML asks for a 2560x1920 framebuffer and a 4096 shadow map; its textures are 31 MB before the
driver's copies). A ``mujoco.Renderer`` per environment, as evaluations made them, then needed
about 9.7 GB for the 25 environments of one rollout worker at the Franka Kitchen ``paper``
protocol (50 episodes at once over 2 workers), and a worker was killed for memory on a 24 GiB
machine.

So the environments of one process share one :class:`SharedContext` per (render-relevant model
content, render settings): the context is made for the first model and used for every model whose
textures, meshes, heightfields, skins and visual quality settings are byte-identical (the
per-episode randomisation evalkit's suites use, such as Franka Kitchen's desk shift, moves
bodies, which are read from each environment's own ``MjData`` every frame). Each environment keeps
its own ``MjvScene`` (the geometry of its state). The offscreen framebuffer is made the size of
the frames, and without shadows the shadow map is not allocated: neither changes a pixel
(``tests/test_render.py`` compares frames with ``mujoco.Renderer``'s).
"""

from __future__ import annotations

import hashlib
import weakref
from typing import Any

import numpy as np

ASSET_PREFIXES = ("tex_", "mesh_", "hfield_", "skin_", "flex_")
"""The model arrays an ``MjrContext`` can upload (with the fonts and ``vis``); two models whose
arrays under these prefixes are byte-identical render through one context."""
QUALITY_FIELDS = ("shadowsize", "offsamples", "numslices", "numstacks", "numquads")

_CONTEXTS: dict[tuple[Any, ...], SharedContext] = {}
_ARRAY_DIGESTS: "weakref.WeakKeyDictionary[Any, bytes]" = weakref.WeakKeyDictionary()
"""Each model object's digest of its asset arrays, computed once: the environments of a process
that share one model (Franka Kitchen's) do not hash its 46 MB of assets again each (0.09 s)."""


def asset_key(model: Any) -> str:
    """A digest of what a render context takes from ``model``: the arrays of
    :data:`ASSET_PREFIXES` (hashed once per model object: evalkit's suites move bodies per
    episode but never edit assets) and the quality fields as they are now (render settings set
    some, e.g. ``offsamples``)."""
    h = hashlib.blake2b(_array_digest(model), digest_size=16)
    for name in QUALITY_FIELDS:
        h.update(f"{name}={getattr(model.vis.quality, name)}".encode())
    return h.hexdigest()


def _array_digest(model: Any) -> bytes:
    try:
        return _ARRAY_DIGESTS[model]
    except (KeyError, TypeError):
        pass
    h = hashlib.blake2b(digest_size=16)
    for name in sorted(n for n in dir(model) if n.startswith(ASSET_PREFIXES)):
        value = getattr(model, name, None)
        if isinstance(value, np.ndarray):
            h.update(name.encode())
            h.update(str(value.shape).encode())
            h.update(np.ascontiguousarray(value).tobytes())
    digest = h.digest()
    try:
        _ARRAY_DIGESTS[model] = digest
    except TypeError:  # an object that takes no weak reference: hashed every time
        pass
    return digest


class SharedContext:
    """A ``GLContext`` and ``MjrContext`` made once and shared by the renderers that :func:`acquire` it."""

    def __init__(self, model: Any, width: int, height: int, shadows: bool):
        import mujoco
        from mujoco import gl_context

        vis = model.vis
        saved = (vis.global_.offwidth, vis.global_.offheight, vis.quality.shadowsize)
        self.gl = gl_context.GLContext(width, height) if gl_context.GLContext is not None else None
        if self.gl:
            self.gl.make_current()
        try:
            # the context's framebuffer the size of the frames; no shadow map where shadows are off
            vis.global_.offwidth, vis.global_.offheight = width, height
            if not shadows:
                vis.quality.shadowsize = 0
            self.mjr = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150.value)
        finally:
            vis.global_.offwidth, vis.global_.offheight, vis.quality.shadowsize = saved
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self.mjr)
        self.mjr.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
        self.users = 0

    def make_current(self) -> None:
        if self.gl:
            self.gl.make_current()

    def free(self) -> None:
        if self.mjr is not None:
            if self.gl:
                self.gl.make_current()
            self.mjr.free()
            self.mjr = None
        if self.gl:
            self.gl.free()
            self.gl = None


def acquire(model: Any, width: int, height: int, shadows: bool) -> tuple[tuple[Any, ...], SharedContext]:
    """The process's context for ``model`` at ``width x height`` (made now if it has none); release it
    with :func:`release` and the key returned."""
    key = (asset_key(model), int(width), int(height), bool(shadows))
    ctx = _CONTEXTS.get(key)
    if ctx is None or ctx.mjr is None:
        ctx = _CONTEXTS[key] = SharedContext(model, width, height, shadows)
    ctx.users += 1
    return key, ctx


def release(key: tuple[Any, ...]) -> None:
    """One user fewer of the context under ``key``; the last one frees it (GL context and all)."""
    ctx = _CONTEXTS.get(key)
    if ctx is None:
        return
    ctx.users -= 1
    if ctx.users <= 0:
        del _CONTEXTS[key]
        ctx.free()


def live_contexts() -> int:
    """How many shared contexts this process holds now."""
    return len(_CONTEXTS)
