"""The image observation frames the whole cloth: a policy learns where to pick from the image, and
cannot locate an edge that lies outside it."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from workers.sim import scene
from workers.sim.policies import TEACHER_PICKERS, teacher_policy
from workers.sim.variants import TaskVariant


def pixel_coordinates(physics, points: np.ndarray, width: int, height: int) -> np.ndarray:
    """World points (M, 3) -> their (column, row) in the fixed camera's image, pinhole model:
    MuJoCo's cameras look along their -z with y up, and fovy spans the image's height."""
    cam = physics.m.camera(scene.CAMERA_NAME)
    pos, rot = physics.d.cam_xpos[cam.id], physics.d.cam_xmat[cam.id].reshape(3, 3)
    local = (points - pos) @ rot
    assert (local[:, 2] < 0).all(), "a point lies behind the camera"
    focal = 0.5 * height / math.tan(math.radians(float(cam.fovy[0])) / 2)
    col = width / 2 + focal * local[:, 0] / -local[:, 2]
    row = height / 2 - focal * local[:, 1] / -local[:, 2]
    return np.stack([col, row], axis=1)


def extreme_variants(task: str, cfg) -> list[TaskVariant]:
    """The corners of the sampler's ranges: the cloth farthest out in every direction, turned both ways."""
    turns = (-cfg.rotation_deg, 0.0, cfg.rotation_deg)
    if task == "dry_cloth":
        offsets = list(itertools.product(cfg.cloth_x_range, cfg.cloth_y_range))
    else:
        offsets = list(itertools.product((-cfg.translation, cfg.translation), repeat=2))
    return [TaskVariant(task=task, cloth_rotation_deg=r, cloth_offset=o) for o in offsets for r in turns]


@pytest.mark.parametrize("task", ["cloth_fold", "dry_cloth"])
def test_every_particle_is_in_view_at_the_extreme_variants_before_and_after_the_teacher(task, make_small_env):
    env = make_small_env(task, TEACHER_PICKERS[task], horizon=1)
    w, h = env.task.cfg.camera.width, env.task.cfg.camera.height
    margin = 0.5  # pixels: a particle on the border pixel is cut in half
    for variant in extreme_variants(task, env.task.cfg):
        start = env.reset(variant).observation["particles"]
        end = env.step(teacher_policy(task)(env, np.random.default_rng(0))).observation["particles"]
        for when, particles in (("start", start), ("after the teacher", end)):
            px = pixel_coordinates(env.physics, particles, w, h)
            inside = (px[:, 0] >= margin) & (px[:, 0] <= w - margin) & (px[:, 1] >= margin) & (px[:, 1] <= h - margin)
            assert inside.all(), (f"{task} {variant}: {int((~inside).sum())} particles out of the {w}x{h} image "
                                  f"{when}, e.g. at pixel {px[~inside][0].round(1)}")


def test_the_projection_matches_the_rendered_image(make_small_env):
    """The pinhole model above is the renderer's: the cloth's pixels lie where its particles project."""
    env = make_small_env("dry_cloth", 1, camera={"width": 64, "height": 64})
    obs = env.reset(TaskVariant(task="dry_cloth", cloth_offset=(-0.2, 0.0))).observation
    image = obs["image"].astype(int)
    orange = (image[..., 0] > 150) & (image[..., 2] < 100)  # the cloth, shaded; nothing else in the scene is
    rows, cols = np.nonzero(orange)
    px = pixel_coordinates(env.physics, obs["particles"], 64, 64)
    assert len(rows) > 50
    assert abs(cols.mean() - px[:, 0].mean()) < 2 and abs(rows.mean() - px[:, 1].mean()) < 2
