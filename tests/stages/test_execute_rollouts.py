"""execute rollouts: episodes survive the MCAP file exactly and byte-identically, lie back to back on its
timeline, use schemas that are JSON Schema documents with Foxglove's field names, and a bad file or a bad
record is named."""
import io
import json

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from schemas.errors import GrasplineError
from stages.execute import rollouts
from stages.execute.rollouts import EpisodeRecord, RolloutFileError, decode_rollouts, encode_rollouts

JOINTS = ("WRJ1", "FFJ3", "THJ5")


def unit_quaternions(rng, frames):
    q = rng.normal(size=(frames, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def episode(episode_id="mug-use-000", frames=6, contact_counts=(0, 2, 0, 3, 1, 0), with_reward=False, seed=0,
            **changes):
    rng = np.random.default_rng(seed)
    fields = dict(
        meta={"episode_id": episode_id, "object_id": "mug", "category": "mug", "action": "use", "source": "oakink",
              "policy": "scripted", "success": True, "lift_height_m": 0.1 + 0.2},
        joint_names=JOINTS, time_s=np.arange(frames) / 240.0,
        q=rng.normal(size=(frames, 3)), target=rng.normal(size=(frames, 3)), effort=rng.normal(size=(frames, 3)),
        wrist=np.hstack([rng.normal(size=(frames, 3)), unit_quaternions(rng, frames)]),
        object=np.hstack([rng.normal(size=(frames, 3)), unit_quaternions(rng, frames)]),
        phase=tuple(("approach", "close", "lift")[i * 3 // frames] for i in range(frames)),
        contacts=tuple(np.hstack([rng.integers(-1, 20, (n, 1)), rng.normal(size=(n, 3)), rng.uniform(0, 9, (n, 1))])
                       for n in contact_counts),
        reward=rng.normal(size=frames) if with_reward else None)
    return EpisodeRecord(**{**fields, **changes})


def shard():
    tricky = episode("mug-use-001", seed=1, q=np.array([[0.0, -0.0, 5e-324], [1e308, 0.1 + 0.2, -1 / 3]] * 3))
    return [episode(), tricky, episode("mug-use-002", frames=4, contact_counts=(0, 0, 0, 0), with_reward=True, seed=2)]


def messages(data: bytes):
    """(topic, schema, channel, log time, message) of every message, in log time order."""
    reader = make_reader(io.BytesIO(data))
    return [(c.topic, s, c, m.log_time, json.loads(m.data)) for s, c, m in reader.iter_messages()]


def test_round_trip_is_exact_field_by_field():
    episodes = shard()
    back = decode_rollouts(encode_rollouts(episodes))
    assert back == episodes
    for mine, theirs in zip(episodes, back):
        for name in rollouts.ARRAY_FIELDS:
            a, b = getattr(mine, name), getattr(theirs, name)
            assert b.dtype == np.float64 and np.array_equal(a, b) and np.signbit(a).tolist() == np.signbit(b).tolist()
        assert [c.shape for c in theirs.contacts] == [c.shape for c in mine.contacts]
        assert all(np.array_equal(a, b) for a, b in zip(mine.contacts, theirs.contacts))
        assert theirs.meta == mine.meta and theirs.phase == mine.phase and theirs.joint_names == JOINTS
    assert back[0].reward is None and back[1].reward is None
    assert np.array_equal(back[2].reward, episodes[2].reward)
    assert all(c.shape == (0, 5) for c in back[2].contacts)


def test_same_episodes_give_identical_bytes_whatever_the_meta_key_order(tmp_path):
    data = encode_rollouts(shard())
    reordered = [EpisodeRecord(**{**e.__dict__, "meta": dict(reversed(e.meta.items()))}) for e in shard()]
    assert encode_rollouts(shard()) == data == encode_rollouts(reordered)
    assert rollouts.write_rollouts(tmp_path / "shard-000.mcap", shard()).read_bytes() == data
    assert rollouts.read_rollouts(tmp_path / "shard-000.mcap") == shard()
    assert [p.name for p in tmp_path.iterdir()] == ["shard-000.mcap"]   # no temp file left behind


def test_episodes_lie_back_to_back_with_a_one_second_gap_and_foxglove_timestamps():
    episodes = shard()
    found = messages(encode_rollouts(episodes))
    starts = [t for topic, _, _, t, _ in found if topic == "/episode"]
    frame_times = [[t for topic, _, _, t, _ in found if topic == "/joints" and start <= t < end]
                   for start, end in zip(starts, starts[1:] + [2 ** 64])]
    assert starts[0] == 0
    for k, e in enumerate(episodes):
        assert frame_times[k] == [starts[k] + round(t * 1e9) for t in e.time_s]
        if k:
            assert starts[k] == frame_times[k - 1][-1] + 1_000_000_000
    for _, _, _, log_ns, message in found:
        assert message["timestamp"] == {"sec": log_ns // 10 ** 9, "nsec": log_ns % 10 ** 9}
    tf = [(t, m["parent_frame_id"], m["child_frame_id"]) for topic, _, _, t, m in found if topic == "/tf"]
    assert sorted(tf) == sorted((t, "world", child) for ts in frame_times for t in ts for child in ("palm", "object"))
    heads = [m for topic, _, _, _, m in found if topic == "/episode"]
    assert [h["meta"] for h in heads] == [e.meta for e in episodes]
    assert heads[0]["joint_names"] == list(JOINTS) and [h["has_reward"] for h in heads] == [False, False, True]
    assert sum(topic == "/reward" for topic, *_ in found) == len(episodes[2].time_s)


def test_schemas_are_json_schema_documents_with_foxglove_field_names():
    jsonschema = pytest.importorskip("jsonschema")
    found = messages(encode_rollouts(shard()))
    by_topic = {}
    for topic, schema, channel, _, message in found:
        by_topic.setdefault(topic, (schema, channel, []))[2].append(message)
    assert set(by_topic) == set(rollouts.TOPICS)
    for schema, channel, sent in by_topic.values():
        assert (schema.encoding, channel.message_encoding) == ("jsonschema", "json")
        document = json.loads(schema.data)
        jsonschema.Draft202012Validator.check_schema(document)
        assert document["title"] == schema.name and document["description"]
        validator = jsonschema.Draft202012Validator(document)
        for message in sent:
            validator.validate(message)
    transform, pose = json.loads(by_topic["/tf"][0].data), json.loads(by_topic["/object/pose"][0].data)
    assert by_topic["/tf"][0].name == "foxglove.FrameTransform" and by_topic["/object/pose"][0].name == (
        "foxglove.PoseInFrame")
    assert set(transform["properties"]) == {"timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"}
    assert set(transform["properties"]["timestamp"]["properties"]) == {"sec", "nsec"}
    assert set(transform["properties"]["translation"]["properties"]) == set("xyz")
    assert set(transform["properties"]["rotation"]["properties"]) == set("xyzw")
    assert set(pose["properties"]) == {"timestamp", "frame_id", "pose"}
    assert set(pose["properties"]["pose"]["properties"]) == {"position", "orientation"}
    first_tf = by_topic["/tf"][2][0]
    assert set(first_tf["translation"]) == set("xyz") and set(first_tf["rotation"]) == set("xyzw")


def foreign_mcap() -> bytes:
    buffer = io.BytesIO()
    writer = Writer(buffer)
    writer.start()
    schema = writer.register_schema("x.Y", "jsonschema", b'{"type": "object"}')
    writer.add_message(writer.register_channel("/y", "json", schema), log_time=0, data=b"{}", publish_time=0)
    writer.finish()
    return buffer.getvalue()


@pytest.mark.parametrize("content, problem", [
    (b"PK\x03\x04 a zip file, not an MCAP one", "not a readable MCAP file"),
    (b"", "not a readable MCAP file"),
    (encode_rollouts(shard())[:-300], "not a readable MCAP file"),
    (foreign_mcap(), "not a graspline rollouts file"),
])
def test_foreign_or_truncated_file_is_refused_naming_it(tmp_path, content, problem):
    path = tmp_path / "shard-007.mcap"
    path.write_bytes(content)
    with pytest.raises(RolloutFileError, match=problem) as caught:
        rollouts.read_rollouts(path)
    assert str(caught.value).startswith(f"{path}: ") and isinstance(caught.value, GrasplineError)


def test_a_malformed_message_is_named_by_file_channel_and_field(tmp_path, monkeypatch):
    frame_messages = rollouts._frame_messages

    def without_effort_at_frame_2(ep, i, stamp):
        for topic, message in frame_messages(ep, i, stamp):
            yield topic, {k: v for k, v in message.items() if not (topic == "/joints" and i == 2 and k == "effort")}

    monkeypatch.setattr(rollouts, "_frame_messages", without_effort_at_frame_2)
    path = rollouts.write_rollouts(tmp_path / "shard.mcap", [episode()])
    expected = r"shard\.mcap: episode 'mug-use-000'.*'/joints'.*missing field 'effort'"
    with pytest.raises(RolloutFileError, match=expected):
        rollouts.read_rollouts(path)


def test_a_frame_missing_from_a_channel_is_named(tmp_path, monkeypatch):
    frame_messages = rollouts._frame_messages

    def no_phase_at_frame_4(ep, i, stamp):
        yield from ((t, m) for t, m in frame_messages(ep, i, stamp) if not (t == "/phase" and i == 4))

    monkeypatch.setattr(rollouts, "_frame_messages", no_phase_at_frame_4)
    path = rollouts.write_rollouts(tmp_path / "shard.mcap", [episode()])
    with pytest.raises(RolloutFileError, match="channel '/phase' holds 5 messages, expected 6"):
        rollouts.read_rollouts(path)


NAN_EFFORT = np.full((6, 3), np.nan)


@pytest.mark.parametrize("changes, field, problem", [
    ({"q": np.zeros((6, 4))}, "q", r"shape \(6, 4\), expected \(6, 3\)"),
    ({"target": np.zeros(6)}, "target", "shape"),
    ({"wrist": np.zeros((6, 6))}, "wrist", "shape"),
    ({"object": np.zeros((6, 7))}, "object", "quaternion of norm 0"),
    ({"effort": NAN_EFFORT}, "effort", "NaN or infinite"),
    ({"time_s": np.array([0, 1, 2, 2, 3, 4]) / 10}, "time_s", "does not increase .* at frame 3"),
    ({"time_s": np.array([0, 1, 2, np.inf, 4, 5])}, "time_s", "NaN or infinite"),
    ({"time_s": np.arange(6) - 1.0}, "time_s", "before the episode's start"),
    ({"phase": ("approach",) * 5}, "phase", "5 entries, expected 6"),
    ({"contacts": (np.zeros((2, 4)),) + (np.zeros((0, 5)),) * 5}, r"contacts\[0\]", "shape"),
    ({"contacts": (np.full((1, 5), 0.5),) + (np.zeros((0, 5)),) * 5}, r"contacts\[0\]", "hand link index"),
    ({"contacts": (np.zeros((0, 5)),) * 4}, "contacts", "4 entries"),
    ({"reward": np.zeros(5)}, "reward", "shape"),
    ({"joint_names": ("a", "a", "b")}, "joint_names", "repeats"),
    ({"meta": {"episode_id": "mug-use-000", "grasp": (1, 2)}}, "meta", "JSON round trip"),
])
def test_bad_fields_are_refused_naming_episode_and_field(changes, field, problem):
    with pytest.raises(ValueError, match=f"episode 'mug-use-000': field '{field}'.*{problem}"):
        episode(**changes)


def test_an_episode_without_id_and_repeated_ids_are_refused():
    with pytest.raises(ValueError, match="'episode_id'"):
        episode(meta={"object_id": "mug"})
    with pytest.raises(ValueError, match="episode 'mug-use-000'.*appears twice"):
        encode_rollouts([episode(), episode(seed=3)])


def test_empty_contact_lists_become_empty_arrays():
    e = episode(contact_counts=(0,) * 6)
    e2 = episode(contacts=([],) * 6)
    assert e == e2 and all(c.shape == (0, 5) for c in e2.contacts)
