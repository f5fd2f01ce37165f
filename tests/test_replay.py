"""`mail-lfd replay`: summary, episode table, video export and re-publishing (over real zenoh)."""

from __future__ import annotations

import threading
import time

import cv2
import numpy as np
import pytest
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud

from orchestrator import replay
from orchestrator.bus.session import free_tcp_endpoint, open_session
from workers.trajlog import StepMsg, TrajectoryWriter

H_STEPS = (4, 2)
IMG_HW = (32, 32)


def write_traj(path, with_images: bool = True, chunk_size: int = 1024 * 1024) -> list[np.ndarray]:
    """Two episodes (4 and 2 steps) with particles, pickers and (optionally) 32x32 images.
    Returns the images written, in order."""
    rng = np.random.default_rng(7)
    images = []
    with TrajectoryWriter(path, task="cloth_fold", source="eval", step_seconds=0.1, chunk_size=chunk_size) as w:
        for index, H in enumerate(H_STEPS):
            w.begin_episode(index, num_pickers=1, variant={"v": index}, seed=index, morphology="1p")
            for t in range(H + 1):
                img = None
                if with_images:
                    # big flat blocks of colour survive mp4 compression recognisably
                    img = np.zeros((*IMG_HW, 3), np.uint8)
                    img[..., 0] = 40 * t
                    img[..., 1] = 200 * index
                    img[:, 16:, 2] = 250
                    images.append(img)
                w.observe(
                    particles=rng.normal(size=(8, 3)).astype(np.float32),
                    image=img,
                    pickers=rng.normal(size=(1, 3)),
                )
                if t < H:
                    w.step(
                        [0.1 * t, -0.5, 0.25],
                        reward=float(t),
                        performance=0.5 * t,
                        normalized_performance=0.1 * t,
                    )
            w.end_episode(performance=0.75, normalized_performance=0.5)
    return images


def n_messages(with_images: bool = True) -> int:
    states = sum(h + 1 for h in H_STEPS)
    return 2 * len(H_STEPS) + sum(H_STEPS) + states * (3 if with_images else 2)


def test_summarize_and_format(tmp_path):
    path = tmp_path / "eval-run.mcap"
    write_traj(path)
    s = replay.summarize(path)
    states = sum(h + 1 for h in H_STEPS)
    assert s["topics"]["/camera/rgb"] == {"schema": "foxglove.RawImage", "messages": states}
    assert s["topics"]["/step"]["messages"] == sum(H_STEPS)
    assert s["messages"] == n_messages()
    assert s["episodes"] == 2
    assert replay.topic_counts(path) == {t: v["messages"] for t, v in s["topics"].items()}
    text = replay.format_summary(s)
    assert "/camera/rgb" in text and "foxglove.RawImage" in text
    assert "episodes:  2 (2 complete)" in text
    assert "WARNING" not in text
    # the duration: 4 + 2 steps and one gap, 0.1 s each
    assert s["duration_s"] == pytest.approx(0.7)


def test_format_summary_warns_about_truncation(tmp_path):
    path = tmp_path / "whole.mcap"
    write_traj(path)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) - 100])
    text = replay.format_summary(replay.summarize(cut))
    assert "WARNING" in text and str(cut) in text and "truncated" in text


def test_episode_table(tmp_path):
    path = tmp_path / "t.mcap"
    write_traj(path)
    text = replay.episode_table(path, 0)
    lines = text.splitlines()
    header = next(i for i, line in enumerate(lines) if line.split()[:2] == ["t", "action"])
    rows = lines[header + 1 : header + 1 + H_STEPS[0]]
    assert [r.split()[0] for r in rows] == ["0", "1", "2", "3"]
    assert "[+0.300, -0.500, +0.250]" in rows[3]
    assert rows[3].split()[-3:] == ["3.0000", "1.5000", "0.3000"]
    assert "final performance 0.7500, normalized 0.5000" in text
    assert "source=eval" in text
    with pytest.raises(KeyError):
        replay.episode_table(path, 5)


def read_video(path):
    cap = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        frames.append(frame)
    cap.release()
    return frames


def test_export_video_whole_file_and_one_episode(tmp_path):
    path = tmp_path / "t.mcap"
    images = write_traj(path)
    out = tmp_path / "all.mp4"
    n = replay.export_video(path, out, fps=10, scale=8)
    assert n == len(images) == sum(h + 1 for h in H_STEPS)
    frames = read_video(out)
    assert len(frames) == n
    assert frames[0].shape == (IMG_HW[0] * 8, IMG_HW[1] * 8, 3)
    # colours survive (BGR on the way back): last frame of episode 1 at t=2 has R=80, G=200
    last = frames[-1].astype(int)
    assert abs(last[64, 32, 2] - 80) < 20 and abs(last[64, 32, 1] - 200) < 20
    assert last[64, 200, 0] > 200 and last[64, 32, 0] < 40  # right half blue, left half not

    out1 = tmp_path / "ep1.mp4"
    assert replay.export_video(path, out1, episode=1, scale=2) == H_STEPS[1] + 1
    frames1 = read_video(out1)
    assert len(frames1) == H_STEPS[1] + 1 and frames1[0].shape == (64, 64, 3)


def test_export_video_without_images_is_a_clear_error(tmp_path):
    path = tmp_path / "noimg.mcap"
    write_traj(path, with_images=False)
    with pytest.raises(ValueError, match=r"noimg\.mcap has no /camera/rgb"):
        replay.export_video(path, tmp_path / "x.mp4")
    assert not (tmp_path / "x.mp4").exists()


def test_publish_keys_encodings_and_timing(tmp_path):
    path = tmp_path / "my run#1.mcap"
    write_traj(path, with_images=False)
    sent = []
    sleeps = []
    fake_now = [0.0]

    def sleep(s):
        sleeps.append(s)
        fake_now[0] += s

    n = replay.publish(
        path, lambda k, b, e: sent.append((k, b, e)), speed=2.0, sleep=sleep, clock=lambda: fake_now[0]
    )
    assert n == len(sent) == n_messages(with_images=False)
    keys = {k for k, _, _ in sent}
    assert keys == {
        "mail/replay/my_run_1/episode",
        "mail/replay/my_run_1/step",
        "mail/replay/my_run_1/particles",
        "mail/replay/my_run_1/pickers",
    }
    enc = {k.rsplit("/", 1)[1]: e for k, _, e in sent}
    assert enc["particles"] == "application/protobuf;foxglove.PointCloud"
    assert enc["step"] == "application/protobuf;mail.Step"
    # recorded 0.7 s at speed 2 -> 0.35 s of waiting in all
    assert sum(sleeps) == pytest.approx(0.35)
    step = StepMsg.FromString(next(b for k, b, _ in sent if k.endswith("/step")))
    assert step.t == 0 and list(step.action) == pytest.approx([0.0, -0.5, 0.25])


def test_publish_over_real_zenoh(tmp_path):
    path = tmp_path / "bus-replay.mcap"
    write_traj(path, with_images=False)
    expected = n_messages(with_images=False)
    endpoint = free_tcp_endpoint()
    received: list[tuple[str, bytes, str]] = []
    lock = threading.Lock()
    done = threading.Event()

    def on_sample(sample):
        with lock:
            received.append((str(sample.key_expr), sample.payload.to_bytes(), str(sample.encoding)))
            if sum(1 for k, _, _ in received if "/bus-replay/" in k) >= expected:
                done.set()

    with open_session("peer", listen=[endpoint]) as sub_session:
        sub = sub_session.declare_subscriber("mail/replay/**", on_sample)
        try:
            with open_session("peer", connect=[endpoint]) as pub_session:
                # wait until the subscription is known on the publishing side: probe until one arrives
                deadline = time.monotonic() + 5
                while not received:
                    assert time.monotonic() < deadline, "zenoh peers never connected"
                    pub_session.put("mail/replay/probe/ping", b"")
                    time.sleep(0.02)
                n = replay.publish(
                    path,
                    put=lambda k, b, e: pub_session.put(k, b, encoding=e),
                    speed=1000.0,
                )
                assert n == expected
                assert done.wait(5), "not all replayed messages arrived"
        finally:
            sub.undeclare()
    with lock:
        got = [r for r in received if "/bus-replay/" in r[0]]
    assert len(got) == expected
    key, payload, encoding = next(r for r in got if r[0].endswith("/particles"))
    assert key == "mail/replay/bus-replay/particles"
    assert encoding == "application/protobuf;foxglove.PointCloud"
    cloud = PointCloud.FromString(payload)
    assert cloud.point_stride == 12
    assert np.frombuffer(cloud.data, np.float32).reshape(-1, 3).shape == (8, 3)
