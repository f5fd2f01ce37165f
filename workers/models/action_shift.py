"""Pick-and-place actions moved with the image content, for shift-augmented images.

DMfD's augmentation shifts each image by a few pixels. Left alone, the action labels do not
move with it, so the actor learns that a cloth seen a few pixels away still calls for the same
pick. That blurs the one thing a pick-and-place policy must get right: where the thing to pick
lies. It is the errors-in-variables bias of a regression whose input is noisy: the fitted map
shrinks towards the mean, so the actor's picks fall short on variants far from the middle of
the task's range. Moving each label with the content keeps the augmentation's variety while the
label stays true to the image.

A shift of the image corresponds to no real scene exactly; the one used here is the scene
moved horizontally. Each pick or place point keeps its height and moves along that horizontal
plane to where the ray through its shifted pixel meets it. A cloth lying on the ground thus
stays on the ground, 5 cm away for a one-pixel shift where a camera looks down at 35°, instead
of the 1.6 cm a move parallel to the image plane would give. The map from a point's pixel to
its height's plane is exact for a pinhole camera, so shifting back by the opposite pixels
returns the point (before the action bounds clip it).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from workers.sim.config import Bounds, CameraConfig
from workers.sim.scene import camera_frame


class ActionShift:
    """Moves normalized actions ``[pick xyz × k, place xyz × k]`` by image-content shifts."""

    def __init__(self, camera: CameraConfig, bounds: Bounds, device: torch.device | str = "cpu"):
        pos, right, up = camera_frame(camera)
        if not pos[2] > bounds.high[2]:
            raise ValueError(f"shifting actions with the image needs the camera above every action point: the camera "
                             f"is at height {pos[2]:.3f} m, the action bounds reach {bounds.high[2]:.3f} m")
        forward = np.cross(up, right)
        self.pos, self.right, self.up, self.forward, self.low, self.high = (
            torch.as_tensor(np.asarray(v, dtype=np.float32), device=device)
            for v in (pos, right, up, forward, bounds.low, bounds.high))
        #: pixels per unit of the image plane at unit depth (MuJoCo's fovy is vertical)
        self.focal = camera.height / 2 / math.tan(math.radians(camera.fovy_deg) / 2)

    def world_points(self, actions: torch.Tensor) -> torch.Tensor:
        """(B, 6k) normalized -> (B, 2k, 3) metres."""
        unit = actions.reshape(actions.shape[0], -1, 3)
        return self.low + (unit + 1.0) * 0.5 * (self.high - self.low)

    def normalized(self, points: torch.Tensor) -> torch.Tensor:
        """(B, 2k, 3) metres -> (B, 6k) normalized, clipped to the action bounds."""
        unit = 2.0 * (points - self.low) / (self.high - self.low) - 1.0
        return unit.clamp(-1.0, 1.0).reshape(points.shape[0], -1)

    def pixels(self, points: torch.Tensor) -> torch.Tensor:
        """(..., 3) metres -> (..., 2) pixels (right, down) from the image centre."""
        q = points - self.pos
        depth = q @ self.forward
        return torch.stack([q @ self.right, -(q @ self.up)], dim=-1) * (self.focal / depth.unsqueeze(-1))

    def points_at(self, pixels: torch.Tensor, heights: torch.Tensor) -> torch.Tensor:
        """(..., 2) pixels and (...) heights -> (..., 3) the points at those heights seen there."""
        ray = (self.forward + (pixels[..., :1] * self.right - pixels[..., 1:] * self.up) / self.focal)
        scale = (heights - self.pos[2]) / ray[..., 2]
        return self.pos + scale.unsqueeze(-1) * ray

    def __call__(self, actions: torch.Tensor, shift: torch.Tensor) -> torch.Tensor:
        """(B, 6k) normalized actions and (B, 2) content shifts in pixels (right, down) -> the
        actions whose points appear that far from where the given ones do, at the same heights."""
        points = self.world_points(actions)
        moved = self.points_at(self.pixels(points) + shift.unsqueeze(1), points[..., 2])
        return self.normalized(moved)
