"""Headless MuJoCo rendering with documented quality settings.

Default MuJoCo scene settings are very slow on a CPU (Mesa llvmpipe) because of
shadows, reflections and multisampling. evalkit renders through its own
scene per environment (one render context per process and model: :mod:`evalkit.gl_contexts`)
with those switched off by default; the settings are data (:class:`RenderSettings`) and part of every benchmark id.

The OpenGL backend (``MUJOCO_GL``) must be chosen before MuJoCo is imported:
:func:`configure_gl` does that from configuration; nothing sets it at import time.
"""

from __future__ import annotations

import gc
import importlib.util
import math
import os
import sys
import warnings
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from evalkit.errors import GLBackendError

GL_BACKENDS = ("egl", "osmesa", "glfw")
_GL_HINT = {
    "egl": "apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri (or render.backend=osmesa)",
    "osmesa": "apt-get install libosmesa6 (or render.backend=egl)",
    "glfw": "needs a display; use render.backend=egl or osmesa headless",
}


@dataclass(frozen=True)
class RenderSettings:
    """How frames are rendered. Every field is part of the benchmark id.

    Attributes:
        width: Frame width in pixels.
        height: Frame height in pixels.
        shadows: MuJoCo shadow rendering (slow on CPU).
        reflections: MuJoCo reflections (slow on CPU).
        offsamples: Multisampling of the offscreen buffer (``model.vis.quality.offsamples``).
        backend: OpenGL backend, one of ``egl``, ``osmesa``, ``glfw``.
    """

    width: int = 256
    height: int = 256
    shadows: bool = False
    reflections: bool = False
    offsamples: int = 0
    backend: str = "egl"

    def tag(self) -> str:
        """Short id, e.g. ``256x256-nosh-norefl-ms0``. The backend is recorded, not part of the id."""
        return (
            f"{self.width}x{self.height}-{'sh' if self.shadows else 'nosh'}-"
            f"{'refl' if self.reflections else 'norefl'}-ms{self.offsamples}"
        )

    def quality(self) -> dict[str, Any]:
        """The settings that change pixels (everything except the backend)."""
        d = asdict(self)
        d.pop("backend")
        return d


def preload_llvm_users() -> None:
    """Import ``triton`` (if installed) before any GL context exists.

    Mesa's software rasteriser (llvmpipe) and triton each bring their own LLVM; when Mesa is
    loaded first, importing triton afterwards (PyTorch does it lazily, e.g. on the first
    optimiser step) crashes the process with a segmentation fault. Loaded in this order,
    both work. Called before every GL context evalkit creates, and before a suite imports its
    simulator (``Suite.check_available``: dm_control loads Mesa at import).
    """
    global _preloaded
    if _preloaded:
        return
    _preloaded = True
    if importlib.util.find_spec("triton") is not None:
        try:
            import triton  # noqa: F401
        except Exception:  # a broken triton must not stop rendering
            pass


_preloaded = False


def configure_gl(backend: str) -> None:
    """Select the OpenGL backend for MuJoCo. Call before anything imports ``mujoco``.

    Raises:
        GLBackendError: unknown backend, or MuJoCo already imported with another one.
    """
    if backend not in GL_BACKENDS:
        raise GLBackendError(f"unknown GL backend '{backend}'; choose one of: {', '.join(GL_BACKENDS)}")
    current = os.environ.get("MUJOCO_GL")
    if "mujoco" in sys.modules and current != backend:
        if current is None and backend == "glfw":
            return
        raise GLBackendError(
            f"MuJoCo was imported with MUJOCO_GL={current!r} before evalkit could select '{backend}'; "
            f"set MUJOCO_GL={backend} in the environment or configure evalkit before importing mujoco"
        )
    os.environ["MUJOCO_GL"] = backend
    if backend in ("egl", "osmesa"):
        os.environ["PYOPENGL_PLATFORM"] = backend


def gl_backend() -> str:
    """The OpenGL backend MuJoCo uses in this process."""
    return os.environ.get("MUJOCO_GL", "glfw")


def check_gl(settings: RenderSettings) -> None:
    """Render one frame of a tiny scene; raise a one-line, actionable error if that fails.

    A failed GL context leaves half-built objects whose finalisers print tracebacks; after a
    failure they are collected here with those messages silenced, so the user sees one line.
    """
    configure_gl(settings.backend)
    preload_llvm_users()
    failure = None
    hook = sys.unraisablehook
    sys.unraisablehook = lambda *_: None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                import mujoco

                model = mujoco.MjModel.from_xml_string(
                    "<mujoco><worldbody><light pos='0 0 2'/><geom type='sphere' size='.1' rgba='1 0 0 1'/>"
                    "</worldbody></mujoco>"
                )
                data = mujoco.MjData(model)
                mujoco.mj_forward(model, data)
                with mujoco.Renderer(model, 16, 16) as r:
                    r.update_scene(data)
                    frame = r.render()
                if frame.max() == frame.min():
                    failure = "it renders constant frames"
            except Exception as exc:  # any GL failure: missing library, no device, no display
                text = str(exc).strip()
                failure = text.splitlines()[0] if text else type(exc).__name__
            if failure is not None:
                gc.collect()  # (0.3 s in a process that has imported torch: only when there is debris)
    finally:
        sys.unraisablehook = hook
    if failure is not None:
        raise GLBackendError(f"no working GL backend '{settings.backend}' ({failure}); {_GL_HINT[settings.backend]}")


@dataclass(frozen=True)
class TargetBodyCamera:
    """A MuJoCo ``mode="targetbody"`` camera: fixed world position, looking at a body.

    Rendered as an equivalent free camera (same eye point, same look-at point, world z up,
    so the same view as MuJoCo's own targetbody camera), which lets a suite add a camera
    that exists only in a fork's XML without recompiling the simulator's model.

    Attributes:
        pos: Camera position in the world frame.
        target_body: Name of the body the camera looks at (its frame origin, ``xpos``).
        fovy: Vertical field of view in degrees (MuJoCo's camera default is 45).
    """

    pos: tuple[float, float, float]
    target_body: str
    fovy: float = 45.0

    def to_mjv(self, model: Any, data: Any) -> Any:
        """The ``mujoco.MjvCamera`` for the current state of ``data``."""
        import mujoco

        cam = mujoco.MjvCamera()
        cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        target = np.array(data.body(self.target_body).xpos, dtype=np.float64)
        forward = target - np.asarray(self.pos, dtype=np.float64)
        dist = float(np.linalg.norm(forward))
        cam.lookat[:] = target
        cam.distance = dist
        cam.azimuth = math.degrees(math.atan2(forward[1], forward[0]))
        cam.elevation = math.degrees(math.asin(forward[2] / dist))
        return cam


class SceneRenderer:
    """Renders one model's states with evalkit's quality settings applied, as ``mujoco.Renderer`` does.

    Every renderer of a process whose model has the same render content and settings draws through
    one shared GL and MuJoCo render context (:mod:`evalkit.gl_contexts`: one context per worker, not
    one per environment); each keeps its own scene.

    Args:
        model: The ``mujoco.MjModel`` (its ``vis.quality.offsamples`` and, for free
            cameras, ``vis.global_.fovy`` are set from the settings; no effect on physics).
        settings: The render settings.
    """

    MAX_GEOM = 10000  # mujoco.Renderer's default

    def __init__(self, model: Any, settings: RenderSettings):
        import mujoco

        from evalkit import gl_contexts

        preload_llvm_users()
        self._mujoco = mujoco
        self.model = model
        self.settings = settings
        model.vis.quality.offsamples = settings.offsamples
        self._key, self._context = gl_contexts.acquire(model, settings.width, settings.height, settings.shadows)
        self._scene = mujoco.MjvScene(model, maxgeom=self.MAX_GEOM)
        self._option = mujoco.MjvOption()
        self._rect = mujoco.MjrRect(0, 0, settings.width, settings.height)

    def _camera(self, camera: Any) -> Any:
        """``camera`` as an ``MjvCamera``: a name or id is the model's fixed camera, -1 the free camera."""
        mujoco = self._mujoco
        if isinstance(camera, mujoco.MjvCamera):
            return camera
        cam_id = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, camera) if isinstance(camera, str) \
            else int(camera)
        if isinstance(camera, str) and cam_id == -1:
            raise ValueError(f'The camera "{camera}" does not exist.')
        if cam_id < -1 or cam_id >= self.model.ncam:
            raise ValueError(f"The camera id {cam_id} is out of range [-1, {self.model.ncam}).")
        cam = mujoco.MjvCamera()
        cam.fixedcamid = cam_id
        if cam_id == -1:
            cam.type = mujoco.mjtCamera.mjCAMERA_FREE
            mujoco.mjv_defaultFreeCamera(self.model, cam)
        else:
            cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        return cam

    def _draw(self, data: Any, camera: Any) -> np.ndarray:
        mujoco = self._mujoco
        if self._context is None:
            raise RuntimeError("render cannot be called after close.")
        mujoco.mjv_updateScene(self.model, data, self._option, None, self._camera(camera),
                               mujoco.mjtCatBit.mjCAT_ALL.value, self._scene)
        self._apply_flags()
        self._context.make_current()
        out = np.empty((self.settings.height, self.settings.width, 3), dtype=np.uint8)
        mujoco.mjr_render(self._rect, self._scene, self._context.mjr)
        mujoco.mjr_readPixels(out, None, self._rect, self._context.mjr)
        return np.flipud(out).copy()

    def render(self, data: Any, camera: Any) -> np.ndarray:
        """Render ``data`` from ``camera`` (name, id, ``TargetBodyCamera`` or ``MjvCamera``).

        Returns:
            A ``[H, W, 3]`` uint8 array, a copy.
        """
        if isinstance(camera, TargetBodyCamera):
            fovy = self.model.vis.global_.fovy
            self.model.vis.global_.fovy = camera.fovy
            try:
                return self._draw(data, camera.to_mjv(self.model, data))
            finally:
                self.model.vis.global_.fovy = fovy
        return self._draw(data, camera)

    def _apply_flags(self) -> None:
        flags = self._scene.flags
        flags[self._mujoco.mjtRndFlag.mjRND_SHADOW] = self.settings.shadows
        flags[self._mujoco.mjtRndFlag.mjRND_REFLECTION] = self.settings.reflections

    def close(self) -> None:
        """Let go of the shared context (the last renderer of a context frees it: avoids EGL noise at exit)."""
        from evalkit import gl_contexts

        if self._context is not None:
            self._context = None
            gl_contexts.release(self._key)

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # interpreter shutdown: modules may be gone
            pass
