"""Figures stages put next to their outputs (PNG, headless): what a person would rather look at
than a table of numbers."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def histogram(values: Sequence[float], path: Path, title: str, xlabel: str = "final normalized performance",
              bins: int = 20) -> Path:
    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=110)
    if len(values):
        ax.hist(values, bins=bins, color="#3b75af", edgecolor="white")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("episodes")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def training_curve(curves: dict[str, Sequence[float]], path: Path, title: str, ylabel: str = "loss",
                   best_epoch: int | None = None) -> Path:
    """One line per named curve over epochs (log scale: losses fall by orders of magnitude);
    a dashed line marks the epoch whose checkpoint was kept."""
    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=110)
    for name, values in curves.items():
        ax.plot(range(1, len(values) + 1), values, label=name)
    if best_epoch is not None:
        ax.axvline(best_epoch, color="grey", linestyle="--", linewidth=1, label=f"best (epoch {best_epoch})")
    ax.set_yscale("log")
    ax.set_xlabel("epoch")
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
