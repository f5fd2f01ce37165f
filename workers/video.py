"""Watchable videos of rollouts, rendered while they run.

The policy sees 32×32 frames, too small to judge a fold by eye, and an episode's logged states
are only its few settled steps. So the recorder renders the task's fixed camera a second time at
a larger size, and also during each pick-and-place (through the pickers' per-physics-step hook),
so the video shows the carries as well as the states the policy acted on. Recording only reads
the simulation: a recorded rollout is the same as an unrecorded one.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from workers.sim import scene
from workers.sim.env import PickPlaceEnv
from workers.sim.physics import SimPhysics
from workers.sim.render import CameraRenderer


class VideoConfig(BaseModel):
    """How rollout videos look (the offscreen buffer of every scene bounds their size)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    width: int = Field(320, ge=16, le=scene.DEBUG_FRAME[0], description="pixels")
    height: int = Field(320, ge=16, le=scene.DEBUG_FRAME[1],
                        description="pixels; equal to width keeps the policy camera's square view")
    fps: int = Field(30, ge=1)
    frame_every: int = Field(4, ge=1, description="physics steps between frames while the pickers carry")
    hold_s: float = Field(0.6, ge=0, description="seconds each state the policy acts on stays on screen")
    caption: bool = Field(True, description="write the episode, step and normalized performance on the frames")
    caption_scale: float = Field(0.6, gt=0, description="OpenCV font scale of captions; longer ones shrink to fit")
    codec: str = Field("mp4v", min_length=4, max_length=4, description="OpenCV fourcc of the .mp4 files")


class RolloutVideo:
    """Records one episode of `env` into an mp4 file: use as a context manager around it, and
    call `state` at every state the policy sees."""

    def __init__(self, env: PickPlaceEnv, path: Path, cfg: VideoConfig, title: str = ""):
        self.env, self.path, self.cfg, self.title = env, Path(path), cfg, title
        self._caption = ""
        self._physics_steps = 0
        self.frames = 0
        self._renderer: CameraRenderer | None = None
        self._writer: cv2.VideoWriter | None = None

    def __enter__(self) -> RolloutVideo:
        hook = self.env.task.pick_and_place
        if hook.on_step is not None:
            raise RuntimeError("the pickers' on_step hook is already in use: one recorder per environment")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._writer = cv2.VideoWriter(str(self.path), cv2.VideoWriter_fourcc(*self.cfg.codec), self.cfg.fps,
                                       (self.cfg.width, self.cfg.height))
        if not self._writer.isOpened():
            self._writer.release()
            raise RuntimeError(f"OpenCV cannot write {self.path} with codec {self.cfg.codec!r}")
        self._renderer = CameraRenderer(self.env.physics, self.cfg.width, self.cfg.height)
        hook.on_step = self._on_physics_step
        return self

    def __exit__(self, *exc) -> None:
        self.env.task.pick_and_place.on_step = None
        if self._renderer is not None:
            self._renderer.close()
        if self._writer is not None:
            self._writer.release()

    def state(self, step: int, normalized_performance: float) -> None:
        """Show the state the policy acts on (or the final one) for `hold_s` seconds."""
        self._caption = f"{self.title}  step {step}/{self.env.horizon}  perf {normalized_performance:+.3f}".strip()
        frame = self._render(self.env.physics)
        for _ in range(max(1, round(self.cfg.hold_s * self.cfg.fps))):
            self._write(frame)

    def _on_physics_step(self, physics: SimPhysics) -> None:
        self._physics_steps += 1
        if self._physics_steps % self.cfg.frame_every == 0:
            self._write(self._render(physics))

    def _render(self, physics: SimPhysics) -> np.ndarray:
        bgr = cv2.cvtColor(self._renderer.render(physics), cv2.COLOR_RGB2BGR)
        if self.cfg.caption and self._caption:
            margin = max(2, self.cfg.width // 40)
            (w, h), _ = cv2.getTextSize(self._caption, cv2.FONT_HERSHEY_SIMPLEX, 1.0, 1)
            font = min(self.cfg.caption_scale, (self.cfg.width - 2 * margin) / w)
            origin = (margin, margin + round(h * font))
            for color, thickness in (((0, 0, 0), 3), ((255, 255, 255), 1)):
                cv2.putText(bgr, self._caption, origin, cv2.FONT_HERSHEY_SIMPLEX, font, color, thickness, cv2.LINE_AA)
        return bgr

    def _write(self, bgr: np.ndarray) -> None:
        self._writer.write(bgr)
        self.frames += 1
