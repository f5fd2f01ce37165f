"""The peak resident memory of one job, inside a worker process that may have run others.

``getrusage``'s peak covers the process's whole life, so a worker that ran a simulator job first
would report that job's peak. Linux lets a process reset its own high-water mark
(``/proc/self/clear_refs``); where it cannot, the lifetime peak is what is reported.
"""

from __future__ import annotations

import resource
from pathlib import Path

_CLEAR_REFS = Path("/proc/self/clear_refs")
_STATUS = Path("/proc/self/status")
_RESET_PEAK = "5"


def reset_peak() -> bool:
    """Start measuring the peak from now; False when only the lifetime peak is available."""
    try:
        _CLEAR_REFS.write_text(_RESET_PEAK)
        return True
    except OSError:
        return False


def _status_mb(field: str) -> float | None:
    try:
        for line in _STATUS.read_text().splitlines():
            if line.startswith(field + ":"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return None


def peak_rss_mb() -> float:
    """The peak resident set size since the last ``reset_peak`` (or since the start), MiB."""
    peak = _status_mb("VmHWM")
    return peak if peak is not None else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def rss_mb() -> float | None:
    """The resident set size now, MiB (what the process held before a job: libraries, the
    worker runtime), or None where /proc is missing."""
    return _status_mb("VmRSS")
