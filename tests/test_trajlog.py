"""The MCAP trajectory writer and reader, on real files."""

from __future__ import annotations

import inspect
import json

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from workers import trajlog
from workers.trajlog import (
    Episode,
    EpisodeMsg,
    StepMsg,
    TrajectoryReader,
    TrajectoryWriter,
    read_episode_arrays,
)

N_PARTICLES = 16
IMG = (4, 5)
A_DIM = 4


def make_episode_data(rng, index: int, horizon: int, with_objects: bool = True) -> dict:
    return {
        "index": index,
        "variant": {"cloth_size": [0.2, 0.3], "stiffness": float(rng.random()), "id": index},
        "seed": 100 + index,
        "particles": rng.normal(size=(horizon + 1, N_PARTICLES, 3)).astype(np.float32),
        "images": rng.integers(0, 256, size=(horizon + 1, *IMG, 3), dtype=np.uint8),
        "pickers": rng.normal(size=(horizon + 1, 2, 3)),
        "objects": rng.normal(size=(horizon + 1, 1, 3)) if with_objects else None,
        "actions": rng.uniform(-1, 1, size=(horizon, A_DIM)).astype(np.float32),
        "rewards": rng.normal(size=horizon),
        "performance": rng.normal(size=horizon),
        "normalized_performance": rng.uniform(size=horizon),
        "final": (float(rng.normal()), float(rng.uniform())),
        "infos": [{"t": t, "note": f"step{t}"} for t in range(horizon)],
    }


def write_file(path, episodes: list[dict], chunk_size: int = 1024 * 1024, **kw) -> None:
    with TrajectoryWriter(
        path, task="cloth_fold", source="teacher", metadata={"run": "r1"}, chunk_size=chunk_size, **kw
    ) as w:
        for ep in episodes:
            write_episode(w, ep)


def write_episode(w: TrajectoryWriter, ep: dict) -> None:
    H = len(ep["actions"])
    w.begin_episode(ep["index"], num_pickers=2, variant=ep["variant"], seed=ep["seed"], morphology="2p")
    for t in range(H + 1):
        w.observe(
            particles=ep["particles"][t],
            image=ep["images"][t],
            pickers=ep["pickers"][t],
            objects=None if ep["objects"] is None else ep["objects"][t],
        )
        if t < H:
            w.step(
                ep["actions"][t],
                reward=ep["rewards"][t],
                performance=ep["performance"][t],
                normalized_performance=ep["normalized_performance"][t],
                info=ep["infos"][t],
            )
    w.end_episode(performance=ep["final"][0], normalized_performance=ep["final"][1])


def assert_same(got: Episode, exp: dict, topics=trajlog.OBSERVATION_TOPICS) -> None:
    assert got.index == exp["index"]
    assert got.task == "cloth_fold" and got.source == "teacher"
    assert got.num_pickers == 2 and got.morphology == "2p"
    assert got.seed == exp["seed"]
    assert got.variant == exp["variant"]
    assert got.actions.dtype == np.float32
    np.testing.assert_array_equal(got.actions, exp["actions"])
    np.testing.assert_array_equal(got.rewards, exp["rewards"])
    np.testing.assert_array_equal(got.performance, exp["performance"])
    np.testing.assert_array_equal(got.normalized_performance, exp["normalized_performance"])
    assert got.infos == exp["infos"]
    assert got.complete
    assert got.final_performance == exp["final"][0]
    assert got.final_normalized_performance == exp["final"][1]
    if "/particles" in topics:
        assert got.particles.dtype == np.float32
        np.testing.assert_array_equal(got.particles, exp["particles"])
    else:
        assert got.particles is None
    if "/camera/rgb" in topics:
        assert got.images.dtype == np.uint8
        np.testing.assert_array_equal(got.images, exp["images"])
    else:
        assert got.images is None
    if "/pickers" in topics:
        np.testing.assert_array_equal(got.pickers, exp["pickers"])
    else:
        assert got.pickers is None
    if "/objects" in topics and exp["objects"] is not None:
        np.testing.assert_array_equal(got.objects, exp["objects"])
    else:
        assert got.objects is None


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


@pytest.fixture
def three_episodes(rng):
    return [make_episode_data(rng, i, h, with_objects=(i != 1)) for i, h in zip(range(3), (5, 3, 6))]


def test_mail_messages_are_dynamic_protobuf_classes():
    assert EpisodeMsg.DESCRIPTOR.full_name == "mail.Episode"
    assert StepMsg.DESCRIPTOR.full_name == "mail.Step"
    assert EpisodeMsg.DESCRIPTOR.file.package == "mail"
    msg = StepMsg(episode=3, t=2, action=[0.5, -1.0], reward=1.5, info_json="{}")
    back = StepMsg.FromString(msg.SerializeToString())
    assert list(back.action) == [0.5, -1.0] and back.reward == 1.5 and back.t == 2


def test_round_trip_all_topics(tmp_path, three_episodes):
    path = tmp_path / "traj.mcap"
    write_file(path, three_episodes)
    with TrajectoryReader(path) as reader:
        got = list(reader.episodes())
        assert not reader.truncated and reader.warnings == []
        assert reader.metadata["task"] == "cloth_fold"
        assert reader.metadata["run"] == "r1"
    assert [e.index for e in got] == [0, 1, 2]
    for g, e in zip(got, three_episodes):
        assert_same(g, e)
        assert g.particles.shape == (len(e["actions"]) + 1, N_PARTICLES, 3)
        assert g.pickers_orientation is None  # identity orientations are not returned


def test_mcap_protobuf_decoder_reads_mail_and_foxglove_messages(tmp_path, three_episodes):
    path = tmp_path / "traj.mcap"
    write_file(path, three_episodes[:1])
    seen = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            seen.setdefault(channel.topic, (schema.name, decoded))
    assert {t: s for t, (s, _) in seen.items()} == {
        "/episode": "mail.Episode",
        "/step": "mail.Step",
        "/particles": "foxglove.PointCloud",
        "/camera/rgb": "foxglove.RawImage",
        "/pickers": "foxglove.PosesInFrame",
        "/objects": "foxglove.PosesInFrame",
    }
    begin = seen["/episode"][1]
    assert begin.phase == EpisodeMsg.Phase.Value("BEGIN")
    assert json.loads(begin.variant_json) == three_episodes[0]["variant"]
    cloud = seen["/particles"][1]
    assert cloud.point_stride == 12 and cloud.frame_id == "world"
    assert [(f.name, f.offset) for f in cloud.fields] == [("x", 0), ("y", 4), ("z", 8)]
    img = seen["/camera/rgb"][1]
    assert img.encoding == "rgb8" and img.step == IMG[1] * 3 and img.height == IMG[0]
    step = seen["/step"][1]
    np.testing.assert_array_equal(np.array(step.action, np.float32), three_episodes[0]["actions"][0])


def test_log_times_are_monotonic_across_episodes(tmp_path, three_episodes):
    path = tmp_path / "traj.mcap"
    write_file(path, three_episodes, step_seconds=0.5)
    times = [m.log_time for _, _, m in trajlog.iter_raw_messages(path)]
    assert times == sorted(times)
    got = read_episode_arrays(path, topics=set())
    for prev, nxt in zip(got, got[1:]):
        assert nxt.time_range_ns[0] > prev.time_range_ns[1]
    # each episode spans H steps of 0.5 s
    for g in got:
        assert g.time_range_ns[1] - g.time_range_ns[0] == g.num_steps * 500_000_000


def test_topic_filtering(tmp_path, three_episodes):
    path = tmp_path / "traj.mcap"
    write_file(path, three_episodes)
    only = {"/particles"}
    with TrajectoryReader(path, topics=only) as reader:
        got = list(reader.episodes())
    for g, e in zip(got, three_episodes):
        assert_same(g, e, topics=only)
    with pytest.raises(ValueError, match="unknown topics"):
        TrajectoryReader(path, topics={"/nope"})


def test_random_access_episode(tmp_path, rng):
    eps = [make_episode_data(rng, i, 4) for i in (10, 11, 12, 13)]
    path = tmp_path / "traj.mcap"
    write_file(path, eps, chunk_size=4096)  # many chunks: the index has to be used
    with TrajectoryReader(path) as reader:
        assert reader._summary is not None and len(reader._summary.chunk_indexes) > 4
        assert_same(reader.episode(12), eps[2])
        assert_same(reader.episode(10), eps[0])
        with TrajectoryReader(path, topics={"/camera/rgb"}) as r2:
            e13 = r2.episode(13)
            assert e13.particles is None
            np.testing.assert_array_equal(e13.images, eps[3]["images"])
        with pytest.raises(KeyError, match="no episode 7"):
            reader.episode(7)


def test_random_access_reads_only_that_episodes_chunks(tmp_path, rng, monkeypatch):
    eps = [make_episode_data(rng, i, 4) for i in range(6)]
    path = tmp_path / "traj.mcap"
    write_file(path, eps, chunk_size=2048)
    reads = []
    orig = trajlog.SeekingReader.iter_messages

    def counting(self, *a, **kw):
        for item in orig(self, *a, **kw):
            reads.append(item[1].topic)
            yield item

    monkeypatch.setattr(trajlog.SeekingReader, "iter_messages", counting)
    monkeypatch.setattr(trajlog, "iter_raw_messages", lambda *a, **k: pytest.fail("streamed"))
    with TrajectoryReader(path) as reader:
        assert_same(reader.episode(4), eps[4])
    # only episode 4's messages: BEGIN/END + 4 steps + 5 states x 4 observation topics
    assert len(reads) == 2 + 4 + 5 * 4


def test_episodes_streams_one_at_a_time(tmp_path, rng, monkeypatch):
    eps = [make_episode_data(rng, i, 3) for i in range(8)]
    path = tmp_path / "traj.mcap"
    write_file(path, eps)
    yielded = []
    orig = trajlog.iter_raw_messages

    def counting(*a, **kw):
        for item in orig(*a, **kw):
            yielded.append(1)
            yield item

    monkeypatch.setattr(trajlog, "iter_raw_messages", counting)
    with TrajectoryReader(path) as reader:
        it = reader.episodes()
        assert inspect.isgenerator(it)
        first = next(it)
        assert first.index == 0
        per_episode = 2 + 3 + 4 * 4
        # the first episode comes out after its own messages (and at most one more)
        assert len(yielded) <= per_episode + 1
        rest = list(it)
    assert [e.index for e in rest] == list(range(1, 8))
    assert len(yielded) == 8 * per_episode


def test_truncated_file_reads_complete_episodes_before_the_cut(tmp_path, rng):
    eps = [make_episode_data(rng, i, 4) for i in range(6)]
    path = tmp_path / "whole.mcap"
    write_file(path, eps, chunk_size=2048)
    data = path.read_bytes()
    # where each episode's END lands in the file: decide by prefix reading
    seen_counts = []
    for frac in (0.0, 0.001, 0.2, 0.45, 0.7, 0.93, 0.999):
        cut = int(len(data) * frac)
        p = tmp_path / f"cut_{cut}.mcap"
        p.write_bytes(data[:cut])
        with TrajectoryReader(p) as reader:
            got = list(reader.episodes())
            summary = reader.summary()
            assert reader.truncated
            assert any(str(p) in w and "truncated" in w for w in reader.warnings)
        complete = [g for g in got if g.complete]
        assert [g.index for g in complete] == list(range(len(complete)))
        for g in complete:
            assert_same(g, eps[g.index])
        for g in got:
            if not g.complete:  # a cut episode: a consistent prefix of the original
                assert g is got[-1]
                H = g.num_steps
                np.testing.assert_array_equal(g.actions, eps[g.index]["actions"][:H])
                assert g.final_performance is None
        assert summary["truncated"] and summary["complete_episodes"] == len(complete)
        seen_counts.append(len(complete))
        assert read_episode_arrays(p) == [] or all(e.complete for e in read_episode_arrays(p))
    assert seen_counts[0] == 0 and seen_counts[-1] == 6
    assert 0 < seen_counts[3] < 6  # a cut in the middle loses some, keeps some
    assert seen_counts == sorted(seen_counts)


def test_truncated_file_random_access_falls_back_to_streaming(tmp_path, rng):
    eps = [make_episode_data(rng, i, 4) for i in range(4)]
    path = tmp_path / "whole.mcap"
    write_file(path, eps, chunk_size=2048)
    data = path.read_bytes()
    p = tmp_path / "cut.mcap"
    p.write_bytes(data[: int(len(data) * 0.8)])
    with TrajectoryReader(p) as reader:
        assert reader.truncated
        assert_same(reader.episode(1), eps[1])
        with pytest.raises(KeyError):
            reader.episode(3 + 100)


def test_atomic_publish_on_exception(tmp_path, rng):
    path = tmp_path / "out" / "traj.mcap"
    ep = make_episode_data(rng, 0, 3)
    with pytest.raises(RuntimeError, match="boom"):
        with TrajectoryWriter(path, task="t", source="random") as w:
            write_episode(w, ep)
            assert not path.exists()  # nothing published while writing
            w.begin_episode(1, num_pickers=1, variant={})
            raise RuntimeError("boom")
    assert not path.exists()
    partial = path.with_name("traj.mcap.partial")
    assert partial.exists()
    # the partial is a finished file holding what was logged
    with TrajectoryReader(partial) as reader:
        got = list(reader.episodes())
        assert not reader.truncated
    assert [(g.index, g.complete) for g in got] == [(0, True), (1, False)]


def test_clean_close_publishes_and_removes_partial(tmp_path, rng):
    path = tmp_path / "traj.mcap"
    with TrajectoryWriter(path, task="t", source="random") as w:
        write_episode(w, make_episode_data(rng, 0, 2))
    assert path.exists() and not path.with_name("traj.mcap.partial").exists()


def test_unended_episode_is_not_published(tmp_path):
    path = tmp_path / "traj.mcap"
    with pytest.raises(RuntimeError, match="never ended"):
        with TrajectoryWriter(path, task="t", source="random") as w:
            w.begin_episode(0, num_pickers=1, variant={})
            w.observe(particles=np.zeros((3, 3)))
    assert not path.exists()


def test_writer_rejects_misuse(tmp_path):
    with TrajectoryWriter(tmp_path / "a.mcap", task="t", source="s") as w:
        with pytest.raises(RuntimeError, match="begin_episode"):
            w.observe(particles=np.zeros((3, 3)))
        w.begin_episode(0, num_pickers=1, variant={})
        with pytest.raises(RuntimeError, match="still open"):
            w.begin_episode(1, num_pickers=1, variant={})
        with pytest.raises(ValueError, match=r"\(N, 3\)"):
            w.observe(particles=np.zeros((3, 2)))
        with pytest.raises(ValueError, match="uint8"):
            w.observe(image=np.zeros((4, 4, 3), np.float32))
        w.end_episode(performance=0, normalized_performance=0)
        with pytest.raises(ValueError, match="already written"):
            w.begin_episode(0, num_pickers=1, variant={})
    with pytest.raises(ValueError, match="reserved"):
        TrajectoryWriter(tmp_path / "b.mcap", task="t", source="s", metadata={"task": "x"})


def test_orientations_and_transforms_round_trip(tmp_path):
    path = tmp_path / "tf.mcap"
    q = np.array([0.0, 0.0, np.sqrt(0.5), np.sqrt(0.5)])
    tfs = [("world", "camera", (1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 1.0))]
    with TrajectoryWriter(path, task="t", source="demo1p") as w:
        w.begin_episode(0, num_pickers=1, variant={"a": np.int64(2)}, morphology="1p")
        w.observe(pickers=np.concatenate([[0.1, 0.2, 0.3], q])[None], transforms=tfs)
        w.step([0.0], reward=0, performance=0, normalized_performance=0)
        w.observe(pickers=np.concatenate([[0.4, 0.5, 0.6], q])[None], transforms=tfs)
        w.end_episode(performance=1, normalized_performance=1)
    (ep,) = read_episode_arrays(path)
    assert ep.variant == {"a": 2}
    np.testing.assert_allclose(ep.pickers, [[[0.1, 0.2, 0.3]], [[0.4, 0.5, 0.6]]])
    np.testing.assert_allclose(ep.pickers_orientation, np.broadcast_to(q, (2, 1, 4)))
    assert ep.transforms == [tfs, tfs]
    assert ep.images is None and ep.particles is None


def test_summary_counts(tmp_path, three_episodes):
    path = tmp_path / "traj.mcap"
    write_file(path, three_episodes, step_seconds=0.25)
    H = [len(e["actions"]) for e in three_episodes]  # 5, 3, 6
    states = sum(h + 1 for h in H)
    with TrajectoryReader(path) as reader:
        s = reader.summary()
    assert s["topics"] == {
        "/camera/rgb": {"schema": "foxglove.RawImage", "messages": states},
        "/episode": {"schema": "mail.Episode", "messages": 6},
        "/objects": {"schema": "foxglove.PosesInFrame", "messages": states - (H[1] + 1)},
        "/particles": {"schema": "foxglove.PointCloud", "messages": states},
        "/pickers": {"schema": "foxglove.PosesInFrame", "messages": states},
        "/step": {"schema": "mail.Step", "messages": sum(H)},
    }
    assert s["episodes"] == 3 and s["complete_episodes"] == 3 and s["episode_indices"] == [0, 1, 2]
    assert s["steps"] == sum(H)
    # three episodes of 5, 3, 6 steps with one step between episodes
    assert s["duration_s"] == pytest.approx((sum(H) + 2) * 0.25)
    assert s["metadata"]["source"] == "teacher" and s["metadata"]["step_seconds"] == "0.25"
    assert not s["truncated"]
    # the streamed (no-summary) path gives the same counts
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:-30])  # only the footer is lost
    with TrajectoryReader(cut) as reader:
        s2 = reader.summary()
    assert s2["truncated"]
    assert s2["topics"] == s["topics"]
    assert s2["complete_episodes"] == 3 and s2["duration_s"] == s["duration_s"]


def test_merge_files_concatenates_shards_into_one_readable_file(tmp_path):
    from workers.trajlog import merge_files

    paths = []
    for shard, indices in enumerate([(0, 1), (2,)]):
        path = tmp_path / f"shard{shard}.mcap"
        with TrajectoryWriter(path, task="three_boxes", source="random", start_time_ns=indices[0] * 4 * 10**9) as w:
            for i in indices:
                w.begin_episode(i, num_pickers=1, variant={"i": i})
                for t in range(3):
                    w.observe(particles=np.full((3, 3), i + t, np.float32))
                    w.step(np.full(6, i, np.float32), reward=0.0, performance=-float(i), normalized_performance=t / 3)
                w.observe(particles=np.full((3, 3), i + 3, np.float32))
                w.end_episode(performance=-float(i), normalized_performance=1.0)
        paths.append(path)
    out = tmp_path / "merged.mcap"
    assert merge_files(paths, out) == 3
    with TrajectoryReader(out) as r:
        assert r.metadata["task"] == "three_boxes"
        episodes = list(r.episodes())
        assert [e.index for e in episodes] == [0, 1, 2]
        assert r.episode(2).particles[0, 0, 0] == 2.0
        assert r.summary()["episodes"] == 3
    assert np.all(episodes[1].actions == 1)
    with pytest.raises(ValueError, match="more than one file"):
        merge_files([paths[0], paths[0]], tmp_path / "dup.mcap")


def test_episode_indices_are_told_as_runs():
    assert trajlog._spans([0, 1, 2, 3]) == "0-3"
    assert trajlog._spans([0, 1, 2, 3, 4, 7, 9, 10, 11, 12]) == "0-4, 7, 9-12"
    assert trajlog._spans([5]) == "5" and trajlog._spans([]) == "no episodes"
