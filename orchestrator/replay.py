"""`mail-lfd replay FILE.mcap`: look into a trajectory file, export its camera as a video, or
re-publish it on the bus at its recorded timing.

The CLI wiring lives elsewhere; these functions do the work and return strings or counts.
"""

from __future__ import annotations

import os
import re
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from workers.trajlog import (
    IMAGE_TOPIC,
    TrajectoryReader,
    decode_image,
    MessageDecoders,
    iter_raw_messages,
)

__all__ = [
    "summarize",
    "format_summary",
    "topic_counts",
    "format_topics",
    "episode_table",
    "export_video",
    "publish",
    "replay_key",
]


# --------------------------------------------------------------------------------------------
# summary
# --------------------------------------------------------------------------------------------


def summarize(path: str | os.PathLike) -> dict:
    """What is in the file: topics (schema, count), episodes, duration, metadata, truncation."""
    with TrajectoryReader(path) as reader:
        return reader.summary()


def _fmt_bytes(n: int) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n} B"


def format_topics(summary: dict) -> str:
    topics = summary["topics"]
    if not topics:
        return "(no messages)"
    w_topic = max(len("topic"), *(len(t) for t in topics))
    w_schema = max(len("schema"), *(len(v["schema"]) for v in topics.values()))
    lines = [f"{'topic':<{w_topic}}  {'schema':<{w_schema}}  {'messages':>8}"]
    for topic, v in topics.items():
        lines.append(f"{topic:<{w_topic}}  {v['schema']:<{w_schema}}  {v['messages']:>8}")
    return "\n".join(lines)


def format_summary(summary: dict) -> str:
    meta = summary.get("metadata", {})
    lines = [
        f"file:      {summary['path']} ({_fmt_bytes(summary['size_bytes'])})",
        f"task:      {meta.get('task', '?')}    source: {meta.get('source', '?')}",
        f"episodes:  {summary['episodes']} ({summary['complete_episodes']} complete), "
        f"{summary['steps']} steps",
        f"duration:  {summary['duration_s']:.3f} s, {summary['messages']} messages",
    ]
    extra = {k: v for k, v in meta.items() if k not in ("task", "source", "format_version")}
    if extra:
        lines.append("metadata:  " + ", ".join(f"{k}={v}" for k, v in sorted(extra.items())))
    lines.append("")
    lines.append(format_topics(summary))
    if summary.get("truncated") or summary.get("warnings"):
        lines.append("")
        for w in summary.get("warnings") or [f"{summary['path']}: file is truncated"]:
            lines.append(f"WARNING: {w}")
    return "\n".join(lines)


def topic_counts(path: str | os.PathLike) -> dict[str, int]:
    """Message count per topic (what `replay --topics` lists)."""
    return {t: v["messages"] for t, v in summarize(path)["topics"].items()}


# --------------------------------------------------------------------------------------------
# one episode as a table
# --------------------------------------------------------------------------------------------


def _fmt_action(a: np.ndarray, max_dims: int = 8) -> str:
    vals = [f"{v:+.3f}" for v in a[:max_dims]]
    if a.shape[0] > max_dims:
        vals.append(f"... ({a.shape[0]} dims)")
    return "[" + ", ".join(vals) + "]"


def episode_table(path: str | os.PathLike, index: int) -> str:
    """One episode's steps: t, action, reward, performance, normalized performance."""
    with TrajectoryReader(path, topics=set()) as reader:
        ep = reader.episode(index)
        warnings = list(reader.warnings)
    rows = [
        (str(t), _fmt_action(ep.actions[t]), f"{ep.rewards[t]:.4f}", f"{ep.performance[t]:.4f}",
         f"{ep.normalized_performance[t]:.4f}")
        for t in range(ep.num_steps)
    ]
    header = ("t", "action", "reward", "performance", "norm. perf.")
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(header)]

    def line(cells):
        return "  ".join(
            c.ljust(w) if i == 1 else c.rjust(w) for i, (c, w) in enumerate(zip(cells, widths))
        )

    final = (
        f"final performance {ep.final_performance:.4f}, normalized {ep.final_normalized_performance:.4f}"
        if ep.complete
        else "INCOMPLETE: the file ends before this episode's END"
    )
    out = [
        f"episode {ep.index}  task={ep.task} source={ep.source} morphology={ep.morphology or '-'} "
        f"pickers={ep.num_pickers} seed={ep.seed}",
        f"variant: {ep.variant}",
        line(header),
        *(line(r) for r in rows),
        final,
    ]
    out += [f"WARNING: {w}" for w in warnings]
    return "\n".join(out)


# --------------------------------------------------------------------------------------------
# video
# --------------------------------------------------------------------------------------------


def export_video(
    path: str | os.PathLike,
    out_mp4: str | os.PathLike,
    episode: int | None = None,
    fps: int = 10,
    scale: int = 8,
) -> int:
    """Writes the ``/camera/rgb`` frames (one episode, or the whole file) to an mp4, upscaled
    ``scale`` times with nearest-neighbour. Returns the number of frames written."""
    import cv2

    path = Path(path)
    for name, value in (("fps", fps), ("scale", scale)):
        if value < 1:
            raise ValueError(f"{name} must be at least 1, got {value}")
    summary = summarize(path)
    if IMAGE_TOPIC not in summary["topics"]:
        raise ValueError(
            f"{path} has no {IMAGE_TOPIC} topic (topics: {', '.join(summary['topics']) or 'none'})"
        )

    if episode is None:
        decoders = MessageDecoders()
        frames = (
            decode_image(decoders.decode(s, c, m))
            for s, c, m in iter_raw_messages(path)
            if c.topic == IMAGE_TOPIC
        )
    else:
        with TrajectoryReader(path, topics={IMAGE_TOPIC}) as reader:
            ep = reader.episode(episode)
        if ep.images is None:
            raise ValueError(f"{path}: episode {episode} has no {IMAGE_TOPIC} frames")
        frames = iter(ep.images)

    out_mp4 = Path(out_mp4)
    out_mp4.parent.mkdir(parents=True, exist_ok=True)
    writer = None
    size = None
    count = 0
    try:
        for frame in frames:
            big = np.repeat(np.repeat(frame, scale, axis=0), scale, axis=1)
            if writer is None:
                size = (big.shape[1], big.shape[0])
                writer = cv2.VideoWriter(str(out_mp4), cv2.VideoWriter_fourcc(*"mp4v"), fps, size)
                if not writer.isOpened():
                    raise ValueError(f"cannot write the video {out_mp4}: OpenCV's mp4v writer wants a writable "
                                     f"path whose name ends in .mp4")
            elif (big.shape[1], big.shape[0]) != size:
                big = cv2.resize(big, size, interpolation=cv2.INTER_NEAREST)
            writer.write(np.ascontiguousarray(big[..., ::-1]))  # RGB -> BGR
            count += 1
    finally:
        if writer is not None:
            writer.release()
    if count == 0:
        raise ValueError(f"{path}: no {IMAGE_TOPIC} frames to export")
    return count


# --------------------------------------------------------------------------------------------
# re-publishing on the bus
# --------------------------------------------------------------------------------------------

_UNSAFE = re.compile(r"[^A-Za-z0-9_.\-]+")


def _sanitize(chunk: str) -> str:
    s = _UNSAFE.sub("_", chunk).strip("_") or "_"
    return s


def replay_key(prefix: str, path: str | os.PathLike, topic: str) -> str:
    """``<prefix>/replay/<file stem>/<topic>``, every chunk made safe for a zenoh key."""
    stem = _sanitize(Path(path).stem)
    topic_chunks = [_sanitize(c) for c in topic.strip("/").split("/") if c] or ["_"]
    return "/".join([prefix.strip("/"), "replay", stem, *topic_chunks])


def publish(
    path: str | os.PathLike,
    put: Callable[[str, bytes, str], None],
    *,
    prefix: str = "mail",
    speed: float = 1.0,
    sleep: Callable[[float], None] = time.sleep,
    clock: Callable[[], float] = time.monotonic,
) -> int:
    """Re-publishes every message at its recorded timing (``speed`` times faster) by calling
    ``put(key, payload, "application/protobuf;<schema name>")``. A truncated file is played as
    far as it goes. Returns the number of messages published."""
    if not speed > 0:
        raise ValueError(f"speed must be positive, got {speed!r}")
    keys: dict[int, tuple[str, str]] = {}
    first_log = None
    started = clock()
    count = 0
    for schema, channel, message in iter_raw_messages(path):
        if channel.id not in keys:
            schema_name = schema.name if schema is not None else ""
            keys[channel.id] = (
                replay_key(prefix, path, channel.topic),
                f"application/protobuf;{schema_name}" if schema_name else "application/protobuf",
            )
        if first_log is None:
            first_log = message.log_time
        due = (message.log_time - first_log) / 1e9 / speed
        wait = due - (clock() - started)
        if wait > 0:
            sleep(wait)
        key, encoding = keys[channel.id]
        put(key, bytes(message.data), encoding)
        count += 1
    return count

