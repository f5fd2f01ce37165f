"""The `dynamics` stage: train the forward model on random pick-and-place data, then measure it
against the simulator's own next states on held-out episodes.

The training loop reads top to bottom: stream the data to record files, split by episode, fit
the normalization on the training split, Adam over teacher-forced episodes with early stopping
on the validation loss, keep the best epoch. Then the held-out comparison (the model next to a
"no motion" and a "rigid carry" predictor) and the batched prediction throughput a planner gets.

Outputs: ``model.pt`` (state dict, ``torch.load(..., weights_only=True)``) and ``model.json``
(what rebuilds it; `workers.models.predictor.DynamicsPredictor.load` reads both),
``metrics.json``, ``training_curve.png``.
"""

from __future__ import annotations

import copy
import json
import math
import tempfile
import time
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from pydantic import Field, model_validator

from workers import peak_memory
from workers.context import StageContext
from workers.models.dynamics import (Architecture, CarryScope, DynamicsModel, Head, Loss, ModelConfig, displacement_loss,
                                     save_model)
from workers.models.evaluation import errors, fit_patch_radius, rigid_prediction
from workers.models.predictor import DynamicsPredictor, best_rollout_seconds, particle_picks, pick_device
from workers.models.transitions import EpisodeArrays, iter_batches, split_episodes, stream_to_records
from workers.plots import training_curve
from workers.sim import ThreeBoxesConfig
from workers.sim.action_space import PickPlaceActionSpace
from workers.stages.base import Input, Stage, StageConfig
from workers.stages.datagen import EPISODES_FILE
from workers.stages.envconfig import EnvConfig
from workers.stages.registry import register

METRICS_FILE = "metrics.json"
CURVE_FILE = "training_curve.png"


#: What a carry moves, by task: a box is rigid, so only the boxes held follow the pickers (a
#: share learnt for every box leaks a fraction of the carry onto boxes nothing touches; held-out
#: error 3->1 1.59 -> 1.15 mm, 3->2 5.10 -> 2.93 mm, the rigid carry 1.21 and 6.97); a patch of
#: cloth around the grasp follows it.
CARRY_SCOPES: dict[str, CarryScope] = {"three_boxes": "grasped", "cloth_fold": "patch", "dry_cloth": "patch"}


class DynamicsConfig(StageConfig):
    execution_only = frozenset({"device", "torch_threads", "inference_chunk"})

    env: EnvConfig = Field(default_factory=ThreeBoxesConfig, description="the task of the data (default: the experiment's env)")
    # the model
    architecture: Architecture = Field("cnn_lstm", description="cnn_lstm (the paper's), cnn (no LSTM), lstm (no CNN)")
    conv_channels: int = Field(32, ge=1, description="channels of every 1D conv layer")
    conv_layers: int = Field(4, ge=1, description="1D conv layers; the first has stride 2")
    kernel_size: int = Field(3, ge=1)
    hidden_size: int = Field(32, ge=1, description="LSTM hidden size (the dense layer's width for `cnn`)")
    head: Head = Field("carry", description="carry: a shared MLP per particle giving its share of the pick-to-place "
                                            "offset plus a residual; particle: the same MLP, residual only; dense: the "
                                            "reference's Linear -> LayerNorm -> tanh over all 3N outputs")
    carry_scope: CarryScope | None = Field(None, description="carry head: patch (the share of the offset reaches "
                                                                "any particle: cloth) or grasped (only the one each "
                                                                "picker holds: rigid boxes); None: by task, "
                                                                "CARRY_SCOPES")
    head_hidden: int = Field(32, ge=1, description="width of the per-particle heads' MLP")
    head_layers: int = Field(2, ge=1, description="hidden layers of the per-particle heads' MLP")
    grasp_input: bool = Field(True, description="tell the model the pickers' grasp rule (env.pickers.grasp_radius): "
                                                 "whether each picker holds anything. False: it learns the rule "
                                                 "from the data, as the reference's model does")
    still_without_grasp: bool = Field(
        False, description="with grasp_input: a step where no picker holds anything predicts exactly no motion (the "
                           "simulator's rule) and skips the per-particle head, so a search's candidates in the air "
                           "cost next to nothing. Off by default: it changes which idle steps a search prefers "
                           "(docs/dynamics.md)")
    centroid_input: bool = Field(True, description="also feed the centroid's absolute position (where the world is not "
                                                   "translation invariant: the ground, DryCloth's rail)")
    output_scale_margin: float = Field(1.0, gt=0, description="the output scale starts at this times the training data's "
                                                              "largest displacement per axis")
    # training
    loss: Loss = Field("distance", description="distance (the mean per-particle distance: the l2 metric itself) or mse "
                                                "(the reference's squared error)")
    lr: float = Field(1e-3, gt=0, description="Adam learning rate (at the start, under a schedule)")
    lr_schedule: Literal["constant", "cosine"] = Field(
        "cosine", description="cosine: the learning rate anneals to lr x final_lr_fraction over `epochs` (the "
                              "validation loss keeps falling where a constant rate leaves it noisy)")
    final_lr_fraction: float = Field(0.01, gt=0, le=1, description="the cosine schedule's last rate, as a fraction of lr")
    batch_size: int = Field(32, ge=1, description="episodes per gradient step (each a sequence of `horizon` transitions)")
    epochs: int = Field(300, ge=1)
    patience: int = Field(40, ge=1, description="stop after this many epochs without a better validation loss")
    grad_clip: float | None = Field(1.0, gt=0, description="clip the gradient's norm to this (None: no clipping)")
    val_fraction: float = Field(0.2, gt=0, lt=1, description="fraction of episodes held out (split by episode)")
    seed: int = Field(0, description="seeds the split, the shuffling and the initial weights, with the experiment seed")
    # evaluation
    rigid_patch_radii: tuple[float, ...] = Field(
        (0.0, 0.03, 0.06, 0.1, 0.15, 0.2, 0.3, 0.45, 0.6), min_length=1,
        description="m; the rigid-carry baseline uses the one of these that fits the training split best")
    throughput_population: int = Field(1000, ge=1, description="action sequences per batched prediction when timing it")
    throughput_repeats: int = Field(3, ge=1, description="timed predictions; the fastest counts")
    # execution
    device: Literal["auto", "cpu", "cuda"] = Field("auto", description="auto: CUDA when present")
    torch_threads: int | None = Field(None, ge=1, description="torch intra-op threads (default: torch's own)")
    inference_chunk: int | None = Field(None, ge=1, description="candidates predicted in one batch (default: sized "
                                                              "by particles so the activations stay in cache)")

    @model_validator(mode="after")
    def _stillness_needs_the_rule(self) -> DynamicsConfig:
        if self.still_without_grasp and not self.grasp_input:
            raise ValueError("still_without_grasp: true needs grasp_input: true (the model must be told the grasp rule "
                             "to know that no picker holds anything)")
        return self

    def net_config(self, num_particles: int, num_pickers: int, position_scale: float,
                     displacement_scale: tuple[float, float, float]) -> ModelConfig:
        """This config's architecture for data of this size and normalization."""
        return ModelConfig(
            architecture=self.architecture, num_particles=num_particles, num_pickers=num_pickers,
            conv_channels=self.conv_channels, conv_layers=self.conv_layers, kernel_size=self.kernel_size,
            hidden_size=self.hidden_size, head=self.head, head_hidden=self.head_hidden, head_layers=self.head_layers,
            centroid_input=self.centroid_input, position_scale=position_scale, displacement_scale=displacement_scale,
            action_low=self.env.action_bounds.low, action_high=self.env.action_bounds.high,
            grasp_radius=self.env.pickers.grasp_radius if self.grasp_input else None,
            still_without_grasp=self.still_without_grasp,
            carry_scope=self.carry_scope or CARRY_SCOPES[self.env.task],
        )


@register
class Dynamics(Stage):
    """The 1D-CNN + LSTM forward model, trained on `random_data` and compared with the simulator."""

    kind = "dynamics"
    Config = DynamicsConfig
    inputs = {"data": Input(default="random_data", doc="random pick-and-place episodes (episodes.mcap)")}

    def run(self, ctx: StageContext) -> dict[str, Any]:
        c: DynamicsConfig = self.config
        if c.torch_threads is not None:
            torch.set_num_threads(c.torch_threads)
        device = pick_device(c.device)
        rng = np.random.default_rng([self.seed, c.seed])
        torch.manual_seed(int(rng.integers(2**62)))
        measured_job_only = peak_memory.reset_peak()
        rss_at_start = peak_memory.rss_mb()
        started = time.perf_counter()

        with tempfile.TemporaryDirectory(prefix="dynamics-") as scratch:
            data = stream_to_records(ctx.input("data") / EPISODES_FILE, Path(scratch))
            self._check_data(data)
            train_idx, val_idx = split_episodes(data.num_episodes, c.val_fraction, rng)
            ctx.log(f"{data.num_episodes} episodes x {data.horizon} transitions of {data.num_particles} particles "
                    f"({data.nbytes / 2**20:.1f} MiB on disk): {len(train_idx)} train, {len(val_idx)} held out")

            model = DynamicsModel(self._model_config(data, train_idx)).to(device)
            optimizer = torch.optim.Adam(model.parameters(), lr=c.lr)
            schedule = (torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=c.epochs, eta_min=c.lr * c.final_lr_fraction)
                        if c.lr_schedule == "cosine" else None)
            curves: dict[str, list[float]] = {"train": [], "validation": []}
            best_loss, best_epoch, best_state = math.inf, 0, copy.deepcopy(model.state_dict())
            for epoch in range(1, c.epochs + 1):
                model.train()
                total = 0.0
                for idx in iter_batches(train_idx, c.batch_size, rng):
                    particles, actions = _batch(data, idx, device)
                    loss = displacement_loss(model, particles, actions, c.loss)
                    optimizer.zero_grad()
                    loss.backward()
                    if c.grad_clip is not None:
                        torch.nn.utils.clip_grad_norm_(model.parameters(), c.grad_clip)
                    optimizer.step()
                    total += loss.item() * len(idx)
                if schedule is not None:
                    schedule.step()
                curves["train"].append(total / len(train_idx))
                curves["validation"].append(_mean_loss(model, data, val_idx, c.batch_size, device, c.loss))
                if curves["validation"][-1] < best_loss:
                    best_loss, best_epoch, best_state = curves["validation"][-1], epoch, copy.deepcopy(model.state_dict())
                ctx.progress(epoch, c.epochs, "epochs", train_loss=curves["train"][-1],
                             val_loss=curves["validation"][-1], best_val_loss=best_loss)
                if epoch - best_epoch >= c.patience:
                    ctx.log(f"early stop at epoch {epoch}: no better validation loss since epoch {best_epoch}")
                    break
            model.load_state_dict(best_state)
            model.eval()
            train_seconds, train_peak_mb = time.perf_counter() - started, peak_memory.peak_rss_mb()
            save_model(model, ctx.output_dir)

            space = PickPlaceActionSpace(c.env.action_bounds, model.cfg.num_pickers)
            grasp = c.env.pickers.grasp_radius
            radius = fit_patch_radius((_transitions(data, idx) for idx in iter_batches(train_idx, c.batch_size)),
                                      space, grasp, c.rigid_patch_radii)
            heldout = _heldout_errors(model, data, val_idx, c.batch_size, device, space, grasp, radius)
            throughput = _throughput(model, data, val_idx, c, rng)
            peak_mb = peak_memory.peak_rss_mb()  # now including the batched prediction of a population

        training_curve(curves, ctx.output_dir / CURVE_FILE, ylabel=f"{c.loss} loss", best_epoch=best_epoch,
                       title=f"dynamics {c.architecture}/{c.head} on {c.env.task}: {len(train_idx)} train / "
                             f"{len(val_idx)} held-out episodes (loss in position-scale units)")
        one_step = heldout["one_step"]
        metrics = {
            "error_l2": one_step["model"]["l2"],
            "true_motion": one_step["true_motion"],
            "no_motion_l2": one_step["no_motion"]["l2"],
            "rigid_l2": one_step["rigid"]["l2"],
            "error_chamfer": one_step["model"]["chamfer"],
            "beats_baselines": all(one_step["model"][e] < min(one_step["no_motion"][e], one_step["rigid"][e])
                                   for e in ("l2", "chamfer")),
            "transitions_per_s": throughput["transitions_per_s"],
            "best_epoch": best_epoch,
            "peak_rss_mb": round(train_peak_mb, 1),
            "task": c.env.task,
            "architecture": c.architecture,
            "heldout": heldout,
            "throughput": throughput,
            "training": {
                "epochs_run": len(curves["train"]),
                "best_epoch": best_epoch,
                "best_val_loss": best_loss,
                "curves": curves,
                "seconds": round(train_seconds, 2),
                "train_episodes": len(train_idx),
                "val_episodes": len(val_idx),
                "transitions": int(data.num_episodes * data.horizon),
                "parameters": sum(p.numel() for p in model.parameters()),
                "dataset_mib": round(data.nbytes / 2**20, 2),
                "peak_rss_mb": round(train_peak_mb, 1),
                "peak_rss_with_throughput_mb": round(peak_mb, 1),
                "peak_rss_covers": "this job" if measured_job_only else "the worker process's life",
                "rss_at_start_mb": None if rss_at_start is None else round(rss_at_start, 1),
                "device": str(device),
            },
        }
        (ctx.output_dir / METRICS_FILE).write_text(json.dumps(metrics, indent=2))
        return metrics

    def _check_data(self, data: EpisodeArrays) -> None:
        """The data must come from the task this stage's env describes: the action bounds and the
        grasp radius used below are the env's."""
        env = self.config.env
        if data.task != env.task:
            raise ValueError(f"the data is of task {data.task!r} but env.task is {env.task!r}")
        expected = env.cloth.resolution ** 2 if hasattr(env, "cloth") else len(env.goals)
        if data.num_particles != expected:
            raise ValueError(f"the data has {data.num_particles} particles per state, env describes {expected}")

    def _model_config(self, data: EpisodeArrays, train_idx: np.ndarray) -> ModelConfig:
        """The architecture from the config, the normalization from the training episodes."""
        c = self.config
        sq_radius, count = 0.0, 0
        largest = np.zeros(3)
        for idx in iter_batches(train_idx, c.batch_size):
            p = np.asarray(data.particles[idx], dtype=np.float64)
            sq_radius += float(((p - p.mean(axis=2, keepdims=True)) ** 2).sum(axis=-1).sum())
            count += p.shape[0] * p.shape[1] * p.shape[2]
            largest = np.maximum(largest, np.abs(np.diff(p, axis=1)).max(axis=(0, 1, 2)))
        return c.net_config(data.num_particles, data.actions.shape[-1] // 6, position_scale=math.sqrt(sq_radius / count),
                              displacement_scale=tuple(float(v) for v in largest * c.output_scale_margin))


def _batch(data: EpisodeArrays, idx: np.ndarray, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    """Just these episodes, read from the record files."""
    return torch.from_numpy(data.particles[idx]).to(device), torch.from_numpy(data.actions[idx]).to(device)


def _mean_loss(model: DynamicsModel, data: EpisodeArrays, idx: np.ndarray, batch_size: int, device: torch.device,
               kind: Loss) -> float:
    model.eval()
    total = 0.0
    with torch.inference_mode():
        for batch in iter_batches(idx, batch_size):
            total += displacement_loss(model, *_batch(data, batch, device), kind).item() * len(batch)
    return total / len(idx)


def _transitions(data: EpisodeArrays, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """States, actions and next states of these episodes, flattened to (E*H, ...)."""
    p = np.asarray(data.particles[idx])
    n, a = p.shape[2], data.actions.shape[-1]
    return p[:, :-1].reshape(-1, n, 3), np.asarray(data.actions[idx]).reshape(-1, a), p[:, 1:].reshape(-1, n, 3)


class _ErrorTable:
    """Per-transition errors of each predictor against the true states, averaged at the end."""

    def __init__(self) -> None:
        self.errors: dict[str, dict[str, list[np.ndarray]]] = {}
        self.motion: list[np.ndarray] = []

    def add(self, predictions: dict[str, np.ndarray], start: np.ndarray, truth: np.ndarray) -> None:
        for name, predicted in predictions.items():
            for measure, values in errors(predicted, truth).items():
                self.errors.setdefault(name, {}).setdefault(measure, []).append(values)
        self.motion.append(errors(start, truth)["l2"])

    def summary(self) -> dict[str, Any]:
        return {"true_motion": float(np.concatenate(self.motion).mean()),
                **{name: {m: float(np.concatenate(v).mean()) for m, v in by.items()} for name, by in self.errors.items()}}


def _heldout_errors(model: DynamicsModel, data: EpisodeArrays, idx: np.ndarray, batch_size: int, device: torch.device,
                    space: PickPlaceActionSpace, grasp_radius: float, radius: float) -> dict[str, Any]:
    """Errors against the simulator's states on held-out episodes: one step ahead from the true
    state (the model's recurrent state carried along the true history), and open loop over the
    whole episode from its first state (each prediction fed back, as a planner uses it)."""

    def rigid(states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        return rigid_prediction(states, actions, space, grasp_radius, radius)

    one_step, open_loop = _ErrorTable(), _ErrorTable()
    with torch.inference_mode():
        for batch in iter_batches(idx, batch_size):
            particles, actions = _batch(data, batch, device)
            delta, _ = model(particles[:, :-1], actions)
            model_next = (particles[:, :-1] + delta).cpu().numpy()
            model_final = model.rollout(particles[:, 0], actions)[:, -1].cpu().numpy()
            p, a = particles.cpu().numpy(), actions.cpu().numpy()
            n = p.shape[2]
            cur, nxt, flat_a = p[:, :-1].reshape(-1, n, 3), p[:, 1:].reshape(-1, n, 3), a.reshape(-1, a.shape[-1])
            one_step.add({"model": model_next.reshape(-1, n, 3), "no_motion": cur, "rigid": rigid(cur, flat_a)}, cur, nxt)
            rigid_final = p[:, 0]
            for t in range(data.horizon):
                rigid_final = rigid(rigid_final, a[:, t])
            open_loop.add({"model": model_final, "no_motion": p[:, 0], "rigid": rigid_final}, p[:, 0], p[:, -1])
    result = {"one_step": {"transitions": len(idx) * data.horizon, **one_step.summary()},
              "open_loop": {"episodes": len(idx), "steps": data.horizon, **open_loop.summary()}}
    for table in result.values():
        table["rigid"]["patch_radius"] = radius
    return result


def _throughput(model: DynamicsModel, data: EpisodeArrays, idx: np.ndarray, c: DynamicsConfig,
                rng: np.random.Generator) -> dict[str, Any]:
    """Transitions per second of one batched prediction of a planning population from a
    held-out start state (random action sequences picking on its particles; the weights do not
    change the cost)."""
    predictor = DynamicsPredictor(model, chunk_size=c.inference_chunk)
    first = data.particles[int(idx[0])][0]
    start = torch.from_numpy(first).to(predictor.device)
    actions = torch.from_numpy(particle_picks(first, c.throughput_population, data.horizon, model.cfg, rng)
                               ).to(predictor.device)
    best = best_rollout_seconds(predictor, start, actions, c.throughput_repeats)
    return {"population": c.throughput_population, "horizon": data.horizon, "seconds": best,
            "transitions_per_s": c.throughput_population * data.horizon / best, "device": str(predictor.device)}
