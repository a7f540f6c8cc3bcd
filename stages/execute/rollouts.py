"""One shard's executed grasp episodes as one MCAP file that Foxglove opens, and back again, exactly.

Every message is JSON ("json" message encoding) on a channel whose schema is a JSON Schema document
(draft 2020-12, "jsonschema" schema encoding), both MCAP well-known encodings. The poses use Foxglove's
own schemas, so its 3D panel draws the hand and the object without configuration:

  /episode      graspline.Episode        once per episode, at its start: index, meta, joint names, frame count
  /joints       graspline.JointState     each frame: time_s, then position, target, effort in joint-name order
  /tf           foxglove.FrameTransform  each frame, one per child frame: world -> palm, world -> object
  /object/pose  foxglove.PoseInFrame     each frame: the object's pose in world
  /contacts     graspline.Contacts       each frame: hand link, world point and normal force of each contact
  /phase        graspline.Phase          each frame: the script phase
  /reward       graspline.Reward         each frame, in the episodes that carry a reward (a learned policy's)

Log time: the episodes lie back to back on one timeline, in list order. Episode 0 starts at 0 ns, episode k
at the last frame of episode k-1 plus GAP_NS; a frame's log time is its episode's start plus
round(time_s * 1e9) ns, and every message's `timestamp` is its log time as Foxglove's {sec, nsec}.
The reader finds each message's episode and frame by its log time alone, never by its place in the file.

Exact: floats are written by Python's json, whose shortest repr reads back to the same float64, so
`decode_rollouts(encode_rollouts(x)) == x`. Deterministic: no wall clock, sorted keys, and zstd chunk
compression (the `zstandard` package is a dependency of mcap itself), so the same episodes give the same
bytes — the stage's resume check compares shard files byte for byte.
"""
from __future__ import annotations

import io
import json
import os
from bisect import bisect_left
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from mcap.records import Channel, DataEnd, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer

from schemas import errors

FORMAT = "graspline.rollouts"          # the name of the metadata record that marks a file as ours
FORMAT_VERSION = "1"
LIBRARY = f"graspline {FORMAT}/{FORMAT_VERSION}"
NS_PER_S = 1_000_000_000
GAP_NS = NS_PER_S                      # between one episode's last frame and the next episode's start
WORLD, PALM, OBJECT = "world", "palm", "object"
POSE_WIDTH = 7                         # position x, y, z (m), then quaternion x, y, z, w
CONTACT_WIDTH = 5                      # hand link index, position x, y, z (m, world), normal force (N)
UNIT_QUATERNION_TOLERANCE = 1e-3       # PyBullet's quaternions are unit to ~1e-7; a zero one is a bug
BASE_LINK = -1                         # PyBullet's index of a body's base (root) link


class RolloutFileError(errors.DatasetError):
    """A rollouts file that cannot be read: `<file>: <where>: <problem>`."""


@dataclass(frozen=True, eq=False)
class EpisodeRecord:
    """One executed grasp, T frames of J joints. `__post_init__` checks every field and makes the arrays
    float64; a ValueError names the episode and the field. Equality compares the arrays by value."""

    meta: dict
    """JSON-able and unchanged by a JSON round trip: episode_id (a non-empty str, required), object_id,
    category, action, source, policy, success, ..."""
    joint_names: tuple[str, ...]
    """(J,) the hand's actuated joints, in the order of the columns of q, target and effort."""
    time_s: np.ndarray
    """(T,) simulated seconds since the episode's start: non-negative, increasing by at least 1 ns."""
    q: np.ndarray
    """(T, J) joint positions (rad)."""
    target: np.ndarray
    """(T, J) joint position targets (rad)."""
    effort: np.ndarray
    """(T, J) applied joint torques (N m)."""
    wrist: np.ndarray
    """(T, 7) palm pose in the world: position (m), then quaternion x, y, z, w."""
    object: np.ndarray
    """(T, 7) object pose in the world, same layout."""
    phase: tuple[str, ...]
    """(T,) the script phase at each frame ("approach", "close", "lift", ...)."""
    contacts: tuple[np.ndarray, ...]
    """T arrays (n_t, 5): hand link index (an integer, -1 the base link), contact x, y, z (m, world),
    normal force (N). A frame without contacts holds a (0, 5) array (an empty list is taken as one)."""
    reward: np.ndarray | None = None
    """(T,) per-frame reward of a learned policy's episode; None for a scripted one."""

    def __post_init__(self):
        where = _episode_label(self.meta)
        _check_meta(where, self.meta)
        names = _strings(where, "joint_names", self.joint_names)
        if len(set(names)) != len(names):
            raise ValueError(f"{where}: field 'joint_names' repeats a name: {names}")
        time_s = _time(where, self.time_s)
        frames, joints = len(time_s), len(names)
        fields = {"joint_names": names, "time_s": time_s,
                  "q": _array(where, "q", self.q, (frames, joints)),
                  "target": _array(where, "target", self.target, (frames, joints)),
                  "effort": _array(where, "effort", self.effort, (frames, joints)),
                  "wrist": _pose(where, "wrist", self.wrist, frames),
                  "object": _pose(where, "object", self.object, frames),
                  "phase": _strings(where, "phase", self.phase, frames),
                  "contacts": _contacts(where, self.contacts, frames),
                  "reward": None if self.reward is None else _array(where, "reward", self.reward, (frames,))}
        for name, value in fields.items():
            object.__setattr__(self, name, value)   # the frozen dataclass's own fields, normalised once

    @property
    def episode_id(self) -> str:
        return self.meta["episode_id"]

    # dataclass's generated __eq__ compares field tuples with ==, which has no truth value for arrays
    def __eq__(self, other):
        if not isinstance(other, EpisodeRecord):
            return NotImplemented
        same_reward = (self.reward is None) == (other.reward is None) and (
            self.reward is None or np.array_equal(self.reward, other.reward))
        return (self.meta == other.meta and self.joint_names == other.joint_names and self.phase == other.phase
                and all(np.array_equal(getattr(self, f), getattr(other, f)) for f in ARRAY_FIELDS)
                and len(self.contacts) == len(other.contacts)
                and all(np.array_equal(a, b) for a, b in zip(self.contacts, other.contacts))
                and same_reward)


ARRAY_FIELDS = ("time_s", "q", "target", "effort", "wrist", "object")


# ---------------------------------------------------------------------------------------------------- checks

def _episode_label(meta) -> str:
    episode_id = meta.get("episode_id") if isinstance(meta, dict) else None
    if not isinstance(episode_id, str) or not episode_id:
        raise ValueError(f"episode meta {str(meta)[:120]}: field 'meta' needs 'episode_id', a non-empty str")
    return f"episode {episode_id!r}"


def _check_meta(where: str, meta: dict) -> None:
    try:
        text = json.dumps(meta, sort_keys=True, allow_nan=False)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{where}: field 'meta' is not JSON-able ({e})") from None
    if json.loads(text) != meta:
        raise ValueError(f"{where}: field 'meta' changes in a JSON round trip (a tuple, or a key that is not a str?)")


def _strings(where: str, name: str, value, length: int | None = None) -> tuple[str, ...]:
    if isinstance(value, str) or not hasattr(value, "__iter__") or not all(isinstance(s, str) for s in value):
        raise ValueError(f"{where}: field {name!r} must be a sequence of str, got {str(value)[:80]}")
    items = tuple(str(s) for s in value)   # np.str_ too, as plain str
    if length is not None and len(items) != length:
        raise ValueError(f"{where}: field {name!r} has {len(items)} entries, expected {length} (one per frame)")
    return items


def _array(where: str, name: str, value, shape: tuple[int, ...] | None = None) -> np.ndarray:
    """`value` as a finite float64 array of `shape` (-1: any length; None: any shape)."""
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{where}: field {name!r} is not a numeric array ({type(value).__name__})") from None
    if shape is not None and (a.ndim != len(shape) or any(want not in (-1, n) for want, n in zip(shape, a.shape))):
        expected = "(" + ", ".join("n" if s == -1 else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"
        raise ValueError(f"{where}: field {name!r} has shape {a.shape}, expected {expected}")
    if not np.isfinite(a).all():
        raise ValueError(f"{where}: field {name!r} holds NaN or infinite values")
    return a


def _time(where: str, value) -> np.ndarray:
    t = _array(where, "time_s", value, (-1,))
    if len(t) == 0:
        raise ValueError(f"{where}: field 'time_s' is empty; an episode has at least one frame")
    if t[0] < 0:
        raise ValueError(f"{where}: field 'time_s' starts at {t[0]!r} s, before the episode's start")
    ns = _offsets_ns(t)
    late = [i for i in range(1, len(ns)) if ns[i] <= ns[i - 1]]
    if late:
        raise ValueError(f"{where}: field 'time_s' does not increase (by at least 1 ns) at frame {late[0]}: "
                         f"{t[late[0] - 1]!r} s then {t[late[0]]!r} s")
    return t


def _pose(where: str, name: str, value, frames: int) -> np.ndarray:
    a = _array(where, name, value, (frames, POSE_WIDTH))
    norm = np.linalg.norm(a[:, 3:], axis=1)
    bad = np.flatnonzero(np.abs(norm - 1) > UNIT_QUATERNION_TOLERANCE)
    if bad.size:
        raise ValueError(f"{where}: field {name!r} has a quaternion of norm {norm[bad[0]]:.6g} at frame {bad[0]}, "
                         "expected 1")
    return a


def _contacts(where: str, value, frames: int) -> tuple[np.ndarray, ...]:
    items = tuple(value) if hasattr(value, "__iter__") else ()
    if len(items) != frames:
        raise ValueError(f"{where}: field 'contacts' has {len(items)} entries, expected {frames} (one per frame)")
    return tuple(_frame_contacts(where, f"contacts[{i}]", c) for i, c in enumerate(items))


def _frame_contacts(where: str, name: str, value) -> np.ndarray:
    a = _array(where, name, value)
    a = _array(where, name, a.reshape(0, CONTACT_WIDTH) if a.size == 0 else a, (-1, CONTACT_WIDTH))
    link = a[:, 0]
    if not (np.all(link == np.round(link)) and np.all(link >= BASE_LINK)):
        raise ValueError(f"{where}: field {name!r} column 0 (hand link index) must hold integers >= {BASE_LINK}, "
                         f"got {link.tolist()}")
    return a


def _offsets_ns(time_s: np.ndarray) -> list[int]:
    # Python's round on floats: exact ints, no int64 overflow, the same result on every machine
    return [round(t * NS_PER_S) for t in time_s.tolist()]


# --------------------------------------------------------------------------------------------------- schemas

DRAFT = "https://json-schema.org/draft/2020-12/schema"


def _object(title: str | None, description: str, properties: dict) -> dict:
    head = {"title": title} if title else {}
    return {**head, "description": description, "type": "object", "properties": properties,
            "required": list(properties)}


def _document(title: str, description: str, properties: dict) -> dict:
    return {"$schema": DRAFT, **_object(title, description, properties)}


def _timestamp(description: str) -> dict:
    return _object("time", description, {
        "sec": {"type": "integer", "minimum": 0, "description": "Whole seconds of log time"},
        "nsec": {"type": "integer", "minimum": 0, "maximum": NS_PER_S - 1, "description": "Nanoseconds past sec"}})


def _vector3(description: str) -> dict:
    return _object("foxglove.Vector3", description,
                   {axis: {"type": "number", "description": f"{axis} component (m)"} for axis in "xyz"})


def _quaternion(description: str) -> dict:
    return _object("foxglove.Quaternion", description,
                   {axis: {"type": "number", "description": f"{axis} component"} for axis in "xyzw"})


def _numbers(description: str) -> dict:
    return {"type": "array", "items": {"type": "number"}, "description": description}


def _string(description: str) -> dict:
    return {"type": "string", "description": description}


FRAME_TRANSFORM = _document("foxglove.FrameTransform", "Pose of a child frame in its parent frame at one instant", {
    "timestamp": _timestamp("Log time of the frame"),
    "parent_frame_id": _string("The frame the transform is expressed in"),
    "child_frame_id": _string("The frame the transform places"),
    "translation": _vector3("Child frame origin in the parent frame"),
    "rotation": _quaternion("Child frame orientation in the parent frame")})

POSE_IN_FRAME = _document("foxglove.PoseInFrame", "A pose in a named reference frame at one instant", {
    "timestamp": _timestamp("Log time of the frame"),
    "frame_id": _string("The frame the pose is expressed in"),
    "pose": _object("foxglove.Pose", "Position and orientation", {
        "position": _vector3("Position in frame_id"),
        "orientation": _quaternion("Orientation in frame_id")})})

EPISODE = _document("graspline.Episode", "One executed grasp episode: what it is and how to read its frames", {
    "timestamp": _timestamp("Log time of the episode's start (time_s = 0)"),
    "index": {"type": "integer", "minimum": 0, "description": "Position of the episode in the file"},
    "frame_count": {"type": "integer", "minimum": 1, "description": "Number of frames on each per-frame channel"},
    "joint_names": {"type": "array", "items": {"type": "string"},
                    "description": "Joint order of /joints position, target and effort"},
    "has_reward": {"type": "boolean", "description": "Whether /reward holds one message per frame of the episode"},
    "meta": {"type": "object", "required": ["episode_id"], "description": "Episode metadata: episode_id, "
             "object_id, category, action, source, policy, success, ...",
             "properties": {"episode_id": _string("Unique within the pipeline run")}}})

JOINT_STATE = _document("graspline.JointState", "The hand's joints at one frame, in /episode joint_names order", {
    "timestamp": _timestamp("Log time of the frame"),
    "time_s": {"type": "number", "minimum": 0, "description": "Simulated seconds since the episode's start"},
    "position": _numbers("Joint positions (rad)"),
    "target": _numbers("Joint position targets (rad)"),
    "effort": _numbers("Applied joint torques (N m)")})

CONTACT = _object("graspline.Contact", "One contact point between the hand and the object", {
    "link": {"type": "integer", "minimum": BASE_LINK, "description": "Hand link index (PyBullet; -1 the base)"},
    "position": _vector3("Contact point in world (m)"),
    "normal_force": {"type": "number", "description": "Normal force (N)"}})

CONTACTS = _document("graspline.Contacts", "The hand-object contacts at one frame", {
    "timestamp": _timestamp("Log time of the frame"),
    "frame_id": _string("The frame the contact points are expressed in"),
    "contacts": {"type": "array", "items": CONTACT, "description": "Contacts, possibly none"}})

PHASE = _document("graspline.Phase", "The grasp script's phase at one frame", {
    "timestamp": _timestamp("Log time of the frame"),
    "phase": _string('Script phase: "approach", "close", "lift", ...')})

REWARD = _document("graspline.Reward", "A learned policy's reward at one frame", {
    "timestamp": _timestamp("Log time of the frame"),
    "reward": {"type": "number", "description": "Reward of the step that ends at this frame"}})

EPISODE_TOPIC, JOINTS_TOPIC, TF_TOPIC, OBJECT_POSE_TOPIC = "/episode", "/joints", "/tf", "/object/pose"
CONTACTS_TOPIC, PHASE_TOPIC, REWARD_TOPIC = "/contacts", "/phase", "/reward"
TOPICS: dict[str, dict] = {EPISODE_TOPIC: EPISODE, JOINTS_TOPIC: JOINT_STATE, TF_TOPIC: FRAME_TRANSFORM,
                           OBJECT_POSE_TOPIC: POSE_IN_FRAME, CONTACTS_TOPIC: CONTACTS, PHASE_TOPIC: PHASE,
                           REWARD_TOPIC: REWARD}
"""Each channel's schema; the schema's title is its MCAP schema name, which is how Foxglove knows its own."""


# -------------------------------------------------------------------------------------------------- messages

def _stamp(ns: int) -> dict:
    return {"sec": ns // NS_PER_S, "nsec": ns % NS_PER_S}


def _xyz(v: list[float]) -> dict:
    return {"x": v[0], "y": v[1], "z": v[2]}


def _xyzw(v: list[float]) -> dict:
    return {"x": v[0], "y": v[1], "z": v[2], "w": v[3]}


def _transform(stamp: dict, child: str, pose: list[float]) -> dict:
    return {"timestamp": stamp, "parent_frame_id": WORLD, "child_frame_id": child,
            "translation": _xyz(pose[:3]), "rotation": _xyzw(pose[3:])}


def _episode_message(episode: EpisodeRecord, index: int, start_ns: int) -> dict:
    return {"timestamp": _stamp(start_ns), "index": index, "frame_count": len(episode.time_s),
            "joint_names": list(episode.joint_names), "has_reward": episode.reward is not None, "meta": episode.meta}


def _frame_messages(episode: EpisodeRecord, i: int, stamp: dict):
    """(topic, message) of frame i."""
    obj = episode.object[i].tolist()
    yield JOINTS_TOPIC, {"timestamp": stamp, "time_s": float(episode.time_s[i]), "position": episode.q[i].tolist(),
                         "target": episode.target[i].tolist(), "effort": episode.effort[i].tolist()}
    yield TF_TOPIC, _transform(stamp, PALM, episode.wrist[i].tolist())
    yield TF_TOPIC, _transform(stamp, OBJECT, obj)
    yield OBJECT_POSE_TOPIC, {"timestamp": stamp, "frame_id": WORLD,
                              "pose": {"position": _xyz(obj[:3]), "orientation": _xyzw(obj[3:])}}
    yield CONTACTS_TOPIC, {"timestamp": stamp, "frame_id": WORLD, "contacts": [
        {"link": int(c[0]), "position": _xyz(c[1:4]), "normal_force": c[4]} for c in episode.contacts[i].tolist()]}
    yield PHASE_TOPIC, {"timestamp": stamp, "phase": episode.phase[i]}
    if episode.reward is not None:
        yield REWARD_TOPIC, {"timestamp": stamp, "reward": float(episode.reward[i])}


def _episode_messages(episode: EpisodeRecord, index: int, start_ns: int):
    """(topic, log time ns, message) of one episode, the /episode message first."""
    yield EPISODE_TOPIC, start_ns, _episode_message(episode, index, start_ns)
    for i, offset in enumerate(_offsets_ns(episode.time_s)):
        stamp = _stamp(start_ns + offset)
        for topic, message in _frame_messages(episode, i, stamp):
            yield topic, start_ns + offset, message


def _dump(message: dict) -> bytes:
    # sort_keys: the caller's dict order never changes the bytes; allow_nan=False: JSON has no NaN
    return json.dumps(message, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()


# ------------------------------------------------------------------------------------------------- write/read

def encode_rollouts(episodes: list[EpisodeRecord]) -> bytes:
    """The MCAP file of one shard's episodes, in their order; the same episodes give the same bytes."""
    _check_unique_ids(episodes)
    buffer = io.BytesIO()
    writer = Writer(buffer, compression=CompressionType.ZSTD, enable_data_crcs=True)
    writer.start(profile="", library=LIBRARY)
    with_reward = any(e.reward is not None for e in episodes)
    channels = {topic: _register(writer, topic, schema) for topic, schema in TOPICS.items()
                if topic != REWARD_TOPIC or with_reward}
    writer.add_metadata(FORMAT, {"version": FORMAT_VERSION, "episodes": str(len(episodes))})
    start_ns = 0
    for index, episode in enumerate(episodes):
        for topic, log_ns, message in _episode_messages(episode, index, start_ns):
            writer.add_message(channels[topic], log_time=log_ns, data=_dump(message), publish_time=log_ns)
        start_ns += _offsets_ns(episode.time_s)[-1] + GAP_NS
    writer.finish()
    return buffer.getvalue()


def _check_unique_ids(episodes: list[EpisodeRecord]) -> None:
    seen: set[str] = set()
    for episode in episodes:
        if not isinstance(episode, EpisodeRecord):
            raise TypeError(f"encode_rollouts takes EpisodeRecords, got {type(episode).__name__}")
        if episode.episode_id in seen:
            raise ValueError(f"episode {episode.episode_id!r}: field 'meta': episode_id appears twice in the shard")
        seen.add(episode.episode_id)


def _register(writer: Writer, topic: str, schema: dict) -> int:
    schema_id = writer.register_schema(schema["title"], SchemaEncoding.JSONSchema, json.dumps(schema).encode())
    return writer.register_channel(topic, MessageEncoding.JSON, schema_id)


def write_rollouts(path: Path | str, episodes: list[EpisodeRecord]) -> Path:
    """Write the episodes' MCAP file atomically: a reader sees the old file or the whole new one."""
    path = Path(path)
    data = encode_rollouts(episodes)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    _fsync_dir(path.parent)
    return path


def _fsync_dir(folder: Path) -> None:
    fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def read_rollouts(path: Path | str) -> list[EpisodeRecord]:
    """The episodes of a file that write_rollouts wrote; a RolloutFileError names the file and what is wrong."""
    return decode_rollouts(Path(path).read_bytes(), source=str(path))


def decode_rollouts(data: bytes, source: str = "<bytes>") -> list[EpisodeRecord]:
    """The episodes of an encode_rollouts file; `source` names it in errors."""
    contents = _read_records(data, source)
    _check_format(contents, source)
    tracks = {topic: _track(contents, topic, source) for topic in TOPICS}
    heads = tracks[EPISODE_TOPIC]
    if [head.get("index") for head in heads.messages] != list(range(len(heads.messages))):
        raise RolloutFileError(f"{source}: channel {EPISODE_TOPIC!r}: episode indices are not 0, 1, 2, ... in time")
    ends = heads.times[1:] + [2 ** 64]
    return [_episode(tracks, head, (start, end), source)
            for head, start, end in zip(heads.messages, heads.times, ends)]


# -------------------------------------------------------------------------------------------------- decoding

@dataclass(frozen=True)
class _Contents:
    schemas: dict[int, Schema]
    channels: dict[int, Channel]
    messages: list[Message]
    metadata: list[Metadata]


def _read_records(data: bytes, source: str) -> _Contents:
    schemas, channels, messages, metadata = {}, {}, [], []
    in_data = True   # the summary after DataEnd repeats schemas and channels, outside the data section's CRC
    try:
        for record in StreamReader(io.BytesIO(data), validate_crcs=True).records:
            in_data = in_data and not isinstance(record, DataEnd)
            if not in_data:
                continue   # read on all the same: the footer and end magic tell a truncated file
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Message):
                messages.append(record)
            elif isinstance(record, Metadata):
                metadata.append(record)
    # mcap's parsers raise whatever a damaged byte provokes: McapError, struct.error, zstd's, UnicodeError, ...
    except Exception as e:
        raise RolloutFileError(f"{source}: not a readable MCAP file ({type(e).__name__}: {e})") from None
    return _Contents(schemas, channels, messages, metadata)


def _check_format(contents: _Contents, source: str) -> None:
    marks = [m.metadata for m in contents.metadata if m.name == FORMAT]
    if not marks:
        raise RolloutFileError(f"{source}: an MCAP file, but not a graspline rollouts file "
                               f"(no {FORMAT!r} metadata record)")
    if marks[0].get("version") != FORMAT_VERSION:
        raise RolloutFileError(f"{source}: rollouts format version {marks[0].get('version')!r}, "
                               f"this reader reads {FORMAT_VERSION!r}")
    heads = sum(contents.channels[m.channel_id].topic == EPISODE_TOPIC for m in contents.messages
                if m.channel_id in contents.channels)
    if str(heads) != marks[0].get("episodes"):
        raise RolloutFileError(f"{source}: holds {heads} episodes, its {FORMAT!r} record says "
                               f"{marks[0].get('episodes')}")


@dataclass(frozen=True)
class _Track:
    """One channel's messages in log time order (file order among equal times)."""

    topic: str
    times: list[int]
    messages: list[dict]

    def window(self, span: tuple[int, int]) -> tuple[list[int], list[dict]]:
        """The log times and messages in [span[0], span[1])."""
        first, end = bisect_left(self.times, span[0]), bisect_left(self.times, span[1])
        return self.times[first:end], self.messages[first:end]


def _track(contents: _Contents, topic: str, source: str) -> _Track:
    ids = [c.id for c in contents.channels.values() if c.topic == topic]
    for channel_id in ids:
        _check_channel(contents, contents.channels[channel_id], TOPICS[topic]["title"], source)
    found = sorted((m for m in contents.messages if m.channel_id in ids), key=lambda m: m.log_time)
    return _Track(topic, [m.log_time for m in found], [_parse(m, topic, source) for m in found])


def _check_channel(contents: _Contents, channel: Channel, schema_name: str, source: str) -> None:
    schema = contents.schemas.get(channel.schema_id)
    got = (channel.message_encoding, schema and schema.encoding, schema and schema.name)
    want = (MessageEncoding.JSON, SchemaEncoding.JSONSchema, schema_name)
    if got != want:
        raise RolloutFileError(f"{source}: channel {channel.topic!r}: (message encoding, schema encoding, schema) "
                               f"is {got}, expected {want}")


def _parse(message: Message, topic: str, source: str) -> dict:
    try:
        value = json.loads(message.data)
    except ValueError as e:
        raise RolloutFileError(f"{source}: {_where(topic, message.log_time)}: not JSON ({e})") from None
    if not isinstance(value, dict):
        raise RolloutFileError(f"{source}: {_where(topic, message.log_time)}: a JSON {type(value).__name__}, "
                               "expected an object")
    return value


def _where(topic: str, log_ns: int) -> str:
    return f"channel {topic!r}, message at log time {log_ns} ns"


def _episode(tracks: dict[str, _Track], head: dict, span: tuple[int, int], source: str) -> EpisodeRecord:
    episode_id = head["meta"].get("episode_id") if isinstance(head.get("meta"), dict) else None
    where = f"{source}: episode {episode_id!r} (log time {span[0]} ns)"
    _check_head(head, where)
    frames = head["frame_count"]
    frame_ns, _ = tracks[JOINTS_TOPIC].window(span)

    def per_frame(topic, read, keep=lambda m: True):
        return _frame_values(tracks[topic], span, frames, frame_ns, where, read, keep)

    joints = per_frame(JOINTS_TOPIC, _joint_values)
    wrist = per_frame(TF_TOPIC, _transform_values, lambda m: m.get("child_frame_id") == PALM)
    obj = per_frame(OBJECT_POSE_TOPIC, _pose_values)
    phase = per_frame(PHASE_TOPIC, lambda m: m["phase"])
    contacts = per_frame(CONTACTS_TOPIC, _contact_values)
    reward = per_frame(REWARD_TOPIC, lambda m: float(m["reward"])) if head["has_reward"] else None
    shape = (frames, len(head["joint_names"]))
    try:
        return EpisodeRecord(
            meta=head["meta"], joint_names=tuple(head["joint_names"]), time_s=np.array([j[0] for j in joints]),
            q=np.array([j[1] for j in joints]).reshape(shape), target=np.array([j[2] for j in joints]).reshape(shape),
            effort=np.array([j[3] for j in joints]).reshape(shape), wrist=np.array(wrist), object=np.array(obj),
            phase=tuple(phase), contacts=tuple(contacts), reward=None if reward is None else np.array(reward))
    except ValueError as e:   # the record's own checks, or joint lists of the wrong length
        raise RolloutFileError(f"{where}: {e}") from None


def _check_head(head: dict, where: str) -> None:
    types = {"frame_count": int, "joint_names": list, "has_reward": bool, "meta": dict}
    wrong = [name for name, kind in types.items() if not isinstance(head.get(name), kind)]
    if wrong:
        raise RolloutFileError(f"{where}: channel {EPISODE_TOPIC!r}: field(s) {', '.join(wrong)} missing or not "
                               f"{', '.join(types[name].__name__ for name in wrong)}")


def _frame_values(track: _Track, span, frames: int, frame_ns: list[int], where: str, read, keep) -> list:
    """read(message) for each frame of an episode on one channel, checked: one message per frame, at the
    frames' log times (those of /joints)."""
    times, messages = track.window(span)
    found = [(log_ns, m) for log_ns, m in zip(times, messages) if keep(m)]
    if len(found) != frames:
        raise RolloutFileError(f"{where}: channel {track.topic!r} holds {len(found)} messages, expected {frames} "
                               "(the episode's frame_count)")
    if [log_ns for log_ns, _ in found] != frame_ns:
        raise RolloutFileError(f"{where}: channel {track.topic!r}: log times differ from those of {JOINTS_TOPIC!r}")
    values = []
    for log_ns, message in found:
        try:
            values.append(read(message))
        except (KeyError, TypeError, ValueError, IndexError) as e:
            problem = f"missing field {e}" if isinstance(e, KeyError) else f"{type(e).__name__}: {e}"
            raise RolloutFileError(f"{where}: {_where(track.topic, log_ns)}: {problem}") from None
    return values


def _joint_values(m: dict) -> tuple:
    return float(m["time_s"]), _floats(m["position"]), _floats(m["target"]), _floats(m["effort"])


def _floats(values) -> list[float]:
    if not isinstance(values, list):
        raise TypeError(f"expected a list of numbers, got {type(values).__name__}")
    return [float(v) for v in values]


def _vector(v: dict, axes: str) -> list[float]:
    return [float(v[axis]) for axis in axes]


def _transform_values(m: dict) -> list[float]:
    return _vector(m["translation"], "xyz") + _vector(m["rotation"], "xyzw")


def _pose_values(m: dict) -> list[float]:
    return _vector(m["pose"]["position"], "xyz") + _vector(m["pose"]["orientation"], "xyzw")


def _contact_values(m: dict) -> np.ndarray:
    rows = [[float(c["link"]), *_vector(c["position"], "xyz"), float(c["normal_force"])] for c in m["contacts"]]
    return np.array(rows, dtype=np.float64).reshape(len(rows), CONTACT_WIDTH)
