"""DMfD's pieces on hand-made batches and real ThreeBoxes demonstrations: the loss terms, the
augmentation, the buffer's pre-fill and the target critics' Polyak update."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from pydantic import ValidationError

from workers.models.dmfd import (
    Agent, DMfDConfig, Dims, ReplayBuffer, TwinCritic, actor_losses, advantage_weights, episode_states, polyak_update,
    prefill, random_shift,
)
from workers.models.image_policy import (
    Actor, ActorConfig, EncoderConfig, ImagePolicy, PolicyConfig, SpatialSoftArgmax, SquashedMixture, atanh,
    images_to_tensor,
)
from workers.sim import default_task_config, make_env
from workers.sim.variants import TaskVariant

BOXES = default_task_config("three_boxes")
SMALL = dict(env=BOXES, actor={"hidden": (16,), "encoder": {"conv_channels": 8}}, critic_hidden=(16,),
             critic_encoder={"conv_channels": 8}, batch_size=4, buffer_size=64)


def small(**overrides) -> DMfDConfig:
    return DMfDConfig(**{**SMALL, **overrides})


def _batch(n: int = 4, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return torch.rand(n, 3, 32, 32, generator=g), torch.rand(n, 12, generator=g)


def test_actor_loss_mixes_the_two_terms_with_the_configured_weight():
    torch.manual_seed(0)
    images, states = _batch()
    actions = torch.rand(4, 6) * 2 - 1
    for w_e in (0.0, 0.1, 0.7):
        cfg = small(exploration_weight=w_e)
        actor, critic = Actor(cfg.policy_config()), TwinCritic(cfg, 12, 6).requires_grad_(False)
        features = critic.encoder(images)
        torch.manual_seed(1)
        out = actor_losses(actor, critic, actor.encoder.convs(images), features, states, actions, cfg)
        assert out["weights"].sum().item() == pytest.approx(1.0, abs=1e-6)
        assert out["loss"].item() == pytest.approx(((1 - w_e) * out["l_a"] + w_e * out["l_e"]).item(), rel=1e-5)
    sac = small(demos="none", exploration_weight=0.1, pretrain_exploration_weight=0.0)
    assert sac.effective_exploration_weight() == 1.0 and sac.demo_weights == {}
    assert sac.effective_exploration_weight(pretraining=True) == 1.0


def test_pretraining_updates_mix_the_terms_with_their_own_weight_and_later_updates_with_w_e():
    torch.manual_seed(0)
    images, states = _batch()
    actions = torch.rand(4, 6) * 2 - 1
    cfg = small(exploration_weight=0.1, pretrain_exploration_weight=0.0)
    actor, critic = Actor(cfg.policy_config()), TwinCritic(cfg, 12, 6).requires_grad_(False)
    features = critic.encoder(images)
    for pretraining, w_e in ((True, 0.0), (False, 0.1)):
        torch.manual_seed(1)
        out = actor_losses(actor, critic, actor.encoder.convs(images), features, states, actions, cfg,
                           pretraining=pretraining)
        assert out["loss"].item() == pytest.approx(((1 - w_e) * out["l_a"] + w_e * out["l_e"]).item(), rel=1e-5)
    assert out["l_e"].item() != pytest.approx(out["l_a"].item())  # the two mixes differ
    assert small(exploration_weight=0.3).effective_exploration_weight(pretraining=True) == 0.3  # None: w_E


def test_actions_on_a_bound_are_read_just_inside_it_so_their_gradient_stays_bounded():
    torch.manual_seed(0)
    images, states = _batch()
    inside = torch.full((4, 6), 0.5)
    on_bound = inside.clone()
    on_bound[:, 5] = -1.0  # a planner's clip: the place height on the floor
    grads = {}
    for edge in (1e-6, 1e-2):
        cfg = small(exploration_weight=0.0, action_edge=edge)
        torch.manual_seed(1)
        actor, critic = Actor(cfg.policy_config()), TwinCritic(cfg, 12, 6).requires_grad_(False)
        features = critic.encoder(images)
        for name, actions in (("inside", inside), ("bound", on_bound)):
            actor.zero_grad()
            actor_losses(actor, critic, actor.encoder.convs(images), features, states, actions, cfg)["loss"].backward()
            grads[edge, name] = torch.cat([p.grad.flatten() for p in actor.parameters() if p.grad is not None]).norm()
    # one target on the bound multiplies the gradient far less when it is read 1e-2 inside
    assert grads[1e-2, "bound"] / grads[1e-2, "inside"] < 0.5 * grads[1e-6, "bound"] / grads[1e-6, "inside"]
    assert atanh(torch.tensor([-1.0]), 1e-2).item() == pytest.approx(-math.atanh(1 - 1e-2))


def test_a_buffer_action_that_beats_the_policy_gets_more_weight_and_more_likelihood():
    weights = advantage_weights(torch.tensor([2.0, 0.0, -1.0]), torch.tensor([0.0, 0.0, 0.0]), temperature=2.0)
    assert weights[0] > weights[1] > weights[2]
    assert (weights[0] / weights[1]).item() == pytest.approx(np.exp(1.0), rel=1e-5)

    # A critic that values pick x (action dim 0): Q = 5 (a_0 + 1), whatever the image and state.
    cfg = small(exploration_weight=0.0, critic_hidden=(1,))
    critic = TwinCritic(cfg, 12, 6)
    with torch.no_grad():
        for q in (critic.q1, critic.q2):
            q[0].weight.zero_()
            q[0].weight[0, cfg.critic_encoder.feature_dim + 12] = 1.0
            q[0].bias.fill_(1.0)
            q[2].weight.fill_(5.0)
            q[2].bias.zero_()
    critic.requires_grad_(False)
    torch.manual_seed(0)
    actor = Actor(cfg.policy_config())
    image = torch.rand(1, 3, 32, 32).expand(2, -1, -1, -1)  # one observation, two buffer actions
    states = torch.zeros(2, 12)
    good, bad = [0.8] + [0.0] * 5, [-0.8] + [0.0] * 5
    actions = torch.tensor([good, bad])
    features = critic.encoder(image)

    def log_likelihoods() -> torch.Tensor:
        with torch.no_grad():
            return actor(image).log_prob(atanh(actions))

    before = log_likelihoods()
    out = actor_losses(actor, critic, actor.encoder.convs(image), features, states, actions, cfg)
    assert out["weights"][0] > 0.9 > 0.1 > out["weights"][1]
    optimizer = torch.optim.SGD(actor.parameters(), lr=0.05)
    optimizer.zero_grad()
    out["loss"].backward()
    optimizer.step()
    after = log_likelihoods()
    assert after[0] > before[0] and after[0] - before[0] > after[1] - before[1]


def test_the_squashed_mixture_density_is_the_weighted_gaussians_through_tanh():
    g = torch.Generator().manual_seed(0)
    means, log_std = torch.randn(3, 2, 4, generator=g), torch.randn(2, 4, generator=g) * 0.3
    logits, u = torch.randn(3, 2, generator=g), torch.randn(3, 4, generator=g)
    jacobian = torch.log(1 - torch.tanh(u) ** 2).sum(-1)

    def gaussian(k: int) -> torch.Tensor:
        return torch.distributions.Normal(means[:, k], log_std[k].exp()).log_prob(u).sum(-1)

    single = SquashedMixture(torch.zeros(3, 1), means[:, :1], log_std[:1])
    assert torch.allclose(single.log_prob(u), gaussian(0) - jacobian, atol=1e-5)
    w = torch.softmax(logits, -1)
    expected = torch.log(w[:, 0] * gaussian(0).exp() + w[:, 1] * gaussian(1).exp()) - jacobian
    assert torch.allclose(SquashedMixture(logits, means, log_std).log_prob(u), expected, atol=1e-5)
    mixture = SquashedMixture(torch.tensor([[0.0, 5.0]]).expand(3, -1), means, log_std)
    assert torch.equal(mixture.mode(), means[:, 1])


def test_a_mixture_policy_keeps_two_demonstrated_actions_apart_where_one_gaussian_averages_them():
    """One image, two equally good demonstrated actions (pick x at +0.8 or -0.8): the single
    Gaussian's deterministic action falls between them, the two-component mixture's on one."""
    pixels = np.random.default_rng(0).integers(0, 256, (32, 32, 3), dtype=np.uint8)
    image = images_to_tensor(pixels[None]).expand(2, -1, -1, -1)
    actions = torch.tensor([[0.8] + [0.0] * 5, [-0.8] + [0.0] * 5])
    picked = {}
    for components in (1, 2):
        torch.manual_seed(0)
        actor = Actor(small(actor={**SMALL["actor"], "components": components}).policy_config())
        optimizer = torch.optim.Adam(actor.parameters(), lr=3e-3)
        for _ in range(400):
            optimizer.zero_grad()
            (-actor(image).log_prob(atanh(actions))).mean().backward()
            optimizer.step()
        picked[components] = ImagePolicy(actor).act(pixels)[0]
    assert abs(picked[1]) < 0.3
    assert abs(abs(picked[2]) - 0.8) < 0.1


def test_augmentation_crops_the_replicate_padded_image_at_seeded_random_offsets():
    images, _ = _batch(8)
    out, shift = random_shift(images, 2, torch.Generator().manual_seed(3))
    assert out.shape == images.shape and shift.shape == (8, 2)
    padded = torch.nn.functional.pad(images, (2, 2, 2, 2), mode="replicate")
    offsets = []
    for b in range(8):
        found = [(dy, dx) for dy in range(5) for dx in range(5) if torch.equal(out[b], padded[b, :, dy:dy + 32, dx:dx + 32])]
        assert found, f"image {b} is no crop of its padded image"
        offsets.append(found[0])
    assert len(set(offsets)) > 1
    assert torch.equal(out, random_shift(images, 2, torch.Generator().manual_seed(3))[0])
    assert not torch.equal(out, random_shift(images, 2, torch.Generator().manual_seed(4))[0])
    same, none = random_shift(images, 0, torch.Generator())
    assert torch.equal(same, images) and not none.any()


def test_augmentation_reports_how_far_the_content_moved():
    image = torch.zeros(1, 3, 32, 32)
    image[0, :, 10, 20] = 1.0  # one bright pixel at row 10, column 20
    for seed in range(6):
        out, shift = random_shift(image, 3, torch.Generator().manual_seed(seed))
        right, down = shift[0].long().tolist()
        assert out[0, 0, 10 + down, 20 + right] == 1.0 and out[0, 0].sum() == 1.0


def test_prefill_stores_every_demo_transition_with_the_env_state(demos):
    cfg = small(buffer_size=100)
    buffer = ReplayBuffer(cfg.buffer_size, 32, 12, 6)
    added = prefill(buffer, demos, cfg, key_point_ids=(0, 1, 2))
    assert added == buffer.size == sum(e.num_steps for e in demos) == 12
    assert buffer.demo[:12].all() and not buffer.demo[12:].any()
    first = demos[0]
    np.testing.assert_array_equal(buffer.images[:3], first.images[:3])
    np.testing.assert_array_equal(buffer.next_images[:3], first.images[1:])
    np.testing.assert_allclose(buffer.actions[:3], first.actions)
    np.testing.assert_allclose(buffer.rewards[:3], first.normalized_performance, rtol=1e-6)
    assert buffer.dones[:3].tolist() == [0.0, 0.0, 1.0]
    # The state rebuilt from the logged particles and pickers is the environment's observation.
    with make_env(BOXES, 1) as env:
        ts = env.reset(TaskVariant.model_validate(first.variant))
        truth = [ts.observation["state"]] + [env.step(a.astype(np.float64)).observation["state"] for a in first.actions]
    np.testing.assert_allclose(episode_states(first, (0, 1, 2)), np.array(truth), atol=1e-5)
    np.testing.assert_allclose(buffer.states[:3], np.array(truth[:3]), atol=1e-5)
    raw = small(reward="performance", reward_scale=10.0)
    again = ReplayBuffer(100, 32, 12, 6)
    prefill(again, demos[:1], raw, (0, 1, 2))
    np.testing.assert_allclose(again.rewards[:3], 10.0 * first.rewards, rtol=1e-6)


def test_buffer_is_a_ring_and_its_state_round_trips():
    buffer = ReplayBuffer(3, 32, 12, 6)
    for i in range(5):
        buffer.add(np.full((32, 32, 3), i, np.uint8), np.full(12, i), np.zeros(6), float(i), np.zeros((32, 32, 3), np.uint8),
                   np.zeros(12), False)
    assert buffer.size == 3 and sorted(buffer.rewards.tolist()) == [2.0, 3.0, 4.0]
    other = ReplayBuffer(3, 32, 12, 6)
    other.load_state_dict(buffer.state_dict())
    assert other.cursor == buffer.cursor and np.array_equal(other.images, buffer.images)


def test_polyak_moves_the_target_by_one_minus_polyak():
    cfg = small()
    source, target = TwinCritic(cfg, 12, 6), TwinCritic(cfg, 12, 6)
    before = [p.detach().clone() for p in target.parameters()]
    polyak_update(target, source, 0.995)
    for t, b, s in zip(target.parameters(), before, source.parameters()):
        torch.testing.assert_close(t, 0.995 * b + 0.005 * s)


def test_an_update_changes_the_critic_the_actor_head_and_the_target(demos):
    cfg = small(buffer_size=100)
    agent = Agent(cfg, Dims(12, 6), seed=0, device=torch.device("cpu"))
    buffer = ReplayBuffer(100, 32, 12, 6)
    prefill(buffer, demos, cfg, (0, 1, 2))
    snapshot = {name: {k: v.clone() for k, v in m.state_dict().items()}
                for name, m in (("actor", agent.actor), ("critic", agent.critic), ("target", agent.target))}
    losses = agent.update(buffer)
    assert all(np.isfinite(v) for v in losses.values()) and agent.updates == 1
    for name, m in (("actor", agent.actor), ("critic", agent.critic), ("target", agent.target)):
        assert any(not torch.equal(v, snapshot[name][k]) for k, v in m.state_dict().items()), name
    # tied conv layers: the actor's are the critic's
    assert agent.actor.encoder.convs is agent.critic.encoder.convs


def test_an_averaged_actor_is_the_policy_and_moves_by_one_minus_actor_polyak(demos):
    cfg = small(buffer_size=100, actor_polyak=0.75)
    agent = Agent(cfg, Dims(12, 6), seed=0, device=torch.device("cpu"))
    buffer = ReplayBuffer(100, 32, 12, 6)
    prefill(buffer, demos, cfg, (0, 1, 2))
    start = {k: v.clone() for k, v in agent.actor.state_dict().items()}
    assert all(torch.equal(v, start[k]) for k, v in agent.actor_average.state_dict().items())
    agent.update(buffer)
    trained = agent.actor.state_dict()
    moved = [k for k in start if not torch.equal(trained[k], start[k])]
    assert moved  # the head at least; the tied convs too, through the critic loss
    for k, v in agent.actor_average.state_dict().items():
        torch.testing.assert_close(v, 0.75 * start[k] + 0.25 * trained[k])
    images = np.random.default_rng(0).integers(0, 256, (2, 32, 32, 3), dtype=np.uint8)
    averaged = ImagePolicy(agent.actor_average, "cpu").act(images)
    np.testing.assert_allclose(agent.policy().act(images), averaged, atol=1e-6)
    assert not np.allclose(ImagePolicy(agent.actor, "cpu").act(images), averaged, atol=1e-6)
    # the average travels with the agent's state (a resumed job keeps it)
    other = Agent(cfg, Dims(12, 6), seed=1, device=torch.device("cpu"))
    other.load_state_dict(agent.state_dict())
    np.testing.assert_allclose(other.policy().act(images), averaged, atol=1e-6)


def test_a_spatial_softmax_actor_pools_the_critics_shared_conv_maps_its_own_way(demos):
    cfg = small(buffer_size=100, actor={**SMALL["actor"], "encoder": {"conv_channels": 8, "pooling": "spatial_softmax"}})
    agent = Agent(cfg, Dims(12, 6), seed=0, device=torch.device("cpu"))
    assert agent.actor.encoder.convs is agent.critic.encoder.convs
    assert isinstance(agent.actor.encoder.pool, SpatialSoftArgmax) and isinstance(agent.critic.encoder.pool, torch.nn.Flatten)
    buffer = ReplayBuffer(100, 32, 12, 6)
    prefill(buffer, demos, cfg, (0, 1, 2))
    head = agent.actor.encoder.head[0].weight.detach().clone()
    assert all(np.isfinite(v) for v in agent.update(buffer).values())
    assert not torch.equal(agent.actor.encoder.head[0].weight, head)


def test_shared_conv_layers_must_be_the_same_layers():
    with pytest.raises(ValidationError, match=r"conv_channels \(actor 16, critic 8\).*share_conv: false"):
        small(actor={"hidden": (16,), "encoder": {"conv_channels": 16}})
    assert not small(share_conv=False, actor={"hidden": (16,), "encoder": {"conv_channels": 16}}).share_conv


def test_image_policy_saves_loads_and_acts_deterministically(tmp_path):
    policy = ImagePolicy.untrained(small().policy_config(), seed=1)
    images = np.random.default_rng(0).integers(0, 256, (3, 32, 32, 3), dtype=np.uint8)
    actions = policy.act(images)
    assert actions.shape == (3, 6) and np.all(np.abs(actions) <= 1)
    np.testing.assert_allclose(policy.act(images[0]), actions[0], atol=1e-6)
    np.testing.assert_array_equal(policy.act(images), actions)
    policy.save(tmp_path)
    loaded = ImagePolicy.load(tmp_path)
    assert (loaded.num_pickers, loaded.image_size, loaded.action_dim) == (1, 32, 6)
    np.testing.assert_allclose(loaded.act(images), actions, rtol=1e-6)
    with pytest.raises(ValueError, match=r"\(32, 32, 3\)"):
        policy.act(np.zeros((16, 16, 3), np.uint8))
    with pytest.raises(ValueError, match="uint8"):
        images_to_tensor(np.zeros((1, 32, 32, 3), np.float32))


def test_spatial_soft_argmax_finds_each_channels_peak_between_pixels():
    maps = torch.full((1, 2, 5, 9), -30.0)
    maps[0, 0, 4, 0] = 0.0  # bottom-left corner
    maps[0, 1, 2, 4:6] = 0.0  # two equal pixels in the middle row: half-way between them
    out = SpatialSoftArgmax(5, 9)(maps)
    np.testing.assert_allclose(out[0].numpy(), [-1.0, 1.0, 0.125, 0.0], atol=1e-6)


def test_a_spatial_softmax_policy_saves_loads_and_acts_the_same(tmp_path):
    config = PolicyConfig(num_pickers=1, actor=ActorConfig(encoder=EncoderConfig(pooling="spatial_softmax")))
    policy = ImagePolicy.untrained(config, seed=3)
    assert policy.actor.encoder.head[0].in_features == 2 * config.actor.encoder.conv_channels
    images = np.random.default_rng(1).integers(0, 256, (2, 32, 32, 3), dtype=np.uint8)
    policy.save(tmp_path)
    np.testing.assert_allclose(ImagePolicy.load(tmp_path).act(images), policy.act(images), rtol=1e-6)


def test_teacher_demonstrations_and_bad_mixtures_are_refused():
    with pytest.raises(ValidationError, match="teacher"):
        DMfDConfig(demos="teacher")
    with pytest.raises(ValidationError, match="positive"):
        DMfDConfig(demos={"student": 0.5, "demo1p": 0.0})
    with pytest.raises(ValidationError, match="none"):
        DMfDConfig(demos={"student": 1.0, "none": 1.0})
    assert DMfDConfig(demos={"student": 3, "demo1p": 1}).demo_weights == {"student": 0.75, "demo1p": 0.25}


def test_a_demo_fraction_of_every_batch_comes_from_the_demonstrations():
    buffer = ReplayBuffer(100, 32, 12, 6)
    for i in range(100):
        buffer.add(np.zeros((32, 32, 3), np.uint8), np.zeros(12), np.zeros(6), float(i), np.zeros((32, 32, 3), np.uint8),
                   np.zeros(12), False, demo=i < 5)
    rng = np.random.default_rng(0)
    demo_rewards = set(range(5))
    mixed = buffer.sample(200, rng, torch.device("cpu"), demo_fraction=0.5).rewards.numpy()
    assert np.isin(mixed[:100], list(demo_rewards)).all()
    assert np.isin(mixed, list(demo_rewards)).mean() < 0.6  # the rest is uniform: about 5% demos
    uniform = buffer.sample(2000, rng, torch.device("cpu")).rewards.numpy()
    assert 0.02 < np.isin(uniform, list(demo_rewards)).mean() < 0.09
    empty = ReplayBuffer(10, 32, 12, 6)
    empty.add(np.zeros((32, 32, 3), np.uint8), np.zeros(12), np.zeros(6), 7.0, np.zeros((32, 32, 3), np.uint8),
              np.zeros(12), False)
    assert (empty.sample(8, rng, torch.device("cpu"), demo_fraction=0.5).rewards.numpy() == 7.0).all()
