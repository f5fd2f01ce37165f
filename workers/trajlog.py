"""The one MCAP writer and reader for every trajectory in the project.

A trajectory file holds one or more episodes. Every topic uses protobuf, so the file opens in
Foxglove as it is:

=============== ========================= ==============================================
topic           schema                    content
=============== ========================= ==============================================
``/particles``  ``foxglove.PointCloud``   cloth particles, float32 x,y,z (stride 12)
``/camera/rgb`` ``foxglove.RawImage``     rgb8 camera image
``/pickers``    ``foxglove.PosesInFrame`` picker (end-effector) positions
``/objects``    ``foxglove.PosesInFrame`` rigid object positions
``/tf``         ``foxglove.FrameTransforms`` optional frame transforms
``/episode``    ``mail.Episode``          BEGIN / END marker of each episode
``/step``       ``mail.Step``             one transition: action, reward, performance
=============== ========================= ==============================================

The ``mail.*`` message types are built at import time from a ``FileDescriptorProto`` (no protoc,
no generated code); their descriptors are embedded in the file like any other protobuf schema.

Log times are synthetic and monotonic across the file: episode ``k`` starts ``step_seconds``
after episode ``k-1`` ended and consecutive states are ``step_seconds`` apart, so Foxglove
plays a file as one sequence. The state ``t`` (``observe``) and the transition leaving it
(``step``) share the log time ``t0 + t * step_seconds``; the END marker has the time of the last
state.

File-level metadata lives in the MCAP metadata record ``"mail"`` (task, source, step_seconds,
format version and the caller's own keys). At close the writer adds the record
``"mail.episodes"``: the log-time range of every episode, which :meth:`TrajectoryReader.episode`
uses together with the chunk index for random access.
"""

from __future__ import annotations

import io
import json
import math
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.PosesInFrame_pb2 import PosesInFrame
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.timestamp_pb2 import Timestamp
from mcap.reader import SeekingReader
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType
from mcap.writer import Writer as RawWriter
from mcap_protobuf.decoder import DecoderFactory
from mcap_protobuf.writer import Writer as ProtobufWriter

__all__ = [
    "ALL_TOPICS",
    "EPISODE_TOPIC",
    "STEP_TOPIC",
    "PARTICLES_TOPIC",
    "IMAGE_TOPIC",
    "PICKERS_TOPIC",
    "OBJECTS_TOPIC",
    "TF_TOPIC",
    "OBSERVATION_TOPICS",
    "EpisodeMsg",
    "StepMsg",
    "Episode",
    "TrajectoryWriter",
    "TrajectoryReader",
    "read_episode_arrays",
    "iter_raw_messages",
    "MessageDecoders",
    "decode_cloud",
    "decode_image",
    "decode_poses",
]

FORMAT_VERSION = "1"
METADATA_NAME = "mail"
EPISODES_METADATA_NAME = "mail.episodes"

EPISODE_TOPIC = "/episode"
STEP_TOPIC = "/step"
PARTICLES_TOPIC = "/particles"
IMAGE_TOPIC = "/camera/rgb"
PICKERS_TOPIC = "/pickers"
OBJECTS_TOPIC = "/objects"
TF_TOPIC = "/tf"
OBSERVATION_TOPICS = frozenset({PARTICLES_TOPIC, IMAGE_TOPIC, PICKERS_TOPIC, OBJECTS_TOPIC, TF_TOPIC})
STRUCTURE_TOPICS = frozenset({EPISODE_TOPIC, STEP_TOPIC})
ALL_TOPICS = OBSERVATION_TOPICS | STRUCTURE_TOPICS

WORLD_FRAME = "world"
CAMERA_FRAME = "camera"
_MCAP_MAGIC = b"\x89MCAP0\r\n"


# --------------------------------------------------------------------------------------------
# mail.Episode / mail.Step, built at import time
# --------------------------------------------------------------------------------------------


def _build_mail_file() -> descriptor_pb2.FileDescriptorProto:
    F = descriptor_pb2.FieldDescriptorProto
    fdp = descriptor_pb2.FileDescriptorProto(
        name="mail/trajectory.proto", package="mail", syntax="proto3"
    )

    def add_fields(msg, spec):
        for number, (name, ftype, label) in enumerate(spec, start=1):
            f = msg.field.add(name=name, number=number, type=ftype, label=label)
            if ftype == F.TYPE_ENUM:
                f.type_name = ".mail.Episode.Phase"

    opt, rep = F.LABEL_OPTIONAL, F.LABEL_REPEATED
    episode = fdp.message_type.add(name="Episode")
    phase = episode.enum_type.add(name="Phase")
    for number, name in enumerate(["PHASE_UNSPECIFIED", "BEGIN", "END"]):
        phase.value.add(name=name, number=number)
    add_fields(
        episode,
        [
            ("index", F.TYPE_INT64, opt),
            ("phase", F.TYPE_ENUM, opt),
            ("task", F.TYPE_STRING, opt),
            ("source", F.TYPE_STRING, opt),
            ("num_pickers", F.TYPE_INT32, opt),
            ("morphology", F.TYPE_STRING, opt),
            ("variant_json", F.TYPE_STRING, opt),
            ("seed", F.TYPE_INT64, opt),
            ("num_steps", F.TYPE_INT64, opt),
            ("final_performance", F.TYPE_DOUBLE, opt),
            ("final_normalized_performance", F.TYPE_DOUBLE, opt),
        ],
    )
    step = fdp.message_type.add(name="Step")
    add_fields(
        step,
        [
            ("episode", F.TYPE_INT64, opt),
            ("t", F.TYPE_INT64, opt),
            ("action", F.TYPE_FLOAT, rep),
            ("reward", F.TYPE_DOUBLE, opt),
            ("performance", F.TYPE_DOUBLE, opt),
            ("normalized_performance", F.TYPE_DOUBLE, opt),
            ("info_json", F.TYPE_STRING, opt),
        ],
    )
    return fdp


# A private pool: another module building a file of the same name cannot clash with this one.
_POOL = descriptor_pool.DescriptorPool()
_POOL.Add(_build_mail_file())
EpisodeMsg = message_factory.GetMessageClass(_POOL.FindMessageTypeByName("mail.Episode"))
StepMsg = message_factory.GetMessageClass(_POOL.FindMessageTypeByName("mail.Step"))
PHASE_BEGIN = EpisodeMsg.Phase.Value("BEGIN")
PHASE_END = EpisodeMsg.Phase.Value("END")

_XYZ_FIELDS = [
    PackedElementField(name=n, offset=o, type=PackedElementField.NumericType.FLOAT32)
    for n, o in (("x", 0), ("y", 4), ("z", 8))
]


def starts_as_mcap(path: str | os.PathLike) -> bool:
    """Whether the file begins with MCAP's magic bytes, which a writer puts down before anything
    else: a file without them holds nothing a reader could recover."""
    with open(path, "rb") as f:
        return f.read(len(_MCAP_MAGIC)) == _MCAP_MAGIC


def _spans(indices: list[int]) -> str:
    """Sorted episode indices as runs, such as '0-1999' or '0-4, 7, 9-12': a log holds thousands."""
    runs: list[list[int]] = []
    for i in indices:
        if runs and i == runs[-1][1] + 1:
            runs[-1][1] = i
        else:
            runs.append([i, i])
    return ", ".join(f"{a}" if a == b else f"{a}-{b}" for a, b in runs) or "no episodes"


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, (set, frozenset, tuple)):
        return list(obj)
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON serializable")


def _dumps(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, default=_json_default, allow_nan=True)


def _timestamp(ns: int) -> Timestamp:
    return Timestamp(seconds=ns // 1_000_000_000, nanos=ns % 1_000_000_000)


# --------------------------------------------------------------------------------------------
# Writer
# --------------------------------------------------------------------------------------------


class TrajectoryWriter:
    """Writes trajectories to ``path`` atomically.

    Everything goes to ``<path>.partial``; a clean close finishes the MCAP (summary, indexes),
    fsyncs and renames it to ``path``. An exception inside the ``with`` block still finishes the
    ``.partial`` (so what was logged can be inspected) but never publishes it.

    Per episode: ``begin_episode``, then ``observe`` (state t), ``step`` (transition, t += 1),
    ..., a last ``observe`` (state H) and ``end_episode``. ``observe`` may be called several
    times for the same t with different topics.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        task: str,
        source: str,
        step_seconds: float = 1.0,
        metadata: dict[str, str] | None = None,
        chunk_size: int = 1024 * 1024,
        start_time_ns: int = 0,
    ):
        if not (step_seconds > 0 and math.isfinite(step_seconds)):
            raise ValueError(f"step_seconds must be a positive number, got {step_seconds!r}")
        self.path = Path(path)
        self.partial_path = self.path.with_name(self.path.name + ".partial")
        self.task = str(task)
        self.source = str(source)
        self.step_ns = max(1, round(step_seconds * 1e9))
        file_meta = {
            "task": self.task,
            "source": self.source,
            "step_seconds": repr(float(step_seconds)),
            "format_version": FORMAT_VERSION,
        }
        for key, value in (metadata or {}).items():
            if key in file_meta:
                raise ValueError(f"metadata key {key!r} is reserved by the trajectory writer")
            file_meta[str(key)] = str(value)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.partial_path, "wb")
        try:
            self._writer = ProtobufWriter(
                self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD
            )
            self._writer.add_metadata(METADATA_NAME, file_meta)
        except BaseException:
            self._file.close()
            raise
        self._next_time = int(start_time_ns)  # log time of the next episode's start
        self._episode: dict[str, Any] | None = None
        self._episodes: dict[int, list] = {}  # index -> [start_ns, end_ns | None, num_steps]
        self._closed = False

    # -- context manager ---------------------------------------------------------------------

    def __enter__(self) -> TrajectoryWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    # -- episodes -----------------------------------------------------------------------------

    @property
    def t(self) -> int:
        """The current step of the open episode."""
        return self._require_episode()["t"]

    def _require_episode(self) -> dict[str, Any]:
        if self._closed:
            raise RuntimeError(f"trajectory writer for {self.path} is closed")
        if self._episode is None:
            raise RuntimeError("no open episode: call begin_episode() first")
        return self._episode

    def _now(self) -> int:
        ep = self._require_episode()
        return ep["start"] + ep["t"] * self.step_ns

    def begin_episode(
        self,
        index: int,
        *,
        num_pickers: int,
        variant: dict,
        seed: int = 0,
        morphology: str = "",
    ) -> None:
        if self._closed:
            raise RuntimeError(f"trajectory writer for {self.path} is closed")
        if self._episode is not None:
            raise RuntimeError(
                f"episode {self._episode['index']} is still open: call end_episode() first"
            )
        index = int(index)
        if index in self._episodes:
            raise ValueError(f"episode index {index} already written to {self.path}")
        start = self._next_time
        self._episode = {"index": index, "t": 0, "start": start}
        self._episodes[index] = [start, None, 0]
        msg = EpisodeMsg(
            index=index,
            phase=PHASE_BEGIN,
            task=self.task,
            source=self.source,
            num_pickers=int(num_pickers),
            morphology=str(morphology),
            variant_json=_dumps(variant if variant is not None else {}),
            seed=int(seed),
        )
        self._writer.write_message(EPISODE_TOPIC, msg, log_time=start, publish_time=start)

    def observe(
        self,
        *,
        particles: np.ndarray | None = None,
        image: np.ndarray | None = None,
        pickers: np.ndarray | None = None,
        objects: np.ndarray | None = None,
        transforms: list | None = None,
    ) -> None:
        """Logs the state at the current step t. ``pickers``/``objects``: (k, 3) positions or
        (k, 7) position + quaternion xyzw. ``transforms``: [(parent, child, xyz, quat_xyzw)]."""
        now = self._now()
        ts = _timestamp(now)
        write = self._writer.write_message
        if particles is not None:
            pts = np.ascontiguousarray(particles, dtype="<f4")
            if pts.ndim != 2 or pts.shape[1] != 3:
                raise ValueError(f"particles must have shape (N, 3), got {pts.shape}")
            msg = PointCloud(
                timestamp=ts,
                frame_id=WORLD_FRAME,
                point_stride=12,
                fields=_XYZ_FIELDS,
                data=pts.tobytes(),
            )
            msg.pose.orientation.w = 1.0
            write(PARTICLES_TOPIC, msg, log_time=now, publish_time=now)
        if image is not None:
            img = np.asarray(image)
            if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
                raise ValueError(
                    f"image must be uint8 with shape (h, w, 3), got {img.dtype} {img.shape}"
                )
            h, w = img.shape[:2]
            msg = RawImage(
                timestamp=ts,
                frame_id=CAMERA_FRAME,
                width=w,
                height=h,
                encoding="rgb8",
                step=w * 3,
                data=np.ascontiguousarray(img).tobytes(),
            )
            write(IMAGE_TOPIC, msg, log_time=now, publish_time=now)
        if pickers is not None:
            write(PICKERS_TOPIC, _poses(pickers, ts, "pickers"), log_time=now, publish_time=now)
        if objects is not None:
            write(OBJECTS_TOPIC, _poses(objects, ts, "objects"), log_time=now, publish_time=now)
        if transforms is not None:
            msg = FrameTransforms()
            for entry in transforms:
                parent, child, xyz, quat = entry
                x, y, z = (float(v) for v in xyz)
                qx, qy, qz, qw = (float(v) for v in quat)
                msg.transforms.append(
                    FrameTransform(
                        timestamp=ts,
                        parent_frame_id=str(parent),
                        child_frame_id=str(child),
                        translation=Vector3(x=x, y=y, z=z),
                        rotation=Quaternion(x=qx, y=qy, z=qz, w=qw),
                    )
                )
            write(TF_TOPIC, msg, log_time=now, publish_time=now)

    def step(
        self,
        action,
        *,
        reward: float,
        performance: float,
        normalized_performance: float,
        info: dict | None = None,
    ) -> None:
        """Logs the transition leaving state t, then advances t."""
        ep = self._require_episode()
        now = self._now()
        act = np.asarray(action, dtype=np.float32).reshape(-1)
        msg = StepMsg(
            episode=ep["index"],
            t=ep["t"],
            action=act.tolist(),
            reward=float(reward),
            performance=float(performance),
            normalized_performance=float(normalized_performance),
            info_json=_dumps(info) if info else "",
        )
        self._writer.write_message(STEP_TOPIC, msg, log_time=now, publish_time=now)
        ep["t"] += 1

    def end_episode(self, *, performance: float, normalized_performance: float) -> None:
        ep = self._require_episode()
        now = self._now()
        msg = EpisodeMsg(
            index=ep["index"],
            phase=PHASE_END,
            task=self.task,
            source=self.source,
            num_steps=ep["t"],
            final_performance=float(performance),
            final_normalized_performance=float(normalized_performance),
        )
        self._writer.write_message(EPISODE_TOPIC, msg, log_time=now, publish_time=now)
        self._episodes[ep["index"]] = [ep["start"], now, ep["t"]]
        self._next_time = now + self.step_ns
        self._episode = None

    # -- closing ------------------------------------------------------------------------------

    def _finish(self) -> None:
        episodes = [[i, s, e, n] for i, (s, e, n) in self._episodes.items()]
        self._writer.add_metadata(EPISODES_METADATA_NAME, {"episodes": json.dumps(episodes)})
        self._writer.finish()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()

    def close(self) -> None:
        """Finishes the file and publishes it at ``path``. An episode still open is an error:
        the file stays at ``<path>.partial``."""
        if self._closed:
            return
        if self._episode is not None:
            index = self._episode["index"]
            self.abort()
            raise RuntimeError(
                f"episode {index} was never ended; left {self.partial_path} unpublished"
            )
        self._closed = True
        try:
            self._finish()
        except BaseException:
            self._file.close()
            raise
        os.replace(self.partial_path, self.path)

    def abort(self) -> None:
        """Finishes ``<path>.partial`` as far as possible and leaves it unpublished."""
        if self._closed:
            return
        self._closed = True
        try:
            self._finish()
        except Exception:  # the file may be what failed; the partial stays as it is
            pass
        finally:
            self._file.close()


def _poses(arr, ts: Timestamp, what: str) -> PosesInFrame:
    a = np.asarray(arr, dtype=np.float64)
    if a.ndim == 1 and a.shape[0] in (3, 7):
        a = a[None]
    if a.ndim != 2 or a.shape[1] not in (3, 7):
        raise ValueError(f"{what} must have shape (k, 3) or (k, 7), got {a.shape}")
    msg = PosesInFrame(timestamp=ts, frame_id=WORLD_FRAME)
    for row in a.tolist():
        pose = Pose()
        pose.position.x, pose.position.y, pose.position.z = row[0], row[1], row[2]
        if len(row) == 7:
            q = pose.orientation
            q.x, q.y, q.z, q.w = row[3], row[4], row[5], row[6]
        else:
            pose.orientation.w = 1.0
        msg.poses.append(pose)
    return msg


# --------------------------------------------------------------------------------------------
# Reader
# --------------------------------------------------------------------------------------------


@dataclass
class Episode:
    index: int
    task: str
    source: str
    num_pickers: int
    morphology: str
    variant: dict
    seed: int
    actions: np.ndarray  # (H, A) float32
    rewards: np.ndarray  # (H,)
    performance: np.ndarray  # (H,)
    normalized_performance: np.ndarray  # (H,)
    particles: np.ndarray | None  # (H+1, N, 3) float32
    images: np.ndarray | None  # (H+1, h, w, 3) uint8
    pickers: np.ndarray | None  # (H+1, k, 3)
    objects: np.ndarray | None  # (H+1, M, 3)
    final_performance: float | None
    final_normalized_performance: float | None
    infos: list[dict]
    complete: bool  # False when the file ended before the episode's END
    # orientations (xyzw) only when some pose was not the identity; else None
    pickers_orientation: np.ndarray | None = None  # (H+1, k, 4)
    objects_orientation: np.ndarray | None = None  # (H+1, M, 4)
    transforms: list[list[tuple]] | None = None  # per /tf message: [(parent, child, xyz, quat)]
    time_range_ns: tuple[int, int] | None = None  # log times of the first and last message

    @property
    def num_steps(self) -> int:
        return int(self.actions.shape[0])


class _EpisodeBuilder:
    """Collects the decoded messages of one episode."""

    def __init__(self, begin, log_time: int):
        self.begin = begin
        self.start = log_time
        self.last = log_time
        self.steps: list = []
        self.obs: dict[str, list] = {t: [] for t in OBSERVATION_TOPICS}
        self.end = None

    def add(self, topic: str, msg, log_time: int) -> None:
        self.last = log_time
        if topic == STEP_TOPIC:
            self.steps.append(msg)
        else:
            self.obs[topic].append(msg)

    def build(self, topics: frozenset[str], warnings: list[str], where: str) -> Episode:
        b = self.begin
        try:
            variant = json.loads(b.variant_json) if b.variant_json else {}
        except json.JSONDecodeError:
            warnings.append(f"{where}: episode {b.index} has an unreadable variant_json")
            variant = {}
        steps = self.steps
        H = len(steps)
        A = len(steps[0].action) if H else 0
        if H and any(len(s.action) != A for s in steps):
            warnings.append(f"{where}: episode {b.index} has actions of different lengths")
            A = max(len(s.action) for s in steps)
            actions = np.full((H, A), np.nan, np.float32)
            for i, s in enumerate(steps):
                actions[i, : len(s.action)] = s.action
        else:
            actions = np.array([list(s.action) for s in steps], np.float32).reshape(H, A)
        infos = []
        for s in steps:
            try:
                infos.append(json.loads(s.info_json) if s.info_json else {})
            except json.JSONDecodeError:
                infos.append({})
        ep = Episode(
            index=int(b.index),
            task=b.task,
            source=b.source,
            num_pickers=int(b.num_pickers),
            morphology=b.morphology,
            variant=variant,
            seed=int(b.seed),
            actions=actions,
            rewards=np.array([s.reward for s in steps], np.float64),
            performance=np.array([s.performance for s in steps], np.float64),
            normalized_performance=np.array([s.normalized_performance for s in steps], np.float64),
            particles=None,
            images=None,
            pickers=None,
            objects=None,
            final_performance=None if self.end is None else float(self.end.final_performance),
            final_normalized_performance=(
                None if self.end is None else float(self.end.final_normalized_performance)
            ),
            infos=infos,
            complete=self.end is not None,
            time_range_ns=(self.start, self.last),
        )
        ctx = f"{where}: episode {b.index}"
        if PARTICLES_TOPIC in topics and self.obs[PARTICLES_TOPIC]:
            ep.particles = _stack([decode_cloud(m) for m in self.obs[PARTICLES_TOPIC]], warnings, ctx)
        if IMAGE_TOPIC in topics and self.obs[IMAGE_TOPIC]:
            ep.images = _stack([decode_image(m) for m in self.obs[IMAGE_TOPIC]], warnings, ctx)
        for topic, pos_attr, quat_attr in (
            (PICKERS_TOPIC, "pickers", "pickers_orientation"),
            (OBJECTS_TOPIC, "objects", "objects_orientation"),
        ):
            if topic in topics and self.obs[topic]:
                decoded = [decode_poses(m) for m in self.obs[topic]]
                setattr(ep, pos_attr, _stack([p for p, _ in decoded], warnings, ctx))
                quats = _stack([q for _, q in decoded], warnings, ctx)
                identity = isinstance(quats, np.ndarray) and quats.size and np.all(
                    quats == np.array([0.0, 0.0, 0.0, 1.0])
                )
                if not identity and len(quats):
                    setattr(ep, quat_attr, quats)
        if TF_TOPIC in topics and self.obs[TF_TOPIC]:
            ep.transforms = [
                [
                    (
                        tf.parent_frame_id,
                        tf.child_frame_id,
                        (tf.translation.x, tf.translation.y, tf.translation.z),
                        (tf.rotation.x, tf.rotation.y, tf.rotation.z, tf.rotation.w),
                    )
                    for tf in m.transforms
                ]
                for m in self.obs[TF_TOPIC]
            ]
        return ep


def _stack(arrays: list[np.ndarray], warnings: list[str], ctx: str):
    try:
        return np.stack(arrays)
    except ValueError:
        warnings.append(f"{ctx}: observations of different shapes; kept as a list")
        return arrays


_NUMERIC = {
    PackedElementField.NumericType.UINT8: "u1",
    PackedElementField.NumericType.INT8: "i1",
    PackedElementField.NumericType.UINT16: "<u2",
    PackedElementField.NumericType.INT16: "<i2",
    PackedElementField.NumericType.UINT32: "<u4",
    PackedElementField.NumericType.INT32: "<i4",
    PackedElementField.NumericType.FLOAT32: "<f4",
    PackedElementField.NumericType.FLOAT64: "<f8",
}


def decode_cloud(msg) -> np.ndarray:
    data, stride = msg.data, msg.point_stride
    fields = {f.name: f for f in msg.fields}
    if stride == 12 and all(
        n in fields and fields[n].offset == o and fields[n].type == PackedElementField.NumericType.FLOAT32
        for n, o in (("x", 0), ("y", 4), ("z", 8))
    ):
        return np.frombuffer(data, dtype="<f4").reshape(-1, 3)
    n = len(data) // stride if stride else 0
    out = np.zeros((n, 3), np.float32)
    for col, name in enumerate("xyz"):
        f = fields.get(name)
        if f is None or f.type not in _NUMERIC:
            continue
        out[:, col] = np.ndarray(
            (n,), dtype=_NUMERIC[f.type], buffer=data, offset=f.offset, strides=(stride,)
        )
    return out


def decode_image(msg) -> np.ndarray:
    h, w, step = msg.height, msg.width, msg.step
    buf = np.frombuffer(msg.data, dtype=np.uint8)
    enc = msg.encoding
    if enc in ("rgb8", "bgr8"):
        img = buf.reshape(h, step or w * 3)[:, : w * 3].reshape(h, w, 3)
        return img[..., ::-1].copy() if enc == "bgr8" else img
    if enc == "mono8":
        img = buf.reshape(h, step or w)[:, :w]
        return np.repeat(img[..., None], 3, axis=2)
    raise ValueError(f"unsupported image encoding {enc!r}")


def decode_poses(msg) -> tuple[np.ndarray, np.ndarray]:
    pos = np.array([(p.position.x, p.position.y, p.position.z) for p in msg.poses], np.float64)
    quat = np.array(
        [(p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w) for p in msg.poses],
        np.float64,
    )
    return pos.reshape(-1, 3), quat.reshape(-1, 4)


class MessageDecoders:
    """Per-channel protobuf decoders, built by mcap_protobuf from the embedded schemas."""

    def __init__(self):
        self._factory = DecoderFactory()
        self._by_channel: dict[int, Any] = {}

    def decode(self, schema: Schema | None, channel: Channel, message: Message):
        dec = self._by_channel.get(channel.id)
        if dec is None:
            dec = self._factory.decoder_for(channel.message_encoding, schema)
            if dec is None:
                raise ValueError(f"no protobuf decoder for topic {channel.topic}")
            self._by_channel[channel.id] = dec
        return dec(message.data)


class _Truncation(Exception):
    pass


def iter_raw_messages(
    path: str | os.PathLike, on_error=None
) -> Iterator[tuple[Schema | None, Channel, Message]]:
    """Streams (schema, channel, message) in file order, tolerating a cut file: on an error
    the iteration stops and ``on_error(exc)`` is called (if given)."""
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    with open(path, "rb") as f:
        records = StreamReader(f, validate_crcs=True).records
        while True:
            try:
                record = next(records)
            except StopIteration:
                return
            except Exception as exc:  # a cut file fails anywhere: EndOfFile, struct, zstd, CRC
                if on_error is not None:
                    on_error(exc)
                return
            if isinstance(record, Message):
                channel = channels.get(record.channel_id)
                if channel is None:
                    continue
                yield schemas.get(channel.schema_id), channel, record
            elif isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record


def _metadata_dict(records: Iterable[Metadata]) -> dict[str, dict[str, str]]:
    return {m.name: dict(m.metadata) for m in records}


class TrajectoryReader:
    """Reads trajectory files back into numpy arrays.

    ``topics`` limits which observation topics are decoded (``/episode`` and ``/step`` are
    always read: they give the episodes their structure). A file cut at any byte is read as far
    as it goes: ``truncated`` becomes True and ``warnings`` says so; nothing raises.
    """

    def __init__(self, path: str | os.PathLike, topics: set[str] | None = None):
        self.path = Path(path)
        if topics is None:
            self.topics = OBSERVATION_TOPICS
        else:
            unknown = set(topics) - ALL_TOPICS
            if unknown:
                raise ValueError(f"unknown topics {sorted(unknown)}; known: {sorted(ALL_TOPICS)}")
            self.topics = frozenset(topics) & OBSERVATION_TOPICS
        self.truncated = False
        self.warnings: list[str] = []
        self._file = open(self.path, "rb")
        self._seeking: SeekingReader | None = None
        self._summary = None
        self._metadata: dict[str, dict[str, str]] | None = None
        self._open_index()

    # -- setup ------------------------------------------------------------------------------

    def _open_index(self) -> None:
        """Reads the summary section when the file is whole; a file without a valid footer
        is truncated (still readable by streaming)."""
        f = self._file
        try:
            size = f.seek(0, io.SEEK_END)
            f.seek(0)
            if f.read(8) != _MCAP_MAGIC:
                raise ValueError("no MCAP magic at the start")
            f.seek(size - 8)
            if size < 16 or f.read(8) != _MCAP_MAGIC:
                raise ValueError("no MCAP magic at the end")
            f.seek(0)
            reader = SeekingReader(f, validate_crcs=True)
            self._summary = reader.get_summary()
            self._seeking = reader
            self._metadata = _metadata_dict(reader.iter_metadata())
        except Exception as exc:
            self._seeking = None
            self._summary = None
            self._metadata = None
            self._flag_truncated(exc)

    def _flag_truncated(self, exc: BaseException | None = None) -> None:
        if self.truncated:
            return
        self.truncated = True
        why = ""
        if exc is not None:
            why = f" ({type(exc).__name__}: {exc})" if str(exc) else f" ({type(exc).__name__})"
        self.warnings.append(
            f"{self.path}: truncated or damaged MCAP file{why}; read as far as it goes"
        )

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> TrajectoryReader:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- metadata ---------------------------------------------------------------------------

    @property
    def metadata(self) -> dict[str, str]:
        """The file-level ``"mail"`` metadata record."""
        return dict(self._all_metadata().get(METADATA_NAME, {}))

    def _all_metadata(self) -> dict[str, dict[str, str]]:
        if self._metadata is None:
            with open(self.path, "rb") as f:
                # chunks are passed over undecompressed: metadata records lie outside them
                records = StreamReader(f, emit_chunks=True).records
                found = []
                try:
                    for record in records:
                        if isinstance(record, Metadata):
                            found.append(record)
                except Exception:
                    pass
            self._metadata = _metadata_dict(found)
        return self._metadata

    def episode_index(self) -> dict[int, tuple[int, int | None, int]] | None:
        raw = self._all_metadata().get(EPISODES_METADATA_NAME, {}).get("episodes")
        if raw is None:
            return None
        try:
            return {int(i): (int(s), None if e is None else int(e), int(n)) for i, s, e, n in json.loads(raw)}
        except (ValueError, TypeError):
            self.warnings.append(f"{self.path}: unreadable {EPISODES_METADATA_NAME} metadata")
            return None

    # -- episodes ---------------------------------------------------------------------------

    def _wanted(self) -> frozenset[str]:
        return self.topics | STRUCTURE_TOPICS

    def _assemble(
        self, messages: Iterable[tuple[Schema | None, Channel, Message]], only: int | None = None
    ) -> Iterator[Episode]:
        decoders = MessageDecoders()
        wanted = self._wanted()
        where = str(self.path)
        current: _EpisodeBuilder | None = None
        for schema, channel, message in messages:
            topic = channel.topic
            if topic not in wanted:
                continue
            if topic == EPISODE_TOPIC:
                msg = decoders.decode(schema, channel, message)
                if msg.phase == PHASE_BEGIN:
                    if current is not None:
                        self.warnings.append(
                            f"{where}: episode {current.begin.index} has no END before the next BEGIN"
                        )
                        if only is None or current.begin.index == only:
                            yield current.build(self.topics, self.warnings, where)
                    skip = only is not None and msg.index != only
                    current = (_Skip if skip else _EpisodeBuilder)(msg, message.log_time)
                elif msg.phase == PHASE_END:
                    if current is None or current.begin.index != msg.index:
                        self.warnings.append(f"{where}: END of episode {msg.index} without its BEGIN")
                        continue
                    current.last = message.log_time
                    current.end = msg
                    if not isinstance(current, _Skip):
                        yield current.build(self.topics, self.warnings, where)
                    current = None
            elif current is None:
                continue
            elif isinstance(current, _Skip):
                continue
            else:
                current.add(topic, decoders.decode(schema, channel, message), message.log_time)
        if current is not None and not isinstance(current, _Skip):
            yield current.build(self.topics, self.warnings, where)

    def episodes(self, include_incomplete: bool = True) -> Iterator[Episode]:
        """Streams the episodes in file order, one at a time. An episode cut by the end of a
        truncated file comes last with ``complete=False`` (unless ``include_incomplete`` is
        False)."""
        for ep in self._assemble(iter_raw_messages(self.path, on_error=self._flag_truncated)):
            if ep.complete or include_incomplete:
                yield ep

    def episode(self, index: int) -> Episode:
        """One episode, found through the ``mail.episodes`` time ranges and the chunk index when
        the file is whole; by streaming when it is not."""
        index = int(index)
        ranges = self.episode_index() if self._seeking is not None else None
        if ranges is not None and index in ranges and self._summary is not None:
            start, end, _ = ranges[index]
            kwargs = {"starting_at": start}
            if end is not None:
                kwargs["ending_at"] = end
            messages = self._seeking.iter_messages(topics=list(self._wanted()), **kwargs)
        elif ranges is not None and index not in ranges:
            raise KeyError(f"{self.path} has no episode {index} (it has {_spans(sorted(ranges))})")
        else:
            messages = iter_raw_messages(self.path, on_error=self._flag_truncated)
        for ep in self._assemble(messages, only=index):
            if ep.index == index:
                return ep
        raise KeyError(f"{self.path} has no episode {index}")

    # -- summary ----------------------------------------------------------------------------

    def summary(self) -> dict:
        """Topics (schema name, message count), episodes, duration and metadata."""
        topics: dict[str, dict[str, Any]] = {}
        start = end = None
        ranges = None
        if self._summary is not None and self._summary.statistics is not None:
            s = self._summary
            counts = s.statistics.channel_message_counts
            for cid, ch in s.channels.items():
                schema = s.schemas.get(ch.schema_id)
                entry = topics.setdefault(ch.topic, {"schema": schema.name if schema else "", "messages": 0})
                entry["messages"] += int(counts.get(cid, 0))
            if s.statistics.message_count:
                start, end = s.statistics.message_start_time, s.statistics.message_end_time
            ranges = self.episode_index()
        if ranges is None:
            # stream: count every message, decode only /episode
            topics = {}
            decoders = MessageDecoders()
            ranges = {}
            for schema, channel, message in iter_raw_messages(self.path, on_error=self._flag_truncated):
                entry = topics.setdefault(
                    channel.topic, {"schema": schema.name if schema else "", "messages": 0}
                )
                entry["messages"] += 1
                t = message.log_time
                start = t if start is None else min(start, t)
                end = t if end is None else max(end, t)
                if channel.topic == EPISODE_TOPIC:
                    msg = decoders.decode(schema, channel, message)
                    if msg.phase == PHASE_BEGIN:
                        ranges[int(msg.index)] = (t, None, 0)
                    elif msg.phase == PHASE_END and int(msg.index) in ranges:
                        ranges[int(msg.index)] = (ranges[int(msg.index)][0], t, int(msg.num_steps))
        complete = sorted(i for i, (_, e, _) in ranges.items() if e is not None)
        meta = self._all_metadata()
        return {
            "path": str(self.path),
            "size_bytes": self.path.stat().st_size,
            "topics": dict(sorted(topics.items())),
            "messages": sum(t["messages"] for t in topics.values()),
            "episodes": len(ranges),
            "complete_episodes": len(complete),
            "episode_indices": sorted(ranges),
            "steps": sum(n for (_, _, n) in ranges.values()),
            "start_time_ns": start,
            "end_time_ns": end,
            "duration_s": 0.0 if start is None else (end - start) / 1e9,
            "metadata": dict(meta.get(METADATA_NAME, {})),
            "truncated": self.truncated,
            "warnings": list(self.warnings),
        }


class _Skip(_EpisodeBuilder):
    """An episode passed over during random access: its messages are not decoded."""


def read_episode_arrays(
    path: str | os.PathLike, topics: set[str] | None = None, include_incomplete: bool = False
) -> list[Episode]:
    """All (complete, by default) episodes of a file as a list."""
    with TrajectoryReader(path, topics=topics) as reader:
        return list(reader.episodes(include_incomplete=include_incomplete))



def merge_files(inputs: list[str | os.PathLike], output: str | os.PathLike, *, chunk_size: int = 1024 * 1024) -> int:
    """Concatenate trajectory files (the shards of one stage, in order) into one, copying the
    messages as they are. Episode indices must be distinct and log times should not overlap
    (shards start their writers at `start_time_ns` of their first episode). Published
    atomically like a writer's file; returns the number of episodes."""
    output = Path(output)
    partial = output.with_name(output.name + ".partial")
    file_meta: dict[str, str] | None = None
    episodes: list[list] = []
    with open(partial, "wb") as f:
        writer = RawWriter(f, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        writer.start(profile="", library="mail-lfd trajlog")
        schema_ids: dict[tuple[str, str, bytes], int] = {}
        channel_ids: dict[tuple[str, int], int] = {}
        for path in inputs:
            with TrajectoryReader(path) as reader:
                meta = reader.metadata
                index = reader.episode_index()
            if file_meta is None:
                file_meta = meta
            elif (meta.get("task"), meta.get("source")) != (file_meta.get("task"), file_meta.get("source")):
                raise ValueError(f"{path}: task/source {meta.get('task')}/{meta.get('source')} differ from the first file's")
            for i, (start, end, steps) in (index or {}).items():
                if any(e[0] == i for e in episodes):
                    raise ValueError(f"{path}: episode {i} appears in more than one file")
                episodes.append([i, start, end, steps])
            for schema, channel, message in iter_raw_messages(path):
                skey = (schema.name, schema.encoding, schema.data) if schema else ("", "", b"")
                if skey not in schema_ids:
                    schema_ids[skey] = writer.register_schema(name=skey[0], encoding=skey[1], data=skey[2]) if schema else 0
                ckey = (channel.topic, schema_ids[skey])
                if ckey not in channel_ids:
                    channel_ids[ckey] = writer.register_channel(topic=channel.topic, message_encoding=channel.message_encoding,
                                                                schema_id=schema_ids[skey], metadata=dict(channel.metadata))
                writer.add_message(channel_id=channel_ids[ckey], log_time=message.log_time, data=message.data,
                                   publish_time=message.publish_time, sequence=message.sequence)
        writer.add_metadata(METADATA_NAME, file_meta or {})
        writer.add_metadata(EPISODES_METADATA_NAME, {"episodes": json.dumps(sorted(episodes))})
        writer.finish()
        f.flush()
        os.fsync(f.fileno())
    os.replace(partial, output)
    return len(episodes)
