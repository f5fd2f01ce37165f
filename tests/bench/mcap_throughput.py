"""MCAP trajectory write/read throughput, small (256 particles) and large (6,400 particles) cloths.

    python tests/bench/mcap_throughput.py [--quick]

Each step logs the cloth particles, a 32x32 RGB image, two picker positions and the /step
message, through `workers.trajlog` (protobuf + zstd chunks). Writing includes finishing the
file (summary, fsync, atomic rename); reading decodes every topic back to numpy through
`TrajectoryReader.episodes()`. MB are 10^6 bytes of the MCAP file.

The last line is exactly `mcap_write: X MB/s` for the 6,400-particle case.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from workers.trajlog import TrajectoryReader, TrajectoryWriter  # noqa: E402

IMG = 32


def cloth_trajectory(n_particles: int, horizon: int, seed: int):
    """A square cloth grid waving and drifting, like a simulated cloth under pickers."""
    rng = np.random.default_rng(seed)
    side = int(round(np.sqrt(n_particles)))
    u, v = np.meshgrid(np.linspace(-0.2, 0.2, side), np.linspace(-0.2, 0.2, side))
    base = np.stack([u.ravel(), np.zeros(side * side), v.ravel()], axis=1)[:n_particles]
    particles = np.empty((horizon + 1, n_particles, 3), np.float32)
    images = np.empty((horizon + 1, IMG, IMG, 3), np.uint8)
    yy, xx = np.mgrid[0:IMG, 0:IMG]
    for t in range(horizon + 1):
        phase = 0.3 * t
        p = base.copy()
        p[:, 1] = 0.02 * np.sin(8 * base[:, 0] + phase) * np.cos(6 * base[:, 2] - phase) + 0.001 * t
        p += rng.normal(scale=1e-4, size=p.shape)
        particles[t] = p
        shade = (127 + 100 * np.sin(0.3 * xx + 0.2 * yy + phase)).astype(np.uint8)
        images[t] = np.stack([shade, 255 - shade, np.full_like(shade, 90)], axis=-1)
        images[t] = np.clip(images[t] + rng.integers(0, 8, size=images[t].shape), 0, 255)
    pickers = rng.uniform(-0.2, 0.2, size=(horizon + 1, 2, 3))
    actions = rng.uniform(-1, 1, size=(horizon, 8)).astype(np.float32)
    return particles, images, pickers, actions


def bench_case(n_particles: int, episodes: int, horizon: int, workdir: Path) -> dict:
    data = [cloth_trajectory(n_particles, horizon, seed) for seed in range(episodes)]
    path = workdir / f"cloth_{n_particles}.mcap"
    messages = episodes * (2 + horizon + 3 * (horizon + 1))

    t0 = time.perf_counter()
    with TrajectoryWriter(path, task="cloth_fold", source="bench", step_seconds=0.1) as w:
        for index, (particles, images, pickers, actions) in enumerate(data):
            w.begin_episode(index, num_pickers=2, variant={"particles": n_particles}, seed=index)
            for t in range(horizon + 1):
                w.observe(particles=particles[t], image=images[t], pickers=pickers[t])
                if t < horizon:
                    w.step(actions[t], reward=0.0, performance=0.1 * t, normalized_performance=0.01 * t)
            w.end_episode(performance=1.0, normalized_performance=0.5)
    write_s = time.perf_counter() - t0
    size = path.stat().st_size

    t0 = time.perf_counter()
    n_read = 0
    with TrajectoryReader(path) as reader:
        for ep in reader.episodes():
            n_read += 1
            assert ep.particles.shape == (horizon + 1, n_particles, 3)
            assert ep.images.shape == (horizon + 1, IMG, IMG, 3)
        assert not reader.truncated
    read_s = time.perf_counter() - t0
    assert n_read == episodes
    np.testing.assert_array_equal(ep.particles, data[-1][0])  # the data survived

    raw = episodes * (horizon + 1) * (n_particles * 12 + IMG * IMG * 3)
    return {
        "particles": n_particles,
        "steps": episodes * horizon,
        "messages": messages,
        "file_mb": size / 1e6,
        "ratio": raw / size,
        "write_s": write_s,
        "write_mbs": size / 1e6 / write_s,
        "write_msgs": messages / write_s,
        "read_s": read_s,
        "read_mbs": size / 1e6 / read_s,
        "read_msgs": messages / read_s,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a few seconds instead of a full run")
    args = ap.parse_args(argv)
    episodes, horizon = (2, 25) if args.quick else (10, 100)

    with tempfile.TemporaryDirectory() as tmp:
        results = [bench_case(n, episodes, horizon, Path(tmp)) for n in (256, 6400)]

    print(f"MCAP trajectories: {episodes} episodes x {horizon} steps, 32x32 rgb image each step, zstd")
    header = (
        f"{'particles':>9} {'steps':>6} {'msgs':>6} {'file MB':>8} {'ratio':>6} "
        f"{'write s':>8} {'write MB/s':>10} {'write msg/s':>11} "
        f"{'read s':>7} {'read MB/s':>9} {'read msg/s':>10}"
    )
    print(header)
    print("-" * len(header))
    for r in results:
        print(
            f"{r['particles']:>9} {r['steps']:>6} {r['messages']:>6} {r['file_mb']:>8.2f} {r['ratio']:>6.2f} "
            f"{r['write_s']:>8.3f} {r['write_mbs']:>10.1f} {r['write_msgs']:>11.0f} "
            f"{r['read_s']:>7.3f} {r['read_mbs']:>9.1f} {r['read_msgs']:>10.0f}"
        )
    print(f"mcap_write: {results[-1]['write_mbs']:.1f} MB/s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
