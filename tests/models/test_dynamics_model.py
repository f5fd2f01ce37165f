"""The forward model itself: shapes, learning, persistence, and the normalization's invariance."""

from __future__ import annotations

import sys
import typing

import numpy as np
import pytest
import torch

from tests.models.conftest import BOXES, random_batch, small_config
from workers.models import dynamics
from workers.models.dynamics import Architecture, DynamicsModel, Head, Loss, displacement_loss, load_model, save_model

VARIANTS = [(a, h) for a in typing.get_args(Architecture) for h in typing.get_args(Head)]
#: Learnt grasp rule, and told it (a radius that, in ``random_batch``'s clouds, some picks are within and some not).
GRASP_RADII = [None, 0.05]


@pytest.mark.parametrize("grasp_radius", GRASP_RADII)
@pytest.mark.parametrize(("architecture", "head"), VARIANTS)
def test_shapes_of_every_architecture_and_head(architecture, head, grasp_radius):
    cfg = small_config(architecture=architecture, head=head, grasp_radius=grasp_radius)
    model = DynamicsModel(cfg)
    particles, actions = random_batch(cfg, batch=5, steps=3)
    delta, state = model(particles[:, :-1], actions)
    assert delta.shape == (5, 3, cfg.num_particles, 3)
    if architecture == "cnn":
        assert state is None
    else:
        assert [s.shape for s in state] == [(1, 5, cfg.hidden_size)] * 2
    assert model.rollout(particles[:, 0], actions).shape == (5, 3, cfg.num_particles, 3)


@pytest.mark.parametrize("grasp_radius", GRASP_RADII)
@pytest.mark.parametrize("architecture", ["cnn_lstm", "lstm"])
def test_the_split_lstm_steps_equal_nn_lstm(architecture, grasp_radius):
    """One-step calls take the split-product path, from the zero state and from a carried one;
    a three-step call runs nn.LSTM. Every step, and the state handed on, must agree."""
    torch.manual_seed(0)
    cfg = small_config(architecture=architecture, grasp_radius=grasp_radius)
    model = DynamicsModel(cfg)
    particles, actions = random_batch(cfg, batch=5, steps=3)
    with torch.no_grad():
        together, last = model(particles[:, :3], actions)  # nn.LSTM over three steps
        state = None
        for t in range(3):  # the split path, its state carried from step to step
            step, state = model(particles[:, t:t + 1], actions[:, t:t + 1], state)
            torch.testing.assert_close(step[:, 0], together[:, t], atol=1e-6, rtol=1e-5)
    for mine, reference in zip(state, last):
        torch.testing.assert_close(mine, reference, atol=1e-6, rtol=1e-5)


@pytest.mark.parametrize("grasp_radius", GRASP_RADII)
@pytest.mark.parametrize("architecture", typing.get_args(Architecture))
def test_one_shared_start_encoding_equals_one_per_candidate(architecture, grasp_radius):
    torch.manual_seed(0)
    cfg = small_config(architecture=architecture, grasp_radius=grasp_radius)
    model = DynamicsModel(cfg)
    particles, actions = random_batch(cfg, batch=6, steps=3)
    start = particles[:1, 0].expand(6, -1, -1)
    with torch.no_grad():
        shared = model.rollout(start, actions, model.encode(particles[:1, 0]))
        each = model.rollout(start.clone(), actions)
    torch.testing.assert_close(shared, each, atol=1e-6, rtol=1e-5)


@pytest.mark.parametrize("grasp_radius", GRASP_RADII)
def test_a_model_told_the_grasp_rule_carries_nothing_from_beyond_the_radius(grasp_radius):
    """A carry head fixed to share everything (and no residual) carries the grasped box to the
    place point; when the pick lies 7 cm from the nearest box and the model knows the 5 cm
    radius, nothing moves, as in the simulator. A model not told the rule carries it anyway."""
    cfg = small_config(num_particles=3, conv_layers=4, grasp_radius=grasp_radius)
    model = DynamicsModel(cfg)
    last = model.head.body[-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.copy_(torch.tensor([0.0, 0.0, 0.0, 30.0, 30.0, 30.0]))
    low, high = torch.tensor(cfg.action_low), torch.tensor(cfg.action_high)
    normalized = lambda w: 2 * (torch.tensor(w) - low) / (high - low) - 1  # noqa: E731
    boxes = torch.tensor([[[0.1, 0.0, 0.025], [-0.1, 0.0, 0.025], [0.3, 0.2, 0.025]]])
    place = (-0.2, 0.1, 0.025)
    for pick, grasps in (((0.13, 0.0, 0.025), True), ((0.17, 0.0, 0.025), grasp_radius is None)):
        action = torch.cat([normalized(pick), normalized(place)])[None, None]
        with torch.no_grad():
            delta, _ = model(boxes[:, None], action)
        expected = (torch.tensor(place) - boxes[0, 0]).expand(3, 3) if grasps else torch.zeros(3, 3)
        torch.testing.assert_close(delta[0, 0], expected, atol=1e-6, rtol=0)


def test_a_grasped_scope_carries_only_the_held_box():
    """The carry head fixed to share everything (and no residual): with the patch scope every
    box follows the offset of the one grasped; with the grasped scope only that box does, and
    the others stay exactly where they are."""
    cfg = small_config(num_particles=3, conv_layers=4, grasp_radius=0.05)
    boxes = torch.tensor([[[0.1, 0.0, 0.025], [-0.1, 0.0, 0.025], [0.3, 0.2, 0.025]]])
    low, high = torch.tensor(cfg.action_low), torch.tensor(cfg.action_high)
    pick, place = torch.tensor([0.12, 0.0, 0.025]), torch.tensor([-0.2, 0.1, 0.025])
    action = torch.cat([2 * (pick - low) / (high - low) - 1, 2 * (place - low) / (high - low) - 1])[None, None]

    def delta(**overrides) -> torch.Tensor:
        model = DynamicsModel(cfg.model_copy(update=overrides))
        last = model.head.body[-1]
        with torch.no_grad():
            last.weight.zero_()
            last.bias.copy_(torch.tensor([0.0] * 3 + [30.0] * 3))
            return model(boxes[:, None], action)[0][0, 0]

    offset = place - boxes[0, 0]
    torch.testing.assert_close(delta(), offset.expand(3, 3), atol=1e-6, rtol=0)
    grasped = delta(carry_scope="grasped")
    torch.testing.assert_close(grasped[0], offset, atol=1e-6, rtol=0)
    assert torch.all(grasped[1:] == 0)


def test_with_two_pickers_every_held_box_may_take_either_pickers_offset():
    """Shares fixed at 1: the boxes the two pickers hold (0 and 2) each move by both offsets,
    the box neither holds not at all."""
    cfg = small_config(num_particles=3, conv_layers=4, num_pickers=2, grasp_radius=0.05, carry_scope="grasped")
    boxes = torch.tensor([[[0.1, 0.0, 0.025], [-0.1, 0.0, 0.025], [0.3, 0.2, 0.025]]])
    low, high = torch.tensor(cfg.action_low), torch.tensor(cfg.action_high)
    points = torch.tensor([[0.12, 0.0, 0.025], [0.3, 0.18, 0.025], [-0.2, 0.1, 0.025], [0.0, -0.3, 0.025]])
    action = (2 * (points - low) / (high - low) - 1).flatten()[None, None]  # picks 0 and 1, then places 0 and 1
    model = DynamicsModel(cfg)
    last = model.head.body[-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.copy_(torch.tensor([0.0] * 3 + [30.0] * 6))
        moved = model(boxes[:, None], action)[0][0, 0]
    both = (points[2] - boxes[0, 0]) + (points[3] - boxes[0, 2])
    torch.testing.assert_close(moved[[0, 2]], both.expand(2, 3), atol=1e-6, rtol=0)
    assert torch.all(moved[1] == 0)


def test_the_output_scale_bounds_the_dense_head():
    cfg = small_config(head="dense", displacement_scale=(0.01, 0.02, 0.03))
    particles, actions = random_batch(cfg)
    delta, _ = DynamicsModel(cfg)(particles[:, :-1], actions)
    assert torch.all(delta.abs() <= torch.tensor(cfg.displacement_scale) + 1e-7)


def test_three_boxes_fit_through_the_cnn():
    """Padding keeps a sequence of three from vanishing under four conv layers."""
    cfg = small_config(num_particles=3, conv_layers=4)
    particles, actions = random_batch(cfg)
    assert DynamicsModel(cfg)(particles[:, :-1], actions)[0].shape == (4, 3, 3, 3)


@pytest.mark.parametrize("architecture", typing.get_args(Architecture))
@pytest.mark.parametrize("loss", typing.get_args(Loss))
def test_a_gradient_step_lowers_the_loss_on_a_fixed_batch(architecture, loss):
    torch.manual_seed(0)
    cfg = small_config(architecture=architecture)
    model = DynamicsModel(cfg)
    particles, actions = random_batch(cfg, batch=8)
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    before = displacement_loss(model, particles, actions, loss)
    optimizer.zero_grad()
    before.backward()
    optimizer.step()
    assert displacement_loss(model, particles, actions, loss).item() < before.item()


def test_the_distance_loss_is_the_mean_particle_distance():
    cfg = small_config(position_scale=0.5)
    model = DynamicsModel(cfg)
    particles, actions = random_batch(cfg, steps=1)
    with torch.no_grad():
        delta, _ = model(particles[:, :1], actions)
        distance = (particles[:, :1] + delta - particles[:, 1:]).norm(dim=-1).mean() / cfg.position_scale
        torch.testing.assert_close(displacement_loss(model, particles, actions, "distance"), distance)


@pytest.mark.parametrize("head", typing.get_args(Head))
def test_the_model_overfits_a_few_real_box_episodes(box_episodes, head):
    torch.manual_seed(0)
    particles, actions = (torch.from_numpy(a) for a in box_episodes)
    cfg = small_config(num_particles=3, head=head, position_scale=0.13, displacement_scale=(0.5, 0.3, 0.05),
                       action_low=BOXES.action_bounds.low, action_high=BOXES.action_bounds.high,
                       hidden_size=32, head_hidden=32)
    model = DynamicsModel(cfg)
    optimizer = torch.optim.Adam(model.parameters(), lr=3e-3)
    first = displacement_loss(model, particles, actions).item()
    for _ in range(300):
        loss = displacement_loss(model, particles, actions)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    assert loss.item() < 0.05 * first


def test_save_and_load_give_identical_predictions(tmp_path):
    torch.manual_seed(0)
    cfg = small_config()
    model = DynamicsModel(cfg).eval()
    with torch.no_grad():  # perturb everything, the learned output scale included
        for p in model.parameters():
            p.add_(0.01 * torch.randn_like(p))
    save_model(model, tmp_path)
    loaded = load_model(tmp_path)
    assert loaded.cfg == cfg
    particles, actions = random_batch(cfg)
    with torch.no_grad():
        torch.testing.assert_close(loaded.rollout(particles[:, 0], actions), model.rollout(particles[:, 0], actions),
                                   rtol=0, atol=0)
    assert set(torch.load(tmp_path / "model.pt", weights_only=True)) == set(model.state_dict())


@pytest.mark.skipif(dynamics._onednn_linear is None, reason="this torch has no oneDNN linear")
def test_a_big_batch_takes_onednns_kernel_and_predicts_what_torchs_default_one_does(monkeypatch):
    """Above ``ONEDNN_MIN_ROWS`` candidate-particles the head's matmuls go through oneDNN (counted
    here), with autograd on through torch's own ops; the predictions agree either way."""
    torch.manual_seed(0)
    cfg = small_config(num_particles=256, head_hidden=32, head_layers=3)
    model = DynamicsModel(cfg).eval()
    particles, actions = random_batch(cfg, batch=2 * dynamics.ONEDNN_MIN_ROWS // 256, steps=2)
    calls = []
    onednn = dynamics._onednn_linear
    monkeypatch.setattr(dynamics, "_onednn_linear", lambda *a: calls.append(a[0].shape) or onednn(*a))
    with torch.inference_mode():
        fast = model.rollout(particles[:, 0], actions, model.encode(particles[:1, 0]))
    assert calls and all(rows >= dynamics.ONEDNN_MIN_ROWS for rows, _ in calls)
    monkeypatch.setattr(dynamics, "ONEDNN_MIN_ROWS", sys.maxsize)
    with torch.inference_mode():
        default = model.rollout(particles[:, 0], actions, model.encode(particles[:1, 0]))
    torch.testing.assert_close(fast, default, rtol=1e-5, atol=1e-6)

    monkeypatch.setattr(dynamics, "ONEDNN_MIN_ROWS", 1)
    calls.clear()
    delta, _ = model(particles[:, :-1], actions)
    assert not calls and delta.requires_grad


def test_predictions_do_not_depend_on_where_the_cloth_lies():
    """Without the centroid as an input, moving the cloth and the action's points together
    moves the prediction with them."""
    torch.manual_seed(0)
    cfg = small_config(centroid_input=False)
    model = DynamicsModel(cfg).eval()
    particles, actions = random_batch(cfg, batch=3, steps=1)
    actions = actions.clamp(-0.5, 0.5)
    shift = torch.tensor([0.1, -0.05, 0.02])
    span = torch.tensor(cfg.action_high) - torch.tensor(cfg.action_low)
    shifted_actions = actions + (2 * shift / span).repeat(2 * cfg.num_pickers)
    with torch.no_grad():
        a, _ = model(particles[:, :1], actions)
        b, _ = model(particles[:, :1] + shift, shifted_actions)
    torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-4)


def test_rollout_feeds_each_prediction_back(box_episodes):
    cfg = small_config(num_particles=3)
    model = DynamicsModel(cfg).eval()
    start, actions = (torch.from_numpy(np.ascontiguousarray(a)) for a in (box_episodes[0][:, 0], box_episodes[1]))
    with torch.no_grad():
        out = model.rollout(start, actions)
        positions, state = start, None
        for t in range(actions.shape[1]):
            delta, state = model(positions[:, None], actions[:, t:t + 1], state)
            positions = positions + delta[:, 0]
            torch.testing.assert_close(out[:, t], positions)



@pytest.mark.parametrize("architecture", typing.get_args(Architecture))
def test_where_no_picker_holds_anything_nothing_moves_and_the_rest_predict_as_alone(architecture):
    """Told the grasp rule and ``still_without_grasp``, a step whose picks all lie beyond the
    radius predicts exactly no motion (the simulator runs no physics for it), whatever the
    untrained residual says; the steps that hold something in the same batch predict what they
    predict alone, and what they predict without the option."""
    torch.manual_seed(0)
    cfg = small_config(architecture=architecture, grasp_radius=0.05, still_without_grasp=True)
    model = DynamicsModel(cfg)
    particles, actions = random_batch(cfg, batch=6, steps=2)
    low, high = torch.tensor(cfg.action_low), torch.tensor(cfg.action_high)
    actions[1::2, 0, :3] = 2 * (particles[1::2, 0, 0] - low) / (high - low) - 1  # on a particle
    actions[::2, 0, :3] = torch.tensor([1.0, 1.0, 1.0])  # a corner of the bounds: 0.5 m from every particle
    with torch.no_grad():
        together = model.rollout(particles[:, 0], actions)
        alone = torch.cat([model.rollout(particles[i:i + 1, 0], actions[i:i + 1]) for i in range(6)])
        residual = DynamicsModel(cfg.model_copy(update={"still_without_grasp": False}))
        residual.load_state_dict(model.state_dict())
        moved = residual.rollout(particles[:, 0], actions)
    torch.testing.assert_close(together, alone, atol=1e-6, rtol=1e-5)
    assert torch.equal(together[::2, 0], particles[::2, 0])
    assert not torch.equal(together[1::2, 0], particles[1::2, 0])
    torch.testing.assert_close(moved[1::2, 0], together[1::2, 0], atol=1e-6, rtol=1e-5)  # what holds predicts the same
    assert not torch.equal(moved[::2, 0], particles[::2, 0])  # without the option the residual still moves them
