"""Offscreen RGB rendering of a task's fixed camera, headless on CPU.

Works with ``MUJOCO_GL=egl`` (Mesa's llvmpipe through EGL; Debian packages ``libegl1``,
``libegl-mesa0``, ``libopengl0``, ``libgl1-mesa-dri``) and with ``MUJOCO_GL=osmesa`` (Debian
``libosmesa6``). ``workers.sim`` sets ``MUJOCO_GL=egl`` unless the environment already chose,
before mujoco is imported. The scene has shadows and multisampling off, so a 32×32 frame costs
about a millisecond.
"""

from __future__ import annotations

import os

import mujoco
import numpy as np
from mujoco.rendering.classic import gl_context

from workers.sim import scene
from workers.sim.physics import SimPhysics


def check_gl_backend() -> None:
    """Fail clearly when mujoco was imported before ``MUJOCO_GL`` was set (it picks its GL
    backend at import, and the default GLFW needs a display)."""
    wanted = os.environ.get("MUJOCO_GL", "").lower()
    cls = getattr(gl_context, "GLContext", None)
    module = getattr(cls, "__module__", "") or ""
    if wanted and wanted not in module:
        raise RuntimeError(
            f"mujoco picked the GL backend {module!r} but MUJOCO_GL={wanted!r}: set MUJOCO_GL "
            "(e.g. MUJOCO_GL=egl) in the environment, or import workers.sim before mujoco"
        )


class CameraRenderer:
    """Renders the scene's fixed camera at a fixed size into (H, W, 3) uint8 arrays."""

    def __init__(self, physics: SimPhysics, width: int, height: int, camera: str = scene.CAMERA_NAME):
        check_gl_backend()
        self.width, self.height, self.camera = width, height, camera
        self._renderer = mujoco.Renderer(physics.m, height=height, width=width)

    def render(self, physics: SimPhysics) -> np.ndarray:
        self._renderer.update_scene(physics.d, camera=self.camera)
        return np.array(self._renderer.render(), dtype=np.uint8, copy=True)

    def close(self) -> None:
        self._renderer.close()


def render_frame(physics: SimPhysics, width: int = 320, height: int = 240) -> np.ndarray:
    """One larger frame of the fixed camera, for looking at (not for observations)."""
    r = CameraRenderer(physics, width, height)
    try:
        return r.render(physics)
    finally:
        r.close()
