"""Actions moved with a shifted image: checked against MuJoCo's own renderer, and wired into
DMfD's update so that an unshifted image leaves every update as it was."""

from __future__ import annotations

import contextlib

import mujoco
import numpy as np
import pytest
import torch
from pydantic import ValidationError

from workers.models.action_shift import ActionShift
from workers.models.dmfd import Agent, DMfDConfig, Dims, ReplayBuffer, prefill, random_shift
from workers.models.image_policy import Actor, ActorConfig, ImagePolicy, PolicyConfig, atanh, images_to_tensor
from workers.sim import default_task_config, make_env
from workers.sim.config import Bounds, CameraConfig
from workers.sim.render import CameraRenderer

from tests.models.test_dmfd import SMALL

SIDE = 64
#: The boxes' own camera, and DryCloth's oblique one (35 degrees down, from the side).
CAMERAS = {"three_boxes": {}, "dry_cloth": default_task_config("dry_cloth").camera.model_dump(exclude={"width", "height"})}


@contextlib.contextmanager
def _boxes(cfg):
    """The boxes' env, reset, and a renderer of its camera at the config's size."""
    with make_env(cfg, 1, seed=0) as env:
        env.reset()
        with contextlib.closing(CameraRenderer(env.physics, cfg.camera.width, cfg.camera.height)) as renderer:
            yield env, renderer


def _render_one_box(env, renderer: CameraRenderer, position: np.ndarray) -> np.ndarray:
    """The image with box 0 at ``position`` and the other boxes out of sight."""
    physics = env.physics
    for i, body in enumerate(env.task.box_ids(physics)):
        physics.set_free_body(body, position if i == 0 else np.array([5.0, 5.0, -3.0]))
    mujoco.mj_forward(physics.m, physics.d)
    return renderer.render(physics)


def _box_pixel(env, renderer: CameraRenderer, position: np.ndarray, near: np.ndarray) -> np.ndarray:
    """Where the rendered red box appears (pixel centroid, right and down from the image centre);
    only pixels near the expected place count (a goal marker is red too)."""
    image = _render_one_box(env, renderer, position).astype(int)
    rows, cols = np.nonzero((image[..., 0] > 150) & (image[..., 1] < 100) & (image[..., 2] < 100))
    centred = np.stack([cols, rows], axis=1) - (SIDE - 1) / 2
    centred = centred[np.linalg.norm(centred - near, axis=1) < 8]
    assert len(centred) > 4, "the box is not in view"
    return centred.mean(axis=0)


@pytest.mark.parametrize("camera", CAMERAS)
def test_a_point_moved_by_a_shift_is_rendered_that_many_pixels_away(camera):
    cfg = default_task_config("three_boxes", camera={**CAMERAS[camera], "width": SIDE, "height": SIDE, "render": False})
    shifter = ActionShift(cfg.camera, cfg.action_bounds)
    start = torch.tensor([cfg.camera.lookat[0] + 0.03, cfg.camera.lookat[1] - 0.02, cfg.boxes.size / 2])
    with _boxes(cfg) as (env, renderer):
        seen = _box_pixel(env, renderer, start.numpy(), shifter.pixels(start).numpy())
        assert np.linalg.norm(seen - shifter.pixels(start).numpy()) < 1.0  # the projection itself
        for shift in ([3.0, 0.0], [0.0, 3.0], [-2.0, 2.0]):
            moved = shifter.points_at(shifter.pixels(start) + torch.tensor(shift), start[2])
            assert float(moved[2]) == pytest.approx(float(start[2]))  # it stays at its height
            assert np.linalg.norm(moved.numpy()[:2] - start.numpy()[:2]) > 0.02  # and did move
            after = _box_pixel(env, renderer, moved.numpy(), seen + np.array(shift))
            assert np.allclose(after - seen, shift, atol=0.6), (shift, after - seen)


def test_shifting_back_returns_the_actions_and_no_shift_changes_nothing():
    cfg = default_task_config("dry_cloth")
    shifter = ActionShift(cfg.camera, cfg.action_bounds)
    actions = torch.rand(64, 12, generator=torch.Generator().manual_seed(0)) * 1.2 - 0.6  # 2 pickers, inside
    shift = torch.randint(-2, 3, (64, 2), generator=torch.Generator().manual_seed(1)).float()
    moved = shifter(actions, shift)
    assert (moved - actions).abs().max() > 0.05
    inside = (moved.abs() < 1).all(dim=1)  # clipped onto a bound, a point cannot come back
    assert inside.sum() > 32
    assert torch.allclose(shifter(moved, -shift)[inside], actions[inside], atol=1e-5)
    assert torch.allclose(shifter(actions, torch.zeros(64, 2)), actions, atol=1e-6)
    heights = shifter.world_points(actions)[..., 2]
    assert torch.allclose(shifter.world_points(moved)[..., 2][inside], heights[inside], atol=1e-6)


def test_a_camera_below_the_action_bounds_is_refused_where_the_option_is_set():
    low = CameraConfig(lookat=(0.0, 0.0, 0.0), distance=0.2, elevation_deg=-10.0)
    bounds = Bounds(low=(-0.5, -0.5, 0.0), high=(0.5, 0.5, 0.4))
    with pytest.raises(ValueError, match=r"camera above every action point.*height 0\.035 m.*reach 0\.400 m"):
        ActionShift(low, bounds)
    env = default_task_config("three_boxes", camera=low.model_dump(), action_bounds=bounds.model_dump())
    with pytest.raises(ValidationError, match="camera above every action point"):
        DMfDConfig(**{**SMALL, "env": env, "shift_actions": True})
    assert not DMfDConfig(**{**SMALL, "env": env}).shift_actions


def _updated(cfg: DMfDConfig, demos) -> dict[str, torch.Tensor]:
    agent = Agent(cfg, Dims(12, 6), seed=0, device=torch.device("cpu"))
    buffer = ReplayBuffer(100, 32, 12, 6)
    prefill(buffer, demos, cfg, (0, 1, 2))
    for _ in range(3):
        agent.update(buffer)
    return agent.actor.state_dict()


def test_shifted_actions_change_the_update_only_where_the_image_moved(demos):
    plain = _updated(DMfDConfig(**{**SMALL, "buffer_size": 100, "image_pad": 0}), demos)
    unshifted = _updated(DMfDConfig(**{**SMALL, "buffer_size": 100, "image_pad": 0, "shift_actions": True}), demos)
    assert all(torch.allclose(plain[k], unshifted[k], atol=1e-5) for k in plain)
    padded = _updated(DMfDConfig(**{**SMALL, "buffer_size": 100}), demos)
    shifted = _updated(DMfDConfig(**{**SMALL, "buffer_size": 100, "shift_actions": True}), demos)
    assert any(not torch.allclose(padded[k], shifted[k], atol=1e-5) for k in padded)


def _cloned_pick_slopes(images: np.ndarray, actions: torch.Tensor, held_out: np.ndarray, truth: torch.Tensor,
                        shifter: ActionShift | None) -> np.ndarray:
    """Clone an actor on pad-2 shifted images (labels moved with them when ``shifter`` is given);
    the slope of its held-out picks against the true ones, per horizontal axis."""
    torch.manual_seed(1)
    gen = torch.Generator().manual_seed(2)
    actor = Actor(PolicyConfig(num_pickers=1, actor=ActorConfig(hidden=(64,), encoder={"conv_channels": 16})))
    optimizer = torch.optim.Adam(actor.parameters(), lr=1e-3)
    x = images_to_tensor(images)
    for _ in range(400):
        idx = torch.randint(0, len(x), (64,), generator=gen)
        shifted, shift = random_shift(x[idx], 2, gen)
        labels = actions[idx] if shifter is None else shifter(actions[idx], shift)
        loss = -actor(shifted).log_prob(atanh(labels, 1e-2)).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    picks = ImagePolicy(actor).act(held_out)
    return np.array([np.polyfit(truth[:, axis].numpy(), picks[:, axis], 1)[0] for axis in (0, 1)])


def test_labels_that_move_with_the_image_keep_a_cloned_policy_from_shrinking_its_picks_to_the_middle():
    """Twenty images of a box spread like DryCloth's cloth, seen by DryCloth's camera (a 2-pixel
    shift there is 6-10 cm on the ground, against a 15 x 20 cm spread of the variants): with
    fixed labels the cloned picks regress towards the middle (slope 0.6-0.8 in three seeds of
    this scratch set-up), with moved labels they follow the box (1.0-1.1)."""
    dry = default_task_config("dry_cloth")
    cfg = default_task_config("three_boxes", camera={**CAMERAS["dry_cloth"], "render": False},
                              action_bounds=dry.action_bounds.model_dump())
    shifter = ActionShift(cfg.camera, cfg.action_bounds)
    rng = np.random.default_rng(0)
    x_range, y_range = (dry.cloth_x_range[0] - 0.05, dry.cloth_x_range[1] + 0.05), dry.cloth_y_range
    points = torch.tensor([[rng.uniform(*x_range), rng.uniform(*y_range), cfg.boxes.size / 2] for _ in range(60)],
                          dtype=torch.float32)
    place = torch.tensor([[0.2, 0.0, 0.3]]).expand(60, 3)
    actions = shifter.normalized(torch.stack([points, place], dim=1))
    with _boxes(cfg) as (env, renderer):
        images = np.stack([_render_one_box(env, renderer, p.numpy()) for p in points])
    train, test = slice(0, 20), slice(20, 60)
    plain = _cloned_pick_slopes(images[train], actions[train], images[test], actions[test], None)
    moved = _cloned_pick_slopes(images[train], actions[train], images[test], actions[test], shifter)
    assert plain.mean() < 0.85, plain
    assert 0.9 < moved.mean() < 1.2, moved
    assert (np.abs(moved - 1) < np.abs(plain - 1)).all(), (plain, moved)
