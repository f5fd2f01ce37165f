"""The statistics every episode-producing stage reports (DESIGN.md: `normalized_performance`
as mean, std, median, 25th and 75th percentile, n), as the paper's tables give them."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np


def performance_summary(values: Iterable[float]) -> dict[str, float | int]:
    """Summary of final normalized performances; NaNs (broken episodes) are an error, not noise."""
    v = np.asarray(list(values), dtype=np.float64)
    if v.size == 0:
        return {"mean": float("nan"), "std": float("nan"), "median": float("nan"),
                "p25": float("nan"), "p75": float("nan"), "n": 0}
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{int(np.sum(~np.isfinite(v)))} of {v.size} performance values are not finite")
    p25, median, p75 = np.percentile(v, [25, 50, 75])
    return {"mean": float(v.mean()), "std": float(v.std()), "median": float(median),
            "p25": float(p25), "p75": float(p75), "n": int(v.size)}


def summary_text(summary: object) -> str:
    """``mean ± std (n=…)`` of a summary for tables; an empty one (n = 0: nothing kept, say)
    reads as such instead of failing on its missing numbers."""
    if not isinstance(summary, dict) or "n" not in summary:
        return ""
    if not summary["n"] or summary.get("mean") is None:
        return f"— (n={summary['n']})"
    return f"{summary['mean']:.3f} ± {summary['std']:.3f} (n={summary['n']})"
