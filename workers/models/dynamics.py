"""The learned forward model of MAIL: particles and a pick-and-place action in, the particles'
displacement out (a 1D CNN over the particle sequence, an LSTM over the steps of a sequence).

Positions enter relative to the cloth's (or boxes') centroid and divided by a length scale
fitted on the training data, and the action's pick and place points enter in that same frame,
so the model sees the same input wherever the cloth lies; the centroid itself is an optional
extra input, for tasks where the world is not translation invariant (DryCloth's rail, the
ground's height). The particle count fixes only the size of the flattened CNN features (and of
the dense head's output layer); the normalization does not depend on it.

The architecture choices are the paper's ablation: ``cnn_lstm`` (the paper's model), ``cnn``
(the LSTM replaced by a dense layer, so no memory across steps) and ``lstm`` (no CNN: the
flattened positions go straight into the LSTM).

Three output heads: ``dense`` is the reference's (Linear to all 3N outputs, LayerNorm, tanh, a
learned scale); ``particle`` asks once per particle (its position, its distance to the pick
point and whether it is the particle nearest it, with the step's recurrent output and action)
through a small shared MLP; ``carry`` is
``particle`` plus each particle's learned share of the offset from what the picker grasps (the
particle nearest its pick point: the picker snaps onto it) to the place point, so a rigid carry
is exactly representable and the network learns the departures from it. ``carry`` has the
lowest held-out l2 error of the three on every task we ran, and ``dense`` fails on ThreeBoxes.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Literal, NamedTuple

import torch
import torch.nn.functional as F
from pydantic import BaseModel, ConfigDict, Field
from torch import nn

Architecture = Literal["cnn_lstm", "cnn", "lstm"]
Head = Literal["carry", "particle", "dense"]
Loss = Literal["mse", "distance"]
CarryScope = Literal["patch", "grasped"]

#: Squared position-scale units added under the distance loss's square root: keeps its
#: gradient finite where the error is zero, far below any error that matters.
_DISTANCE_EPS = 1e-8

#: A linear layer's output width is padded to a multiple of this for its matmul: MKL's sgemm
#: with a narrow output is about twice as slow as with 16 columns on an AVX2 CPU (the carry
#: head's last layer, 65,536 rows x 32 inputs: 6 outputs 2.35 ms median, 16 outputs 1.09 ms).
#: oneDNN's kernel (below) is as fast either way, but keeps the padding: unpadded, its sums
#: differ from the padded matmul's in the last bit.
MATMUL_ALIGN = 16

#: Rows from which the per-particle head's matmuls run on oneDNN's kernel instead of torch's
#: default one (MKL's sgemm) on the CPU. For its tall, narrow products oneDNN is 2-2.5x faster
#: and gives the same sums to the bit (65,536 rows x 32 inputs, 32 outputs: 1.05 against 2.53 ms
#: on one core of an AMD EPYC; 16 outputs 0.51 against 1.10 ms), while on a few hundred rows its
#: fixed cost per call loses (256 rows: 17 against 10 us). Only without autograd: the fused call
#: has no backward.
ONEDNN_MIN_ROWS = 4096
#: oneDNN's linear with a fused activation (the kernel torch's inductor uses on the CPU); None in
#: a torch built without it.
_onednn_linear = (torch.ops.mkldnn._linear_pointwise
                  if torch.backends.mkldnn.is_available() and hasattr(torch.ops.mkldnn, "_linear_pointwise") else None)

WEIGHTS_FILE = "model.pt"
CONFIG_FILE = "model.json"

#: (h, c) of the LSTM, each (1, B, hidden); None for the ``cnn`` architecture and before step 0.
State = tuple[torch.Tensor, torch.Tensor] | None


class ModelConfig(BaseModel):
    """Everything needed to rebuild a trained model: its shape and the normalization fitted on
    its training data. The stage config holds the defaults; this has none (but the fields that
    older checkpoints lack), so a checkpoint always says exactly what it is."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    architecture: Architecture
    num_particles: int = Field(ge=1)
    num_pickers: int = Field(ge=1)
    conv_channels: int = Field(ge=1)
    conv_layers: int = Field(ge=1)
    kernel_size: int = Field(ge=1)
    hidden_size: int = Field(ge=1)
    head: Head
    head_hidden: int = Field(ge=1)
    head_layers: int = Field(ge=1)
    centroid_input: bool
    position_scale: float = Field(gt=0, description="m: centroid-relative positions are divided by this")
    displacement_scale: tuple[float, float, float] = Field(description="m per axis: the initial output scale")
    action_low: tuple[float, float, float] = Field(description="task-frame point that a normalized -1 maps to")
    action_high: tuple[float, float, float] = Field(description="task-frame point that a normalized +1 maps to")
    grasp_radius: float | None = Field(
        None, gt=0, description="m: the pickers' grasp radius, when the model is told the grasp rule (a picker holds "
                                "the nearest particle within it, or nothing); None for a model that must learn it "
                                "(and for checkpoints written before the field existed)")
    still_without_grasp: bool = Field(
        False, description="with the grasp rule: a step where no picker holds anything predicts exactly no motion, as "
                           "the simulator runs no physics for it, and skips the per-particle head (False: the head's "
                           "residual, as checkpoints written before the field existed)")

    carry_scope: CarryScope = Field(
        "patch", description="which particles the carry head's share of the pick-to-place offset reaches: patch (any: "
                             "a cloth patch around the grasp moves along) or grasped (only those a picker holds: a "
                             "rigid object, such as a box, moves with its pickers and pushes the others only through "
                             "the residual)")

    @property
    def action_dim(self) -> int:
        return 6 * self.num_pickers

    @property
    def action_input_dim(self) -> int:
        """What a step feeds the core and the head's context about its action: the pick and place
        points, and per picker whether it holds anything when the grasp rule is known."""
        return self.action_dim + (self.num_pickers if self.grasp_radius is not None else 0)


def particle_linear(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None = None,
                    leaky_slope: float | None = None) -> torch.Tensor:
    """``F.linear(x, weight, bias)``, then a leaky ReLU of ``leaky_slope`` when one is given: on
    a big enough CPU batch outside autograd, one oneDNN call (``ONEDNN_MIN_ROWS``) with the
    activation fused into it; otherwise the two torch ops. ``weight`` should be contiguous (a
    strided view changes oneDNN's sums in the last bit)."""
    rows = x.numel() // x.shape[-1]
    if (_onednn_linear is not None and rows >= ONEDNN_MIN_ROWS and x.device.type == "cpu"
            and x.dtype == torch.float32 and not torch.is_grad_enabled()):
        activation, scalars = ("none", []) if leaky_slope is None else ("leaky_relu", [leaky_slope])
        y = _onednn_linear(x.reshape(rows, x.shape[-1]), weight, bias, activation, scalars, "")
        return y.reshape(*x.shape[:-1], weight.shape[0])
    y = F.linear(x, weight, bias)
    return y if leaky_slope is None else F.leaky_relu_(y, leaky_slope)


def aligned_linear(x: torch.Tensor, layer: nn.Linear) -> torch.Tensor:
    """``layer(x)``, its matmul padded with zero rows to ``MATMUL_ALIGN`` outputs (the extra
    outputs are dropped: a view, so the caller copies what it keeps anyway)."""
    pad = -layer.out_features % MATMUL_ALIGN
    if not pad:
        return particle_linear(x, layer.weight, layer.bias)
    bias = None if layer.bias is None else F.pad(layer.bias, (0, pad))
    return particle_linear(x, F.pad(layer.weight, (0, 0, 0, pad)), bias)[..., :layer.out_features]


def _conv_length(length: int, kernel: int, stride: int, padding: int) -> int:
    return (length + 2 * padding - kernel) // stride + 1


class ParticleEncoder(nn.Module):
    """The 1D CNN over the particle sequence: the first layer halves its length, the others keep
    it (padding keeps a short sequence, such as three boxes, from vanishing)."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        k, pad = cfg.kernel_size, cfg.kernel_size // 2
        layers: list[nn.Module] = []
        channels, length = 3, cfg.num_particles
        for i in range(cfg.conv_layers):
            stride = 2 if i == 0 else 1
            layers += [nn.Conv1d(channels, cfg.conv_channels, k, stride=stride, padding=pad), nn.LeakyReLU()]
            channels, length = cfg.conv_channels, _conv_length(length, k, stride, pad)
        self.net = nn.Sequential(*layers, nn.Flatten())
        self.out_dim = channels * length

    def forward(self, rel: torch.Tensor) -> torch.Tensor:
        """(B, N, 3) normalized positions -> (B, out_dim).

        Each Conv1d runs as a 2D convolution of height 1 on channels-last tensors: oneDNN then
        convolves the positions as they lie in memory (transposed, they are that layout already)
        instead of reordering to and from its blocked format around every layer. The encoder of
        a 256-candidate batch of a 16x16 cloth on one thread: 25.6 -> 13.9 ms median."""
        x = rel.transpose(1, 2).unsqueeze(2).contiguous(memory_format=torch.channels_last)
        for layer in self.net:
            if isinstance(layer, nn.Conv1d):
                x = F.conv2d(x, layer.weight.unsqueeze(2), layer.bias, stride=(1, layer.stride[0]),
                             padding=(0, layer.padding[0]))
            else:
                x = layer(x)
        return x


class Encoded(NamedTuple):
    """What a step needs of a state before the action is known: a planner computes it once for
    a start state shared by a whole population (leading dim 1, broadcast against the actions).
    Leading dims (...) as the positions had."""

    features: torch.Tensor  # (..., F): the encoder's, plus the scaled centroid when it is an input
    centroid: torch.Tensor  # (..., 3) metres
    rel: torch.Tensor  # (..., N, 3) centroid-relative positions / position_scale


class ParticleHead(nn.Module):
    """Each particle's displacement from its own position and distances to the pick points
    plus the step's global context (recurrent output and action): a query per particle, so the
    displacement field is not squeezed through one linear map of a small hidden vector.

    With ``carry``, it also gives each particle its share (per picker and axis, in [0, 1]) of
    the offset from the grasped particle to the place point; the caller adds that share of the
    offset to the free residual, so carrying a patch rigidly is something the model can say
    exactly, and what it learns is how the world departs from that."""

    def __init__(self, cfg: ModelConfig, context_dim: int, carry: bool):
        super().__init__()
        width = cfg.head_hidden
        self.num_pickers = cfg.num_pickers
        self.carry = carry
        self.particle_in = nn.Linear(3 + 2 * cfg.num_pickers, width)
        self.context_in = nn.Linear(context_dim, width, bias=False)
        layers: list[nn.Module] = [nn.LeakyReLU(inplace=True)]  # in place: P x N x width is the largest tensor
        for _ in range(cfg.head_layers - 1):
            layers += [nn.Linear(width, width), nn.LeakyReLU(inplace=True)]
        #: residual (3) and, with carry, shares (3k) from one layer: a 3-wide matmul is slow
        self.body = nn.Sequential(*layers, nn.Linear(width, 3 + (3 * cfg.num_pickers if carry else 0)))

    def forward(self, rel: torch.Tensor, grasp: torch.Tensor,
                context: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """(B, T, N, 3) positions, (B, T, N, 2k) grasp features (per picker: the distance to its
        pick point, and how much farther that is than the nearest particle's: 0 for the one it
        would grasp), (B, T, C) context (whether each picker holds anything is in it, when the
        model knows the grasp rule) -> the residual (B, T, N, 3) in [-1, 1] and, with
        ``carry``, the shares (B, T, N, k, 3)."""
        # x is the size of the population times the particles: the sums are in place, and the
        # bias rides on the per-candidate context instead of being copied into x first.
        w = self.particle_in.weight
        if rel.shape[:-1] == grasp.shape[:-1]:
            x = particle_linear(torch.cat([rel, grasp], dim=-1), w)
        else:  # one state shared by the whole population (leading dim 1): its product is made once
            x = particle_linear(grasp, w[:, 3:].contiguous()).add_(F.linear(rel, w[:, :3]))
        x.add_((self.context_in(context) + self.particle_in.bias).unsqueeze(-2))
        *hidden, last = self.body
        x = hidden[0](x)  # the first layer's activation, after the context is added
        for linear, activation in zip(hidden[1::2], hidden[2::2], strict=True):
            x = particle_linear(x, linear.weight, linear.bias, activation.negative_slope)
        out = aligned_linear(x, last)
        # Contiguous copies first: torch's tanh and sigmoid on a strided slice of the (padded)
        # output run about 10x slower than on a dense tensor (they were a quarter of a CEM plan).
        residual = torch.tanh(out[..., :3].contiguous())
        share = torch.sigmoid(out[..., 3:].contiguous()).unflatten(-1, (self.num_pickers, 3)) if self.carry else None
        return residual, share


class DynamicsModel(nn.Module):
    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        n = cfg.num_particles
        self.register_buffer("action_low", torch.tensor(cfg.action_low, dtype=torch.float32), persistent=False)
        self.register_buffer("action_high", torch.tensor(cfg.action_high, dtype=torch.float32), persistent=False)
        if cfg.architecture == "lstm":
            self.encoder: nn.Module = nn.Flatten()
            state_dim = 3 * n
        else:
            self.encoder = ParticleEncoder(cfg)
            state_dim = self.encoder.out_dim
        core_in = state_dim + (3 if cfg.centroid_input else 0) + cfg.action_input_dim
        if cfg.architecture == "cnn":
            self.core: nn.Module = nn.Sequential(nn.Linear(core_in, cfg.hidden_size), nn.LeakyReLU())
        else:
            self.core = nn.LSTM(core_in, cfg.hidden_size, num_layers=1, batch_first=True)
        if cfg.head == "dense":
            self.head: nn.Module = nn.Sequential(nn.Linear(cfg.hidden_size, 3 * n), nn.LayerNorm(3 * n), nn.Tanh())
        else:
            self.head = ParticleHead(cfg, cfg.hidden_size + cfg.action_input_dim, carry=cfg.head == "carry")
        #: Metres per unit of the tanh output, per axis; starts at the data's largest
        #: displacement and is learned with the rest.
        self.output_scale = nn.Parameter(torch.tensor(cfg.displacement_scale, dtype=torch.float32))

    @property
    def recurrent(self) -> bool:
        return isinstance(self.core, nn.LSTM)

    def encode(self, particles: torch.Tensor) -> Encoded:
        """(..., N, 3) positions in metres -> their encoding."""
        lead = particles.shape[:-2]
        flat = particles.reshape(-1, *particles.shape[-2:])
        centroid = flat.mean(dim=1)
        rel = (flat - centroid[:, None]) / self.cfg.position_scale
        features = self.encoder(rel)
        if self.cfg.centroid_input:
            features = torch.cat([features, centroid / self.cfg.position_scale], dim=-1)
        return Encoded(features.reshape(*lead, -1), centroid.reshape(*lead, 3), rel.reshape(particles.shape))

    def action_points(self, actions: torch.Tensor, centroid: torch.Tensor) -> torch.Tensor:
        """Normalized actions (..., 6k) -> their 2k pick then place points (..., 2k, 3) relative
        to the centroid, in the scaled frame of the positions (clipped to [-1, 1] first, as the
        simulator does)."""
        points = actions.clamp(-1.0, 1.0).reshape(*actions.shape[:-1], -1, 3)
        world = self.action_low + (points + 1.0) * 0.5 * (self.action_high - self.action_low)
        return (world - centroid.unsqueeze(-2)) / self.cfg.position_scale

    def _lstm_step(self, features: torch.Tensor, action: torch.Tensor, state: State) -> tuple[torch.Tensor, State]:
        """One LSTM step, its input product split into the features' and the action's: features
        shared by a population (leading dim 1) are multiplied once instead of once per candidate,
        and no (features, action) concatenation is copied. The same gates as ``nn.LSTM`` (order
        i, f, g, o); for one step at a time it is also faster than ``nn.LSTM``'s oneDNN kernel
        on the CPU (a DryCloth CEM plan of 16,000 candidates, horizon 2: 1.91 -> 1.48 s)."""
        lstm = self.core
        w = lstm.weight_ih_l0
        nf = features.shape[-1]
        gates = F.linear(features, w[:, :nf]) + F.linear(action, w[:, nf:], lstm.bias_ih_l0 + lstm.bias_hh_l0)
        if state is None:
            i, _, g, o = gates.chunk(4, dim=-1)  # the forget gate multiplies the zero cell state
            c = torch.sigmoid(i) * torch.tanh(g)
        else:
            h0, c0 = (x.transpose(0, 1) for x in state)
            gates = gates + F.linear(h0, lstm.weight_hh_l0)
            i, f, g, o = gates.chunk(4, dim=-1)
            c = torch.sigmoid(f) * c0 + torch.sigmoid(i) * torch.tanh(g)
        h = torch.sigmoid(o) * torch.tanh(c)
        return h, (h.transpose(0, 1).contiguous(), c.transpose(0, 1).contiguous())

    def transition(self, enc: Encoded, actions: torch.Tensor, state: State = None) -> tuple[torch.Tensor, State]:
        """Encoded states (leading dims B, T, or 1, 1 for one state shared by B candidates) and
        actions (B, T, 6k) -> displacements (B, T, N, 3) in metres and the recurrent state after
        the last step."""
        points = self.action_points(actions, enc.centroid)
        action = points.flatten(-2)
        k = self.cfg.num_pickers
        picks, places = points[..., :k, :], points[..., k:, :]
        holds = None
        if self.cfg.head != "dense" or self.cfg.grasp_radius is not None:
            pick_distance = (enc.rel.unsqueeze(-2) - picks.unsqueeze(-3)).norm(dim=-1)  # (B, T, N, k)
            nearest = pick_distance.min(dim=-2, keepdim=True)  # (B, T, 1, k): what each picker would grasp
        if self.cfg.grasp_radius is not None:
            # The simulator's rule, not something to learn: a picker whose nearest particle lies
            # beyond the radius holds nothing and moves nothing. Learnt, the step at the radius
            # comes out smooth, and a planner then favours picks just outside it.
            holds = (nearest.values <= self.cfg.grasp_radius / self.cfg.position_scale).to(pick_distance.dtype)
            action = torch.cat([action, holds.squeeze(-2)], dim=-1)
        if self.recurrent and actions.shape[1] == 1:
            y, state = self._lstm_step(enc.features, action, state)
        else:
            x = torch.cat([enc.features.expand(*action.shape[:-1], -1), action], dim=-1)
            if self.recurrent:
                y, state = self.core(x, state)
            else:
                y = self.core(x)
        if self.cfg.head == "dense":
            return self.head(y).reshape(*y.shape[:2], self.cfg.num_particles, 3) * self.output_scale, state
        head_inputs = (pick_distance, nearest.values, nearest.indices, holds, torch.cat([y, action], dim=-1), places)
        if holds is not None and self.cfg.still_without_grasp:
            # The simulator's rule again: where no picker holds anything it runs no physics at
            # all, so the state stays exactly as it was. Most of a search's candidates for a step
            # without a teacher step pick in the air (96% of those drawn over a cloth task's
            # action space), so the per-particle head runs only on the rows that hold something.
            rows = holds.amax(dim=-1).flatten().nonzero().squeeze(-1)  # (B * T,) flat indices
            if len(rows) < holds[..., 0, 0].numel():
                return self._held_rows_displacement(enc.rel, rows, actions.shape[:-1], head_inputs), state
        return self._head_displacement(enc.rel, *head_inputs), state

    def _held_rows_displacement(self, rel: torch.Tensor, rows: torch.Tensor, lead: torch.Size,
                                head_inputs: tuple) -> torch.Tensor:
        """The head's displacements (B, T, N, 3) computed only at the flat (B * T) ``rows``; zero
        elsewhere."""
        delta = rel.new_zeros(*lead, self.cfg.num_particles, 3)
        if len(rows):
            def take(x: torch.Tensor) -> torch.Tensor:
                return x.expand(*lead, *x.shape[2:]).flatten(0, 1)[rows].unsqueeze(1)

            shared = rel if rel.shape[:2] == (1, 1) else take(rel)
            delta.view(-1, self.cfg.num_particles, 3)[rows] = self._head_displacement(
                shared, *(take(x) for x in head_inputs))[:, 0]
        return delta

    def _head_displacement(self, rel: torch.Tensor, pick_distance: torch.Tensor, nearest: torch.Tensor,
                           nearest_index: torch.Tensor, holds: torch.Tensor | None, context: torch.Tensor,
                           places: torch.Tensor) -> torch.Tensor:
        """The per-particle head's displacements (B, T, N, 3) in metres: its residual plus, with
        ``carry``, each particle's share of the offset from what each picker grasps to its place."""
        grasp = torch.cat([pick_distance, pick_distance - nearest], dim=-1)
        residual, share = self.head(rel, grasp, context)
        delta = residual * self.output_scale
        if share is not None:
            if self.cfg.carry_scope == "grasped":
                # Per picker the one-hot of what it grasps (when it holds anything), then which
                # particles any picker holds: every picker's offset may reach those (a box two
                # pickers hold lands by where both carry it), nothing reaches the rest.
                grasps = torch.zeros_like(pick_distance).scatter_(-2, nearest_index, 1.0 if holds is None else holds)
                share = share * grasps.amax(dim=-1, keepdim=True).unsqueeze(-1)
            # A picker snaps onto what it grasps, so a carried object moves by the place point
            # minus the grasped particle's position, not minus the pick point.
            grasped = torch.take_along_dim(rel, nearest_index.squeeze(-2).unsqueeze(-1), dim=-2)
            offset = (places - grasped) * self.cfg.position_scale  # (B, T, k, 3) metres
            if holds is not None:
                offset = offset * holds.transpose(-1, -2)
            delta = delta + (share * offset.unsqueeze(-3)).sum(dim=-2)
        return delta

    def forward(self, particles: torch.Tensor, actions: torch.Tensor, state: State = None) -> tuple[torch.Tensor, State]:
        """Teacher-forced steps: positions (B, T, N, 3) and actions (B, T, 6k) -> displacements
        (B, T, N, 3) and the recurrent state, carried from step to step."""
        return self.transition(self.encode(particles), actions, state)

    def rollout(self, positions: torch.Tensor, actions: torch.Tensor, encoded: Encoded | None = None) -> torch.Tensor:
        """Open loop: start states (B, N, 3) and action sequences (B, H, 6k) -> the predicted
        states after each action (B, H, N, 3), each prediction fed back as the next input.
        ``encoded`` is ``encode(positions)`` when the caller has it already, with leading dim 1
        when every candidate starts from the same state."""
        enc = encoded if encoded is not None else self.encode(positions)
        state: State = None
        out = []
        for t in range(actions.shape[1]):
            delta, state = self.transition(Encoded(*(x.unsqueeze(1) for x in enc)), actions[:, t:t + 1], state)
            positions = positions + delta[:, 0]
            out.append(positions)
            if t + 1 < actions.shape[1]:
                enc = self.encode(positions)
        return torch.stack(out, dim=1)


def displacement_loss(model: DynamicsModel, particles: torch.Tensor, actions: torch.Tensor,
                      kind: Loss = "mse") -> torch.Tensor:
    """The displacement error over episodes (B, H+1, N, 3) and their actions (B, H, 6k),
    teacher-forced (every step sees the true state), in units of the position scale.

    ``mse`` is the reference's squared error; ``distance`` is the mean per-particle distance,
    the held-out l2 metric itself: unlike the square it keeps pulling small errors to zero, so
    the many particles an action leaves where they are get predicted to stay put."""
    delta, _ = model(particles[:, :-1], actions)
    error = (delta - (particles[:, 1:] - particles[:, :-1])) / model.cfg.position_scale
    if kind == "mse":
        return torch.mean(error ** 2)
    return torch.mean(torch.sqrt((error ** 2).sum(dim=-1) + _DISTANCE_EPS))


def save_model(model: DynamicsModel, directory: Path) -> None:
    """A state dict (loadable with ``weights_only=True``) and the config that rebuilds it."""
    directory.mkdir(parents=True, exist_ok=True)
    torch.save(model.state_dict(), directory / WEIGHTS_FILE)
    (directory / CONFIG_FILE).write_text(json.dumps(model.cfg.model_dump(mode="json"), indent=2))


def load_model(directory: Path, device: torch.device | str = "cpu") -> DynamicsModel:
    cfg = ModelConfig.model_validate_json((Path(directory) / CONFIG_FILE).read_text())
    model = DynamicsModel(cfg)
    model.load_state_dict(torch.load(Path(directory) / WEIGHTS_FILE, map_location=device, weights_only=True))
    return model.to(device).eval()
