"""DMfD: an advantage-weighted off-policy actor-critic that learns from demonstrations and keeps
exploring in the true simulator, on image observations (the last step of MAIL).

Read top to bottom: the config (every coefficient, the single source of defaults), the image
augmentation, the twin critic, the replay buffer and its pre-fill from demonstration episodes,
the losses, one update, then the training loop (explore in vectorized environments, N updates
every N environment steps, validate the deterministic policy, keep the best, checkpoint).

Choices where the paper leaves room, each a config field:

- reward: the normalized performance p̂(s_{t+1}) of the state an action reaches (the default;
  it is 0 at the start of every variant and 1 at the task's optimum, so one scale fits every task
  and the demonstration datasets' rewards mean the same), or the raw task performance p(s_{t+1});
  either times `reward_scale`.
- the episode's last step is terminal (no bootstrap): the task ends after `horizon` actions.
- `demos: none` is the SAC baseline: no pre-fill and the actor loss is the exploration term only
  (w_E = 1, L_A needs demonstrations to mean anything).
- `share_conv` (default, the reference's): the actor's conv layers are the critics' (tied,
  trained by the critic loss only; the actor loss reaches its own Linear -> LayerNorm head and
  MLP), so one conv pass per image serves both. Off, the actor trains its own conv layers with
  the actor loss. The twin critics share one encoder; the actor's loss sees the critics with
  their weights fixed.
- RSI-IR (off by default, `rsi_probability`): an episode starts from a demonstration's state t
  (its variant reset, its first t actions replayed in the simulator) and each of its transitions
  earns `imitation_weight` × −(mean particle distance to the demonstration's next state) on top
  of the task reward, while the demonstration has a next state.
- the replay buffer is one ring: when it is full the oldest transitions go, demonstrations too.
- `demo_batch_fraction` of every batch comes from the demonstrations (the rest uniformly from
  the whole buffer), so exploration never crowds them out of L_A.
- `shift_actions` (off by default): the actor reads each action where its shifted image shows
  it (`workers.models.action_shift`), and the critics, which judge actions in the world, get
  the actor's actions moved back. The augmentation then no longer teaches the actor that a
  cloth seen a few pixels away calls for the same pick.
- `demo_turns` (off by default): turned copies of each ClothFold demonstration also pre-fill the
  buffer (`workers.sim.turn`), so the actor sees the same gesture at more of the cloth's turns.
- `actor_polyak` (off by default): the policy validated and kept is a running average of the
  actor's weights. The actor itself moves far between validations (on DryCloth a 6-episode
  validation swung between 0.52 and 0.86 from one 500 updates to the next), so the checkpoint
  kept is partly luck; the average is what the last few hundred updates agree on.
"""

from __future__ import annotations

import copy
import functools
import io
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, Literal, Protocol

import numpy as np
import torch
from pydantic import Field, field_validator, model_validator
from torch import nn

from workers.models.action_shift import ActionShift
from workers.models.image_policy import (
    Actor, ActorConfig, EncoderConfig, ImageEncoder, ImagePolicy, PolicyConfig, atanh, images_to_tensor, mlp,
)
from workers.sim import ThreeBoxesConfig
from workers.sim.variants import TaskVariant
from workers.sim.vector_env import EnvResult, VectorEnv
from workers.stages.base import StageConfig
from workers.stages.envconfig import EnvConfig
from workers.stats import performance_summary
from workers.trajlog import Episode

DemoSource = Literal["student", "demo1p", "teacher", "none"]
#: Normalized actions (B, 6k) -> the same actions in another frame (see `actor_losses`).
ActionMap = Callable[[torch.Tensor], torch.Tensor]


# ------------------------------------------------------------------------------------------------
# Config
# ------------------------------------------------------------------------------------------------


class DMfDConfig(StageConfig):
    execution_only = frozenset({"device", "torch_threads", "num_envs", "checkpoint_every"})

    env: EnvConfig = Field(default_factory=ThreeBoxesConfig, description="the task (default: the experiment's env)")
    pickers: int = Field(1, ge=1, description="the student's morphology: pickers of the policy being trained")
    # demonstrations
    demos: DemoSource | dict[DemoSource, float] = Field(
        "student", description="student (the convert stage's D_student), demo1p, none (no demonstrations: the SAC "
                               "baseline, w_E = 1), or a mixture {source: weight} whose episodes pre-fill the buffer in "
                               "that ratio. teacher is refused: its actions are the teacher's morphology")
    demo_episodes: int | None = Field(None, ge=1, description="demonstration episodes pre-filling the buffer; default: "
                                                              "every one (a mixture: as many as its ratio allows)")
    demo_batch_fraction: float = Field(
        0.5, ge=0, le=1, description="share of every update's batch drawn from the demonstration transitions (the rest "
                                     "uniformly from the whole buffer): once exploration outnumbers a few hundred demo "
                                     "transitions, uniform batches have L_A imitate mostly the agent's own exploration")
    demo_turns: int = Field(
        0, ge=0, description="turned copies of each demonstration also pre-fill the buffer (`workers.sim.turn`; "
                             "tasks whose scene looks the same all round: ClothFold), re-rendered, rewards kept")
    demo_turn_deg: float = Field(20.0, gt=0, le=180, description="a turned copy's angle is uniform within +-this, "
                                                                 "and keeps the cloth's turn in the variants' range")
    # networks
    actor: ActorConfig = ActorConfig()
    critic_encoder: EncoderConfig = EncoderConfig()
    critic_hidden: tuple[int, ...] = Field((256, 256), min_length=1,
                                           description="critic MLP widths; the paper: (1024, 1024), see actor.hidden")
    share_conv: bool = Field(True, description="the actor's conv layers are the critics' (the reference; trained by "
                                               "the critic loss only); False: the actor trains its own with its loss "
                                               "(imitates few demonstrations much sooner, one more conv pass)")
    image_pad: int = Field(2, ge=0, description="augmentation: replicate-pad this many pixels, random-crop back")
    shift_actions: bool = Field(
        False, description="the actor reads each buffer action moved with its image's shift (each point where the "
                           "shifted image shows it, at its height: `workers.models.action_shift`); off, a label stays "
                           "put while its image moves, which biases the actor's picks towards the middle")
    # losses
    exploration_weight: float = Field(0.1, ge=0, le=1, description="w_E: actor loss (1 - w_E) L_A + w_E L_E")
    entropy_coef: float = Field(0.5, ge=0, description="alpha of L_E = alpha log pi(a~|o) - Q(s, a~), and of the "
                                                       "critic target's entropy bonus")
    action_edge: float = Field(1e-2, gt=0, lt=1, description="L_A reads buffer actions as at most 1 - this from "
                                                            "the bounds: a planner clips many demo actions onto a "
                                                            "bound, whose pre-tanh value (+-7 at 1e-6) would swamp "
                                                            "every other target's gradient")
    advantage_temperature: float = Field(2.0, gt=0, description="lambda: L_A weights = batch softmax(A / lambda)")
    gamma: float = Field(0.99, ge=0, le=1, description="discount (the reference code: 0.99; its paper's table: 0.9)")
    reward: Literal["normalized_performance", "performance"] = Field(
        "normalized_performance", description="what a transition earns: p-hat or p of the state it reaches")
    reward_scale: float = Field(1.0, gt=0)
    # optimization
    actor_lr: float = Field(3e-4, gt=0)
    critic_lr: float = Field(3e-4, gt=0)
    polyak: float = Field(0.995, ge=0, lt=1, description="target critics: theta' <- polyak theta' + (1 - polyak) theta")
    actor_polyak: float | None = Field(
        None, ge=0, lt=1, description="the policy validated, kept and deployed is an average of the actor's weights, "
                                      "theta_bar <- actor_polyak theta_bar + (1 - actor_polyak) theta after each actor "
                                      "update (exploration stays with the actor being trained); None: the actor itself "
                                      "(the reference)")
    batch_size: int = Field(256, ge=1)
    buffer_size: int = Field(600_000, ge=1, description="transitions; memory is taken only as it fills")
    # schedule
    env_steps: int = Field(3000, ge=1, description="environment steps of exploration in the true simulator")
    update_every: int = Field(50, ge=1, description="env steps between blocks of updates")
    updates_per_block: int = Field(50, ge=0, description="updates per block (the reference: 50 every 50 steps)")
    pretrain_updates: int = Field(0, ge=0, description="updates on the pre-filled buffer before the first env step")
    pretrain_exploration_weight: float | None = Field(
        None, ge=0, le=1, description="w_E during the pretraining updates; None: exploration_weight. A few "
                                      "demonstrations' critics overestimate every action they never show, and L_E's "
                                      "-Q then drives the actor to those actions before exploration can correct "
                                      "them (docs/results.md, DryCloth): 0 pretrains on L_A alone")
    pretrain_checkpoint_every: int = Field(
        500, ge=1, description="pretraining updates between checkpoints: 2,000 of them take minutes on a CPU, and a "
                               "restarted job goes on from the last one instead of pretraining again")
    rsi_probability: float = Field(0.0, ge=0, le=1, description="RSI-IR: chance an episode starts at a demo state")
    imitation_weight: float = Field(1.0, ge=0, description="RSI-IR: weight of the imitation reward")
    train_variant_offset: int = Field(0, ge=0, description="training episode k uses task variant offset + k")
    # validation and checkpoints
    validate_every: int = Field(500, ge=1, description="env steps between validations of the deterministic policy")
    validation_episodes: int = Field(6, ge=1)
    validation_variant_offset: int = Field(10_000, ge=0, description="held-out variants: offset, offset + 1, ...")
    checkpoint_every: int = Field(500, ge=1, description="env steps between checkpoints (a restarted job resumes there)")
    seed: int = Field(0, description="seeds weights, exploration and sampling, with the experiment seed")
    # execution
    num_envs: int = Field(2, ge=1, description="subprocess environments stepped in parallel")
    device: Literal["auto", "cpu", "cuda"] = "auto"
    torch_threads: int | None = Field(None, ge=1)

    @field_validator("demos")
    @classmethod
    def _known_sources(cls, value: DemoSource | dict[DemoSource, float]) -> DemoSource | dict[DemoSource, float]:
        names = [value] if isinstance(value, str) else list(value)
        if "teacher" in names:
            raise ValueError("teacher episodes carry the teacher's actions in the teacher's morphology (n "
                             "pickers, one step), not the student's: DMfD cannot learn from them; use student (the "
                             "convert stage's D_student) or demo1p")
        if isinstance(value, dict):
            if not value:
                raise ValueError("a mixture needs at least one source, e.g. {student: 0.5, demo1p: 0.5}")
            if "none" in value:
                raise ValueError("none cannot be part of a mixture")
            bad = {k: w for k, w in value.items() if not (w > 0 and math.isfinite(w))}
            if bad:
                raise ValueError(f"mixture weights must be positive numbers, got {bad}")
        return value

    @model_validator(mode="after")
    def _shareable_conv(self) -> DMfDConfig:
        if self.share_conv:
            keys = ("conv_channels", "conv_layers", "kernel_size", "leaky_slope")
            actor, critic = self.actor.encoder, self.critic_encoder
            differ = {k: (getattr(actor, k), getattr(critic, k)) for k in keys if getattr(actor, k) != getattr(critic, k)}
            if differ:
                raise ValueError("share_conv: the actor's conv layers are the critics', so actor.encoder and "
                                 "critic_encoder must agree on " + ", ".join(
                                     f"{k} (actor {a}, critic {c})" for k, (a, c) in differ.items())
                                 + "; set them equal or share_conv: false")
        return self

    @model_validator(mode="after")
    def _shiftable_actions(self) -> DMfDConfig:
        if self.shift_actions:
            ActionShift(self.env.camera, self.env.action_bounds)  # raises what the camera cannot do
        return self

    @model_validator(mode="after")
    def _turnable_demos(self) -> DMfDConfig:
        if self.demo_turns and not self.env.turnable:
            raise ValueError(f"demo_turns: {self.env.task} demonstrations cannot be turned (its scene fixes a "
                             f"direction); leave demo_turns at 0")
        if self.demo_turns and self.demos == "none":
            raise ValueError("demo_turns: demos is none, there is nothing to turn")
        return self

    @property
    def demo_weights(self) -> dict[str, float]:
        """The sources that pre-fill the buffer, with weights summing to 1 (empty for none)."""
        if self.demos == "none":
            return {}
        raw = {self.demos: 1.0} if isinstance(self.demos, str) else dict(self.demos)
        total = sum(raw.values())
        return {k: w / total for k, w in raw.items()}

    def effective_exploration_weight(self, pretraining: bool = False) -> float:
        """w_E of an update: 1 for SAC (no demonstrations to imitate), the pretraining weight before
        the first env step when there is one."""
        if self.demos == "none":
            return 1.0
        if pretraining and self.pretrain_exploration_weight is not None:
            return self.pretrain_exploration_weight
        return self.exploration_weight

    def policy_config(self) -> PolicyConfig:
        return PolicyConfig(num_pickers=self.pickers, image_size=self.env.camera.width, task=self.env.task,
                            actor=self.actor)


# ------------------------------------------------------------------------------------------------
# Augmentation: replicate-pad, then a random crop back to the original size (DrQ's shift)
# ------------------------------------------------------------------------------------------------


def random_shift(x: torch.Tensor, pad: int, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, C, H, W) -> the same shape, each image shifted by up to ``pad`` pixels per axis, its
    border pixels repeated into the gap; and how far each image's content moved, (B, 2) pixels
    (right, down)."""
    b, _, h, w = x.shape
    if pad == 0:
        return x, torch.zeros(b, 2, device=x.device)
    padded = nn.functional.pad(x, (pad, pad, pad, pad), mode="replicate")
    offsets = torch.randint(0, 2 * pad + 1, (b, 2), generator=generator, device="cpu").to(x.device)
    rows = offsets[:, :1] + torch.arange(h, device=x.device)  # (B, H)
    cols = offsets[:, 1:] + torch.arange(w, device=x.device)  # (B, W)
    batch = torch.arange(b, device=x.device)[:, None, None]
    shifted = padded.permute(0, 2, 3, 1)[batch, rows[:, :, None], cols[:, None, :]].permute(0, 3, 1, 2)
    return shifted, (pad - offsets.flip(1)).float()  # a window starting further in shows the content earlier


# ------------------------------------------------------------------------------------------------
# Twin critic on [image features, low-dimensional state, action]
# ------------------------------------------------------------------------------------------------


class TwinCritic(nn.Module):
    def __init__(self, cfg: DMfDConfig, state_dim: int, action_dim: int):
        super().__init__()
        self.encoder = ImageEncoder(cfg.critic_encoder, cfg.env.camera.width)
        width = cfg.critic_encoder.feature_dim + state_dim + action_dim
        self.q1 = mlp([width, *cfg.critic_hidden, 1])
        self.q2 = mlp([width, *cfg.critic_hidden, 1])

    def forward(self, features: torch.Tensor, state: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = torch.cat([features, state, action], dim=-1)
        return self.q1(x).squeeze(-1), self.q2(x).squeeze(-1)


def polyak_update(target: nn.Module, source: nn.Module, polyak: float) -> None:
    with torch.no_grad():
        for t, s in zip(target.parameters(), source.parameters()):
            t.mul_(polyak).add_(s, alpha=1.0 - polyak)


# ------------------------------------------------------------------------------------------------
# Replay buffer
# ------------------------------------------------------------------------------------------------


@dataclass
class Batch:
    images: torch.Tensor  # (B, 3, H, W) float in [0, 1], not yet augmented
    states: torch.Tensor
    actions: torch.Tensor
    rewards: torch.Tensor
    next_images: torch.Tensor
    next_states: torch.Tensor
    dones: torch.Tensor


class ReplayBuffer:
    """A ring of transitions in NumPy (images uint8); arrays are allocated lazily by the OS, so a
    large capacity costs only what is filled."""

    FIELDS = ("images", "states", "actions", "rewards", "next_images", "next_states", "dones", "demo")

    def __init__(self, capacity: int, image_size: int, state_dim: int, action_dim: int):
        self.capacity = capacity
        img = (capacity, image_size, image_size, 3)
        self.images, self.next_images = np.zeros(img, np.uint8), np.zeros(img, np.uint8)
        self.states, self.next_states = np.zeros((capacity, state_dim), np.float32), np.zeros((capacity, state_dim), np.float32)
        self.actions = np.zeros((capacity, action_dim), np.float32)
        self.rewards = np.zeros(capacity, np.float32)
        self.dones = np.zeros(capacity, np.float32)
        self.demo = np.zeros(capacity, bool)
        self.size = 0
        self.cursor = 0
        self._demo_idx: np.ndarray | None = None  # where the demonstrations are; rebuilt after a change

    def add(self, image, state, action, reward: float, next_image, next_state, done: bool, demo: bool = False) -> None:
        i = self.cursor
        self.images[i], self.states[i], self.actions[i], self.rewards[i] = image, state, action, reward
        self.next_images[i], self.next_states[i], self.dones[i], self.demo[i] = next_image, next_state, float(done), demo
        self.cursor = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)
        self._demo_idx = None

    def sample(self, batch_size: int, rng: np.random.Generator, device: torch.device, demo_fraction: float = 0.0) -> Batch:
        """Uniform over the filled part, except that ``demo_fraction`` of the batch (rounded) is
        drawn from the demonstration transitions still held, when there are any."""
        n_demo = round(demo_fraction * batch_size)
        if n_demo and self._demo_idx is None:
            self._demo_idx = np.flatnonzero(self.demo[: self.size])
        demo_idx = self._demo_idx if n_demo else np.empty(0, np.int64)
        if len(demo_idx) == 0:
            n_demo = 0
        idx = np.concatenate([demo_idx[rng.integers(0, len(demo_idx), n_demo)] if n_demo else np.empty(0, np.int64),
                              rng.integers(0, self.size, batch_size - n_demo)])

        def t(a: np.ndarray) -> torch.Tensor:
            return torch.from_numpy(a[idx]).to(device)

        return Batch(images_to_tensor(self.images[idx], device), t(self.states), t(self.actions), t(self.rewards),
                     images_to_tensor(self.next_images[idx], device), t(self.next_states), t(self.dones))

    def state_dict(self) -> dict[str, Any]:
        """The filled part only, as tensors (loadable with weights_only=True)."""
        return {"size": self.size, "cursor": self.cursor,
                **{name: torch.from_numpy(getattr(self, name)[: self.size].copy()) for name in self.FIELDS}}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        size = int(state["size"])
        if size > self.capacity:
            raise ValueError(f"the checkpoint's buffer holds {size} transitions, more than buffer_size {self.capacity}")
        for name in self.FIELDS:
            getattr(self, name)[:size] = state[name].numpy()
        self.size, self.cursor = size, int(state["cursor"])
        self._demo_idx = None


def episode_states(episode: Episode, key_point_ids: tuple[int, ...]) -> np.ndarray:
    """The environment's low-dimensional state of every logged step (H+1, S): key-point
    particles, then pickers, as the task's observation builds it."""
    if episode.particles is None or episode.pickers is None:
        raise ValueError(f"episode {episode.index} ({episode.source}) has no particles or pickers logged")
    kp = np.asarray(episode.particles)[:, list(key_point_ids)]
    return np.concatenate([kp.reshape(len(kp), -1), np.asarray(episode.pickers).reshape(len(kp), -1)], axis=1)


def transition_reward(cfg: DMfDConfig, performance: float, normalized_performance: float) -> float:
    return cfg.reward_scale * (normalized_performance if cfg.reward == "normalized_performance" else performance)


def prefill(buffer: ReplayBuffer, episodes: list[Episode], cfg: DMfDConfig, key_point_ids: tuple[int, ...]) -> int:
    """Every transition of these demonstration episodes into the buffer; returns how many."""
    added = 0
    for ep in episodes:
        states = episode_states(ep, key_point_ids)
        for t in range(ep.num_steps):
            reward = transition_reward(cfg, ep.rewards[t], ep.normalized_performance[t])
            buffer.add(ep.images[t], states[t], ep.actions[t], reward, ep.images[t + 1], states[t + 1],
                       done=t == ep.num_steps - 1, demo=True)
            added += 1
    return added


# ------------------------------------------------------------------------------------------------
# The losses and one update
# ------------------------------------------------------------------------------------------------


def advantage_weights(q_buffer: torch.Tensor, q_policy: torch.Tensor, temperature: float) -> torch.Tensor:
    """softmax over the batch of (Q(s, a) - Q(s, a~)) / lambda: sums to 1, favours the buffer
    actions that beat the policy's."""
    return torch.softmax((q_buffer - q_policy) / temperature, dim=0)


def unchanged(actions: torch.Tensor) -> torch.Tensor:
    return actions


def actor_losses(actor: Actor, critic: TwinCritic, conv: torch.Tensor, critic_features: torch.Tensor,
                 states: torch.Tensor, actions: torch.Tensor, cfg: DMfDConfig,
                 to_image: ActionMap = unchanged, to_world: ActionMap = unchanged,
                 pretraining: bool = False) -> dict[str, torch.Tensor]:
    """L_A (advantage-weighted log-likelihood of the buffer actions), L_E (alpha log pi - Q of a
    reparameterized policy sample) and their mix, from the (detached) conv output of the images.
    The critic's weights must not require grad. The critics judge actions in the world; with
    `shift_actions` the actor acts in its shifted image, and ``to_image`` / ``to_world`` move
    actions between the two."""
    dist = actor.from_conv(conv)
    pre_tanh = dist.rsample()
    sampled = torch.tanh(pre_tanh)
    log_pi_sampled = dist.log_prob(pre_tanh)
    q_sampled = torch.min(*critic(critic_features, states, to_world(sampled)))
    with torch.no_grad():
        q_buffer = torch.min(*critic(critic_features, states, actions))
        weights = advantage_weights(q_buffer, q_sampled.detach(), cfg.advantage_temperature)
    log_pi_buffer = dist.log_prob(atanh(to_image(actions), cfg.action_edge))
    l_a = -(weights * log_pi_buffer).sum()
    l_e = (cfg.entropy_coef * log_pi_sampled - q_sampled).mean()
    w_e = cfg.effective_exploration_weight(pretraining)
    return {"loss": (1 - w_e) * l_a + w_e * l_e, "l_a": l_a, "l_e": l_e, "weights": weights,
            "log_pi": log_pi_sampled.detach().mean()}


def critic_loss(actor: Actor, critic: TwinCritic, target: TwinCritic, batch: Batch, conv: torch.Tensor,
                next_conv: torch.Tensor, next_images: torch.Tensor, cfg: DMfDConfig,
                next_to_world: ActionMap = unchanged) -> tuple[torch.Tensor, torch.Tensor]:
    """Soft Bellman error of both critics, from the critic's conv output of the (augmented)
    images and, without gradient, of the next images; returns it and the critic features.
    ``next_to_world`` moves the actor's action for a next image into the world (see
    `actor_losses`)."""
    with torch.no_grad():
        dist = actor.from_conv(next_conv)
        pre_tanh = dist.rsample()
        next_q = torch.min(*target(target.encoder(next_images), batch.next_states, next_to_world(torch.tanh(pre_tanh))))
        soft = next_q - cfg.entropy_coef * dist.log_prob(pre_tanh)
        y = batch.rewards + cfg.gamma * (1.0 - batch.dones) * soft
    features = critic.encoder.features(conv)
    q1, q2 = critic(features, batch.states, batch.actions)
    return nn.functional.mse_loss(q1, y) + nn.functional.mse_loss(q2, y), features


@dataclass(frozen=True)
class Dims:
    state_dim: int
    action_dim: int


class Agent:
    """The actor, the twin critics and their targets, the optimizers and the random streams."""

    def __init__(self, cfg: DMfDConfig, dims: Dims, seed: int, device: torch.device):
        self.cfg, self.dims, self.device = cfg, dims, device
        torch.manual_seed(seed)
        self.actor = Actor(cfg.policy_config()).to(device)
        self.critic = TwinCritic(cfg, dims.state_dim, dims.action_dim).to(device)
        self.target = copy.deepcopy(self.critic).requires_grad_(False)
        if cfg.share_conv:
            self.actor.encoder.convs = self.critic.encoder.convs  # tied: the critic loss trains them
        own = [p for name, p in self.actor.named_parameters() if not (cfg.share_conv and name.startswith("encoder.convs."))]
        self.actor_opt = torch.optim.Adam(own, lr=cfg.actor_lr)
        #: the weights' running average, when `actor_polyak` asks for one: its own copy of the convs too
        self.actor_average = copy.deepcopy(self.actor).requires_grad_(False) if cfg.actor_polyak is not None else None
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=cfg.critic_lr)
        self.action_shift = ActionShift(cfg.env.camera, cfg.env.action_bounds, device) if cfg.shift_actions else None
        self.augment_gen = torch.Generator().manual_seed(seed + 1)
        self.sample_gen = torch.Generator(device=device).manual_seed(seed + 2)
        self.rng = np.random.default_rng(seed + 3)
        self.updates = 0

    def update(self, buffer: ReplayBuffer, pretraining: bool = False) -> dict[str, float]:
        """One critic and one actor step on a sampled batch; ``pretraining``: an update before the
        first env step (its own w_E)."""
        cfg = self.cfg
        batch = buffer.sample(cfg.batch_size, self.rng, self.device, cfg.demo_batch_fraction)
        images, shift = random_shift(batch.images, cfg.image_pad, self.augment_gen)
        next_images, next_shift = random_shift(batch.next_images, cfg.image_pad, self.augment_gen)
        to_image, to_world, next_to_world = unchanged, unchanged, unchanged
        if self.action_shift is not None:
            to_image = functools.partial(self.action_shift, shift=shift)
            to_world = functools.partial(self.action_shift, shift=-shift)
            next_to_world = functools.partial(self.action_shift, shift=-next_shift)

        conv = self.critic.encoder.convs(images)
        with torch.no_grad():
            next_conv = self.actor.encoder.convs(next_images)  # the critic's own when they are tied
        q_loss, features = critic_loss(self.actor, self.critic, self.target, batch, conv, next_conv, next_images, cfg,
                                       next_to_world)
        self.critic_opt.zero_grad(set_to_none=True)
        q_loss.backward()
        self.critic_opt.step()

        self.critic.requires_grad_(False)
        actor_conv = conv.detach() if cfg.share_conv else self.actor.encoder.convs(images)
        losses = actor_losses(self.actor, self.critic, actor_conv, features.detach(), batch.states, batch.actions, cfg,
                              to_image, to_world, pretraining)
        self.actor_opt.zero_grad(set_to_none=True)
        losses["loss"].backward()
        self.actor_opt.step()
        self.critic.requires_grad_(True)
        if self.actor_average is not None:
            polyak_update(self.actor_average, self.actor, cfg.actor_polyak)

        polyak_update(self.target, self.critic, cfg.polyak)
        self.updates += 1
        return {"critic_loss": q_loss.item(), "actor_loss": losses["loss"].item(), "l_a": losses["l_a"].item(),
                "l_e": losses["l_e"].item(), "log_pi": losses["log_pi"].item()}

    def explore(self, images: np.ndarray) -> np.ndarray:
        """Stochastic actions for exploration: tanh of a sample of the policy."""
        with torch.no_grad():
            dist = self.actor(images_to_tensor(images, self.device))
            return torch.tanh(dist.rsample(self.sample_gen)).cpu().numpy().astype(np.float64)

    @property
    def policy_actor(self) -> Actor:
        """The actor whose deterministic action is the policy: the running average, when there is one."""
        return self.actor if self.actor_average is None else self.actor_average

    def policy(self) -> ImagePolicy:
        """The current deterministic policy (a copy: training goes on)."""
        return ImagePolicy(copy.deepcopy(self.policy_actor).cpu(), "cpu")

    def state_dict(self) -> dict[str, Any]:
        average = {} if self.actor_average is None else {"actor_average": self.actor_average.state_dict()}
        return {**average, "actor": self.actor.state_dict(), "critic": self.critic.state_dict(), "target": self.target.state_dict(),
                "actor_opt": self.actor_opt.state_dict(), "critic_opt": self.critic_opt.state_dict(),
                "augment_gen": self.augment_gen.get_state(), "sample_gen": self.sample_gen.get_state(),
                "rng": self.rng.bit_generator.state, "torch_rng": torch.get_rng_state(), "updates": self.updates}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.actor.load_state_dict(state["actor"])
        if self.actor_average is not None:
            self.actor_average.load_state_dict(state["actor_average"])
        self.critic.load_state_dict(state["critic"])
        self.target.load_state_dict(state["target"])
        self.actor_opt.load_state_dict(state["actor_opt"])
        self.critic_opt.load_state_dict(state["critic_opt"])
        self.augment_gen.set_state(state["augment_gen"])
        self.sample_gen.set_state(state["sample_gen"])
        self.rng.bit_generator.state = state["rng"]
        torch.set_rng_state(state["torch_rng"])
        self.updates = int(state["updates"])


# ------------------------------------------------------------------------------------------------
# The training loop
# ------------------------------------------------------------------------------------------------


class TrainingIO(Protocol):
    """What the loop needs from its surroundings (a StageContext provides all of it)."""

    def progress(self, done: float, total: float | None = None, unit: str = "", force: bool = False,
                 **metrics: float) -> None: ...

    def save_checkpoint(self, data: bytes) -> None: ...

    def check_cancelled(self) -> None:
        """Raises when the run was cancelled: called between updates, which can run for minutes."""


#: Called with every finished training episode: (episode index, variant, observations
#: (H+1 dicts), env results of each step (H), actions (H, A)).
EpisodeSink = Callable[[int, TaskVariant, list[dict[str, np.ndarray]], list[EnvResult], np.ndarray], None]


@dataclass
class _Running:
    """One environment's episode in progress."""

    index: int
    variant: TaskVariant
    observations: list[dict[str, np.ndarray]]
    results: list[EnvResult]
    actions: list[np.ndarray]
    demo: Episode | None  # the demonstration an RSI episode follows
    demo_step: int  # the demonstration's step this episode's current state matches


class Learner:
    """The whole run's state: agent, buffer, counters and curves; checkpointable."""

    def __init__(self, cfg: DMfDConfig, demos: list[Episode], key_point_ids: tuple[int, ...], state_dim: int,
                 seed: int, device: torch.device):
        self.cfg = cfg
        self.demos = demos
        self.key_point_ids = key_point_ids
        self.seed = seed
        self.agent = Agent(cfg, Dims(state_dim, 6 * cfg.pickers), seed, device)
        self.buffer = ReplayBuffer(cfg.buffer_size, cfg.env.camera.width, state_dim, 6 * cfg.pickers)
        self.demo_transitions = prefill(self.buffer, demos, cfg, key_point_ids)
        self.rng = np.random.default_rng([seed, 4])
        self.env_steps = 0
        self.episodes = 0
        self.pretrain_done = 0  # pretraining updates made
        self.pretrained = False  # pretraining over and its policy validated
        self.curve: list[dict[str, float]] = []  # validations: env_steps, normalized_performance mean
        self.training_curve: list[dict[str, float]] = []  # finished training episodes: env_steps, final p-hat
        self.best: dict[str, Any] = {"normalized_performance": -math.inf, "env_steps": None}
        self.best_actor: dict[str, torch.Tensor] | None = None
        self.last_losses: dict[str, float] = {}
        self.seconds = 0.0

    # -- checkpoints ------------------------------------------------------------------------------

    def checkpoint(self) -> bytes:
        state = {"agent": self.agent.state_dict(), "buffer": self.buffer.state_dict(), "rng": self.rng.bit_generator.state,
                 "env_steps": self.env_steps, "episodes": self.episodes, "pretrain_done": self.pretrain_done,
                 "pretrained": self.pretrained,
                 "curve": self.curve, "training_curve": self.training_curve, "seconds": self.seconds,
                 "best": {"normalized_performance": self.best["normalized_performance"], "env_steps": self.best["env_steps"]},
                 "best_actor": self.best_actor}
        out = io.BytesIO()
        torch.save(state, out)
        return out.getvalue()

    def restore(self, data: bytes) -> None:
        state = torch.load(io.BytesIO(data), map_location=self.agent.device, weights_only=True)
        self.agent.load_state_dict(state["agent"])
        self.buffer.load_state_dict(state["buffer"])
        self.rng.bit_generator.state = state["rng"]
        self.env_steps, self.episodes = int(state["env_steps"]), int(state["episodes"])
        self.pretrain_done, self.pretrained = int(state["pretrain_done"]), bool(state["pretrained"])
        self.curve, self.training_curve = list(state["curve"]), list(state["training_curve"])
        self.best, self.best_actor, self.seconds = dict(state["best"]), state["best_actor"], float(state["seconds"])

    # -- episodes ---------------------------------------------------------------------------------

    def _start(self, venv: VectorEnv, indices: list[int]) -> list[_Running]:
        """New episodes in these environments: a fresh training variant, or (RSI) a demo's state."""
        plans = []
        for _ in indices:
            demo = None
            if self.demos and self.rng.random() < self.cfg.rsi_probability:
                demo = self.demos[int(self.rng.integers(len(self.demos)))]
            if demo is None:
                plans.append((venv.sampler(self.cfg.train_variant_offset + self.episodes), None, 0))
            else:
                plans.append((TaskVariant.model_validate(demo.variant), demo, int(self.rng.integers(demo.num_steps))))
            self.episodes += 1
        results = venv.reset([v for v, _, _ in plans], [d.actions[:t] if d is not None else np.zeros((0, 6 * self.cfg.pickers))
                                                          for _, d, t in plans], indices)
        return [_Running(self.episodes - len(plans) + j, v, [r.observation], [], [], d, t)
                for j, ((v, d, t), r) in enumerate(zip(plans, results))]

    def _reward(self, run: _Running, result: EnvResult) -> float:
        reward = transition_reward(self.cfg, result.performance, result.normalized_performance)
        if run.demo is not None and run.demo_step + 1 <= run.demo.num_steps:
            target = np.asarray(run.demo.particles[run.demo_step + 1])
            distance = float(np.linalg.norm(result.observation["particles"] - target, axis=1).mean())
            reward -= self.cfg.imitation_weight * distance
        return reward

    def train(self, venv: VectorEnv, io_: TrainingIO, sink: EpisodeSink | None = None) -> None:
        """Explore and learn until `env_steps`; validation, checkpoints and progress on the way.
        A run restored from a checkpoint goes on from its counters with fresh episodes."""
        cfg, agent = self.cfg, self.agent
        started = time.perf_counter() - self.seconds
        if not self.pretrained:
            self._pretrain(io_, started)
            self.pretrained = True
            self.validate(venv)
        running = self._start(venv, list(range(venv.num_envs)))
        while self.env_steps < cfg.env_steps:
            before = self.env_steps
            actions = agent.explore(np.stack([r.observations[-1]["image"] for r in running]))
            finished = []
            for j, (run, action, result) in enumerate(zip(running, actions, venv.step(actions))):
                if self.env_steps >= cfg.env_steps:
                    break  # the budget ends inside this batch of environments
                obs = run.observations[-1]
                self.buffer.add(obs["image"], obs["state"], action, self._reward(run, result), result.observation["image"],
                                result.observation["state"], done=result.last)
                run.observations.append(result.observation)
                run.results.append(result)
                run.actions.append(action)
                run.demo_step += 1
                self.env_steps += 1
                if self.env_steps % cfg.update_every == 0:
                    for _ in range(cfg.updates_per_block):
                        io_.check_cancelled()
                        self.last_losses = agent.update(self.buffer)
                if result.last:
                    finished.append(j)
                    self.training_curve.append({"env_steps": self.env_steps,
                                                "normalized_performance": result.normalized_performance})
                    if sink is not None:
                        sink(run.index, run.variant, run.observations, run.results, np.asarray(run.actions))
            done = self.env_steps >= cfg.env_steps
            if done or _crossed(before, self.env_steps, cfg.validate_every):
                self.validate(venv, running=None if done else running, free=finished)
            self.seconds = time.perf_counter() - started
            if not done and _crossed(before, self.env_steps, cfg.checkpoint_every):
                io_.save_checkpoint(self.checkpoint())
            if not done and finished:
                for j, run in zip(finished, self._start(venv, finished)):
                    running[j] = run
            recent = [c["normalized_performance"] for c in self.training_curve[-20:]]
            io_.progress(self.env_steps, cfg.env_steps, "env steps", updates=agent.updates,
                         train_p_hat=float(np.mean(recent)) if recent else 0.0,
                         best_validation=self.best["normalized_performance"], **self.last_losses)

    def _pretrain(self, io_: TrainingIO, started: float) -> None:
        """The updates on the demonstrations alone (none without any), with progress and checkpoints
        of their own: no environment step is taken, so the env-step counters would show nothing."""
        total = self.cfg.pretrain_updates if self.buffer.size else 0
        while self.pretrain_done < total:
            io_.check_cancelled()
            self.last_losses = self.agent.update(self.buffer, pretraining=True)
            self.pretrain_done += 1
            if self.pretrain_done < total and self.pretrain_done % self.cfg.pretrain_checkpoint_every == 0:
                self.seconds = time.perf_counter() - started
                io_.save_checkpoint(self.checkpoint())
            io_.progress(self.pretrain_done, total, "pretraining updates", **self.last_losses)

    # -- validation -------------------------------------------------------------------------------

    def validate(self, venv: VectorEnv, running: list[_Running] | None = None, free: list[int] | None = None) -> float:
        """Mean final p-hat of the deterministic policy on the held-out variants; keeps the best.
        The environments of ``running`` episodes (but those in ``free``) get their state back."""
        finals = self.evaluate(venv, self.agent.policy(), busy=running, free=free)
        mean = float(np.mean(finals))
        self.curve.append({"env_steps": self.env_steps, "normalized_performance": mean})
        if mean > self.best["normalized_performance"]:
            self.best = {"normalized_performance": mean, "env_steps": self.env_steps}
            self.best_actor = {k: v.detach().cpu().clone() for k, v in self.agent.policy_actor.state_dict().items()}
        return mean

    def evaluate(self, venv: VectorEnv, policy: ImagePolicy, busy: list[_Running] | None = None,
                 free: list[int] | None = None) -> list[float]:
        """Final p-hat of each held-out variant under ``policy``. Environments busy with a training
        episode (``busy`` minus ``free``) are set back to that episode's state afterwards."""
        cfg = self.cfg
        variants = [venv.sampler(cfg.validation_variant_offset + i) for i in range(cfg.validation_episodes)]
        finals: list[float] = []
        for chunk in _chunks(variants, venv.num_envs):
            indices = list(range(len(chunk)))
            results = venv.reset(chunk, indices=indices)
            while not all(r.last for r in results):
                results = venv.step(policy.act(np.stack([r.observation["image"] for r in results])), indices)
            finals += [r.normalized_performance for r in results]
        if busy is not None:
            restore = [j for j in range(len(busy)) if j not in (free or [])]
            if restore:
                venv.reset([busy[j].variant for j in restore],
                           [_prefix(busy[j]) for j in restore], restore)
        return finals

    def best_policy(self) -> ImagePolicy:
        policy = self.agent.policy()
        if self.best_actor is not None:
            policy.actor.load_state_dict(self.best_actor)
        return policy

    def summary(self, final: list[float]) -> dict[str, Any]:
        return {"learning_curve": self.curve, "training_episodes": self.training_curve,
                "best_validation": self.best, "env_steps": self.env_steps, "updates": self.agent.updates,
                "episodes": self.episodes, "demo_transitions": self.demo_transitions,
                "env_steps_per_s": self.env_steps / self.seconds if self.seconds > 0 else 0.0,
                "seconds": round(self.seconds, 2), "normalized_performance": performance_summary(final)}


def _crossed(before: int, after: int, every: int) -> bool:
    return before // every != after // every


def _prefix(run: _Running) -> np.ndarray:
    """The actions that bring an environment back to this episode's current state (an RSI episode
    first replays the demonstration's)."""
    own = np.asarray(run.actions, dtype=np.float64).reshape(len(run.actions), -1)
    if run.demo is None:
        return own
    start = run.demo_step - len(run.actions)
    return np.concatenate([np.asarray(run.demo.actions[:start], np.float64).reshape(start, -1), own])


def _chunks(items: list, size: int) -> Iterator[list]:
    for i in range(0, len(items), size):
        yield items[i : i + size]
