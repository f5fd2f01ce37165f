"""Figures stages put next to their outputs (PNG, headless): what a person would rather look at
than a table of numbers."""

from __future__ import annotations

import textwrap
from collections.abc import Sequence
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402


#: Characters of a 9 pt title per inch of figure width: titles name the run's settings and would
#: run past a narrow figure's edge on one line.
TITLE_CHARS_PER_INCH = 13


def fitted_title(title: str, width_in: float) -> str:
    """The title broken into lines that fit a figure ``width_in`` inches wide."""
    return textwrap.fill(title, width=int(width_in * TITLE_CHARS_PER_INCH))


def _save(fig, ax, path: Path, title: str) -> Path:
    ax.set_title(fitted_title(title, fig.get_figwidth()), fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def comparison_histogram(groups: dict[str, Sequence[float]], path: Path, title: str,
                         xlabel: str = "final normalized performance", bins: int = 20) -> Path:
    """Histograms on shared bins, overlaid, one per named group (e.g. kept vs all attempts; one group
    for a single dataset)."""
    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=110)
    values = [v for group in groups.values() for v in group]
    edges = np.histogram_bin_edges(values, bins=bins) if values else bins
    for name, group in groups.items():
        if len(group):
            ax.hist(group, bins=edges, alpha=0.6, label=f"{name} (n={len(group)})", edgecolor="white")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("episodes")
    if values:
        ax.legend(fontsize=8)
    return _save(fig, ax, path, title)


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
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel("epoch")
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=8)
    return _save(fig, ax, path, title)


def box_plot(groups: dict[str, Sequence[float]], path: Path, title: str,
             references: dict[str, float | None] | None = None,
             ylabel: str = "final normalized performance") -> Path:
    """One box per named group, as the paper compares policies and datasets: quartiles, median,
    whiskers at 1.5 IQR, outliers as points, and a green diamond at the mean (the tables report
    it); a red dash at a group's reference value (the paper's mean) where ``references`` has one."""
    if not groups:
        raise ValueError("a box plot needs at least one group of values")
    empty = [name for name, values in groups.items() if len(values) == 0]
    if empty:
        raise ValueError(f"no values to plot for: {', '.join(empty)}")
    fig, ax = plt.subplots(figsize=(max(4.0, 1.3 * len(groups) + 1.5), 4.2), dpi=110)
    ax.boxplot([list(v) for v in groups.values()], showmeans=True, widths=0.6,
               medianprops={"color": "#3b75af", "linewidth": 2},
               meanprops={"marker": "D", "markerfacecolor": "#2ca02c", "markeredgecolor": "#2ca02c"})
    refs = [(i + 1, (references or {}).get(name)) for i, name in enumerate(groups)]
    refs = [(i, r) for i, r in refs if r is not None]
    if refs:
        ax.plot([i for i, _ in refs], [r for _, r in refs], linestyle="none", marker="_", markersize=22,
                markeredgewidth=2, color="#d9534f", label="paper (mean)")
        ax.legend(fontsize=8)
    crowded = len(groups) > 4  # long labels side by side overlap: slant them
    ax.set_xticks(range(1, len(groups) + 1), [f"{name}\nn={len(values)}" for name, values in groups.items()],
                  fontsize=7 if crowded else 8, rotation=30 if crowded else 0, ha="right" if crowded else "center")
    ax.axhline(0.0, color="grey", linewidth=0.8, linestyle=":")
    ax.set_ylabel(ylabel)
    ax.grid(axis="y", alpha=0.3)
    return _save(fig, ax, path, title)


def learning_curve(curves: dict[str, tuple[Sequence[float], Sequence[float]]], path: Path, title: str,
                   best: tuple[float, float] | None = None, reference: float | None = None,
                   xlabel: str = "environment steps", ylabel: str = "normalized performance") -> Path:
    """Named (x, y) curves over environment steps (linear scale: performance, not a loss), one
    run's or several runs'; a star marks the checkpoint that was kept (``best``), a dashed line
    the paper's final performance (``reference``)."""
    if not curves:
        raise ValueError("no learning curves to plot")
    fig, ax = plt.subplots(figsize=(6.5, 3.8), dpi=110)
    for name, (x, y) in curves.items():
        ax.plot(x, y, label=name, marker="o" if len(x) <= 50 else None, markersize=3)
    if best is not None:
        ax.plot([best[0]], [best[1]], marker="*", markersize=12, color="#d62728", linestyle="none", label="kept")
    if reference is not None:
        ax.axhline(reference, color="#d9534f", linestyle="--", linewidth=1, label=f"paper final ≈{reference:.2f}")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    return _save(fig, ax, path, title)


def performance_bars(bars: Sequence[tuple[str, float, float | None, float | None]], path: Path, title: str,
                     ylabel: str = "final normalized performance") -> Path:
    """One bar per (label, mean, std, reference): the mean with a ±std error bar, and a diamond at
    the reference (the paper's mean) where there is one. NaN means (no episodes) draw no bar."""
    if not bars:
        raise ValueError("a bar chart needs at least one bar")
    fig, ax = plt.subplots(figsize=(max(4.0, 0.9 * len(bars) + 1.5), 4.0), dpi=110)
    x = np.arange(len(bars))
    means = np.array([b[1] if b[1] is not None else np.nan for b in bars], dtype=float)
    stds = np.array([b[2] if b[2] is not None else np.nan for b in bars], dtype=float)
    ax.bar(x, np.nan_to_num(means), yerr=np.where(np.isfinite(stds), stds, 0.0), capsize=3, color="#3b75af",
           alpha=0.8, label="measured (mean ± std)")
    refs = [(i, b[3]) for i, b in enumerate(bars) if b[3] is not None]
    if refs:
        ax.plot([i for i, _ in refs], [r for _, r in refs], linestyle="none", marker="D", color="#d9534f",
                label="paper (mean)")
    ax.set_xticks(x, [b[0] for b in bars], fontsize=7, rotation=30, ha="right")
    ax.axhline(0.0, color="grey", linewidth=0.8, linestyle=":")
    ax.set_ylabel(ylabel)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, ax, path, title)
