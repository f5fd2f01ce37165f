"""The image policy DMfD trains, as every later stage uses it: RGB image in, pick-and-place action out.

The networks follow the reference implementation of DMfD: a small 2D CNN (one stride-2 conv,
then stride-1 convs, leaky ReLU) flattened into a Linear -> LayerNorm -> tanh feature vector, and
an MLP actor whose mean goes through tanh, with a state-independent log standard deviation. The
critics (in `workers.models.dmfd`) reuse `ImageEncoder` and `mlp`.

Beyond the reference, the actor can be a mixture of such Gaussians (`ActorConfig.components`):
a converted dataset often holds two different good actions for nearly the same image (which of
two boxes equally far from their goals to move first), and one Gaussian fitted to both lands
between them, on neither box. A mixture keeps each as a component; acting takes the mean of the
most probable one.

`ImagePolicy` is the stable interface for the evaluate and deploy stages: ``ImagePolicy.load(dir)``
reads ``policy.pt`` (a state dict, ``torch.load(..., weights_only=True)``) and ``policy.json``
(the `PolicyConfig` that rebuilds the network); ``act`` is deterministic (tanh of the most probable
component's mean) and never augments the image.
"""

from __future__ import annotations

import math
import os
import tempfile
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field, model_validator
from torch import nn

WEIGHTS_FILE = "policy.pt"
CONFIG_FILE = "policy.json"


class _Frozen(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class EncoderConfig(_Frozen):
    """The image encoder shared by the actor and the critics (each has its own weights)."""

    conv_channels: int = Field(32, ge=1, description="channels of every conv layer (the reference: 32)")
    conv_layers: int = Field(4, ge=1, description="conv layers, the first with stride 2 (the reference: 4)")
    kernel_size: int = Field(3, ge=1)
    feature_dim: int = Field(50, ge=1, description="size of the Linear -> LayerNorm -> tanh feature vector")
    leaky_slope: float = Field(0.01, ge=0, description="negative slope of the leaky ReLUs")
    pooling: Literal["flatten", "spatial_softmax"] = Field(
        "flatten", description="what the head sees of the last conv maps: all of them flattened (the reference), or "
                               "each channel's expected image position under a softmax over its pixels (2 numbers a "
                               "channel, to a fraction of a pixel)")


class ActorConfig(_Frozen):
    encoder: EncoderConfig = EncoderConfig()
    hidden: tuple[int, ...] = Field(
        (256, 256), min_length=1,
        description="actor MLP widths; the paper uses (1024, 1024), 256 keeps an update on 2 CPU cores fast enough "
                    "for an environment step every few hundred ms (and 1024 for actor and critics scored no better on "
                    "DryCloth or ClothFold: docs/results.md)")
    log_std_min: float = Field(-6.0, description="the learned log std is clamped to [log_std_min, log_std_max]")
    log_std_max: float = Field(0.0)
    init_log_std: float = Field(-1.0, description="starting log std (exploration noise before any update)")
    components: int = Field(
        1, ge=1, description="Gaussian mixture components of the policy (1: the reference's single Gaussian); "
                             "more keep distinct good actions for one image apart instead of averaging them")

    @model_validator(mode="after")
    def _ordered(self) -> ActorConfig:
        if not self.log_std_min < self.log_std_max:
            raise ValueError(f"log_std_min {self.log_std_min} must be below log_std_max {self.log_std_max}")
        if not self.log_std_min <= self.init_log_std <= self.log_std_max:
            raise ValueError(f"init_log_std {self.init_log_std} must lie in [{self.log_std_min}, {self.log_std_max}]")
        return self


class PolicyConfig(_Frozen):
    """Everything `policy.json` holds: what rebuilds the actor and what it expects."""

    num_pickers: int = Field(ge=1)
    image_size: int = Field(32, ge=8, description="square RGB images of this side, in pixels")
    task: str = Field("", description="the task it was trained on (informational)")
    actor: ActorConfig = ActorConfig()

    @property
    def action_dim(self) -> int:
        return 6 * self.num_pickers


def images_to_tensor(images: np.ndarray | torch.Tensor, device: torch.device | str = "cpu") -> torch.Tensor:
    """(B, H, W, 3) uint8 -> (B, 3, H, W) float in [0, 1], the networks' input."""
    x = torch.as_tensor(images, device=device)
    if x.dtype != torch.uint8 or x.ndim != 4 or x.shape[-1] != 3:
        raise ValueError(f"images must be uint8 of shape (B, H, W, 3), got {x.dtype} {tuple(x.shape)}")
    return x.permute(0, 3, 1, 2).float().div_(255.0)


def mlp(sizes: list[int]) -> nn.Sequential:
    """Linear layers of these sizes with ReLU between them (none after the last)."""
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        layers.append(nn.Linear(a, b))
        if i < len(sizes) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class SpatialSoftArgmax(nn.Module):
    """(B, C, H, W) maps -> (B, 2C): per channel the expected (x, y) in [-1, 1] under a softmax over
    its pixels. A pick point is a position in the image; flattened maps make the head learn each
    position as a separate input, this hands it over directly and below the pixel grid."""

    def __init__(self, height: int, width: int):
        super().__init__()
        ys, xs = torch.meshgrid(torch.linspace(-1, 1, height), torch.linspace(-1, 1, width), indexing="ij")
        self.register_buffer("grid", torch.stack([xs.reshape(-1), ys.reshape(-1)], dim=1), persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, c = x.shape[:2]
        weights = torch.softmax(x.reshape(b, c, -1), dim=-1)
        return (weights @ self.grid).reshape(b, 2 * c)


class ImageEncoder(nn.Module):
    def __init__(self, cfg: EncoderConfig, image_size: int):
        super().__init__()
        convs: list[nn.Module] = []
        channels = 3
        for i in range(cfg.conv_layers):
            convs += [nn.Conv2d(channels, cfg.conv_channels, cfg.kernel_size, stride=2 if i == 0 else 1),
                      nn.LeakyReLU(cfg.leaky_slope)]
            channels = cfg.conv_channels
        with torch.no_grad():
            maps = nn.Sequential(*convs)(torch.zeros(1, 3, image_size, image_size)).shape[1:]
        spatial = cfg.pooling == "spatial_softmax"
        # The pooling is not part of ``convs``: an actor whose conv layers are the critics' may
        # still pool their maps its own way.
        self.convs = nn.Sequential(*convs)
        self.pool = SpatialSoftArgmax(*maps[1:]) if spatial else nn.Flatten()
        flat = 2 * maps[0] if spatial else maps.numel()
        self.head = nn.Sequential(nn.Linear(flat, cfg.feature_dim), nn.LayerNorm(cfg.feature_dim), nn.Tanh())
        self.feature_dim = cfg.feature_dim

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, 3, H, W) in [0, 1] -> (B, feature_dim) in [-1, 1]."""
        return self.features(self.convs(x))

    def features(self, maps: torch.Tensor) -> torch.Tensor:
        """The last conv layer's maps (B, C, h, w) -> (B, feature_dim)."""
        return self.head(self.pool(maps))


class SquashedMixture:
    """A mixture of diagonal Gaussians over pre-tanh actions u; the action is tanh(u). One
    component is the reference's squashed Gaussian."""

    def __init__(self, logits: torch.Tensor, means: torch.Tensor, log_std: torch.Tensor):
        self.logits = logits  # (B, K)
        self.means = means  # (B, K, A)
        self.log_std = log_std  # (K, A)

    @property
    def components(self) -> int:
        return self.means.shape[1]

    def log_prob(self, pre_tanh: torch.Tensor) -> torch.Tensor:
        """log pi(a) of a = tanh(u), (B, A) -> (B,). The change of variables subtracts
        log(1 - tanh(u)^2), written stably as 2 (log 2 - u - softplus(-2u))."""
        z = (pre_tanh[:, None, :] - self.means) * torch.exp(-self.log_std)
        per_component = (-0.5 * z.square() - self.log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
        log_mixture = torch.logsumexp(torch.log_softmax(self.logits, -1) + per_component, -1)
        correction = 2.0 * (math.log(2.0) - pre_tanh - nn.functional.softplus(-2.0 * pre_tanh))
        return log_mixture - correction.sum(-1)

    def rsample(self, generator: torch.Generator | None = None) -> torch.Tensor:
        """A pre-tanh sample (B, A), reparameterized within the component drawn for each row (the
        draw itself carries no gradient; log_prob still reaches the weights)."""
        if self.components == 1:
            mean, std = self.means[:, 0], self.log_std[0].exp()
        else:
            k = torch.multinomial(torch.softmax(self.logits, -1), 1, generator=generator).squeeze(-1)
            mean, std = self._pick(k), self.log_std[k].exp()
        return mean + std * torch.randn(mean.shape, generator=generator, device=mean.device)

    def mode(self) -> torch.Tensor:
        """The mean of each row's most probable component (B, A): the deterministic action's u."""
        return self._pick(self.logits.argmax(-1))

    def _pick(self, k: torch.Tensor) -> torch.Tensor:
        return self.means[torch.arange(len(k), device=k.device), k]


class Actor(nn.Module):
    """A (mixture of) Gaussian(s) in pre-tanh space whose tanh is the normalized action."""

    def __init__(self, cfg: PolicyConfig):
        super().__init__()
        a = cfg.actor
        self.cfg = cfg
        self.encoder = ImageEncoder(a.encoder, cfg.image_size)
        k = a.components
        # one component needs no weight: its output layer and log std keep the reference's shapes
        self.trunk = mlp([a.encoder.feature_dim, *a.hidden, k * cfg.action_dim + (k if k > 1 else 0)])
        self.log_std = nn.Parameter(torch.full((k * cfg.action_dim,), a.init_log_std))

    def forward(self, x: torch.Tensor) -> SquashedMixture:
        """Images (B, 3, H, W) -> the policy's distribution over pre-tanh actions."""
        return self.from_conv(self.encoder.convs(x))

    def from_conv(self, conv: torch.Tensor) -> SquashedMixture:
        """The same from the encoder's conv maps (training shares them with the critics)."""
        a, dim = self.cfg.actor, self.cfg.action_dim
        out = self.trunk(self.encoder.features(conv))
        means = out[:, : a.components * dim].reshape(len(out), a.components, dim)
        logits = out[:, a.components * dim:] if a.components > 1 else out.new_zeros(len(out), 1)
        log_std = self.log_std.clamp(a.log_std_min, a.log_std_max).reshape(a.components, dim)
        return SquashedMixture(logits, means, log_std)


def atanh(actions: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    """The pre-tanh value of actions in [-1, 1], clipped just inside so the edges stay finite."""
    return torch.atanh(actions.clamp(-1.0 + eps, 1.0 - eps))


class ImagePolicy:
    """The trained (or an untrained) actor, acting deterministically on uint8 images."""

    def __init__(self, actor: Actor, device: torch.device | str = "cpu"):
        self.device = torch.device(device)
        self.actor = actor.to(self.device).eval()
        self.config: PolicyConfig = actor.cfg

    @classmethod
    def untrained(cls, config: PolicyConfig, seed: int = 0, device: str = "cpu") -> ImagePolicy:
        """Freshly initialized weights, seeded (for tests and as training's starting point)."""
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            actor = Actor(config)
        return cls(actor, device)

    @classmethod
    def load(cls, directory: str | Path, device: str = "cpu") -> ImagePolicy:
        """From a directory holding ``policy.pt`` and ``policy.json`` (the dmfd stage's output)."""
        directory = Path(directory)
        for name in (WEIGHTS_FILE, CONFIG_FILE):
            if not (directory / name).is_file():
                raise FileNotFoundError(f"no {name} in {directory}: not a saved image policy")
        cfg = PolicyConfig.model_validate_json((directory / CONFIG_FILE).read_text())
        actor = Actor(cfg)
        actor.load_state_dict(torch.load(directory / WEIGHTS_FILE, map_location="cpu", weights_only=True))
        return cls(actor, device)

    def save(self, directory: Path) -> None:
        """Both files, each written under a temporary name and renamed into place."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        state = {k: v.detach().cpu() for k, v in self.actor.state_dict().items()}
        _atomic_write(directory / WEIGHTS_FILE, lambda f: torch.save(state, f))
        text = self.config.model_dump_json(indent=2).encode()
        _atomic_write(directory / CONFIG_FILE, lambda f: f.write(text))

    @property
    def num_pickers(self) -> int:
        return self.config.num_pickers

    @property
    def image_size(self) -> int:
        return self.config.image_size

    @property
    def action_dim(self) -> int:
        return self.config.action_dim

    def act(self, images: np.ndarray) -> np.ndarray:
        """(H, W, 3) or (B, H, W, 3) uint8 -> (A,) or (B, A) in [-1, 1]: tanh of the (most probable
        component's) mean."""
        images = np.asarray(images)
        single = images.ndim == 3
        batch = images[None] if single else images
        if batch.ndim != 4 or batch.shape[1:] != (self.image_size, self.image_size, 3):
            raise ValueError(f"this policy takes uint8 images of shape ({self.image_size}, {self.image_size}, 3), "
                             f"got {images.dtype} {images.shape}")
        with torch.inference_mode():
            mode = self.actor(images_to_tensor(batch, self.device)).mode()
            actions = torch.tanh(mode).cpu().numpy().astype(np.float64)
        return actions[0] if single else actions


def _atomic_write(path: Path, write) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
