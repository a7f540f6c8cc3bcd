"""instructions: the template bank, the part an instruction names, the LLM backend's checks and
fallbacks, and the stage end to end on a small fake ingest + pseudo_label artifact."""
import json
import types
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from hoi.objects.categories import PART_AFFORDANCES
from hoi.text import encode
from pipeline.context import Context
from pipeline.progress import Logger
from schemas import ingest as ingest_layout
from schemas import instructions as layout
from schemas import pseudo_label as labels_layout
from schemas.outputs import arrow_schema
from schemas.taxonomy import ACTIONS, AFFORDANCES, HANDLE_GRASP, LIFT, NO_GRASP, NULL, SUPPORT, TWIST, WRAP_GRASP
from stages.instructions import llm, templates
from stages.instructions.params import InstructionsParams
from stages.instructions.run import Writer, run
from tests.stages.test_llm_client import ChatServer


def test_every_action_has_seven_seen_and_three_held_out_phrasings_and_the_banks_share_none():
    for label in templates.TEMPLATES:
        seen, held_out = set(templates.TEMPLATES[label]), set(templates.HELD_OUT[label])
        assert len(held_out) == 3 and not seen & held_out, AFFORDANCES[label]
        assert len(seen) >= (7 if label in ACTIONS else 5), AFFORDANCES[label]
        if label in ACTIONS:
            test_set, val_set = set(templates.HANDWRITTEN[label]), set(templates.HANDWRITTEN_VAL[label])
            assert len(test_set) == len(val_set) == 6 and not (test_set | val_set) & (seen | held_out)
            assert not test_set & val_set, AFFORDANCES[label]


def test_val_and_test_hand_written_sets_have_their_own_sentences_and_part_words():
    assert templates.bank("handwritten", "val").phrasings is templates.HANDWRITTEN_VAL
    assert templates.bank("handwritten", "test").phrasings is templates.HANDWRITTEN
    assert templates.bank("held_out", "val").phrasings is templates.HELD_OUT
    shared = [k for k, word in templates.VAL_PART_ALIASES.items() if word == templates.PART_ALIASES[k]]
    assert not shared
    val = templates.write(SUPPORT, "mug", "bottom", 6, np.random.default_rng(0), "handwritten", "val")
    test = templates.write(SUPPORT, "mug", "bottom", 6, np.random.default_rng(0), "handwritten", "test")
    assert not {w.text for w in val} & {w.text for w in test}
    assert any("underside" in w.text for w in val) and not any("underside" in w.text for w in test)


def test_every_bank_template_names_the_object_and_an_action_of_its_class_for_every_part():
    for category, parts in PART_AFFORDANCES.items():
        for part, affordances in parts.items():
            for label in affordances or (NULL,):
                for template in templates.TEMPLATES[label] + templates.HELD_OUT[label]:
                    for why in ("",) + templates.purposes(category, label, part):
                        text = templates.fill(template, category, part, why)
                        assert llm.check(text, label, category) == "", (text, AFFORDANCES[label])
                        assert "{" not in text and text[0].isupper() and text.endswith(".")


def test_hand_written_phrasings_fill_for_every_part_and_some_name_no_part():
    for category, parts in PART_AFFORDANCES.items():
        for part, affordances in parts.items():
            for label in affordances:
                for split in ("val", "test"):
                    bank = templates.bank("handwritten", split)
                    for template in bank.phrasings[label]:
                        for why in ("",) + templates.purposes(category, label, part):
                            text = templates.fill(template, category, part, why, bank.aliases)
                            assert "{" not in text and text[0].isupper() and text[-1] in ".?", text
    for label in ACTIONS:
        for bank in (templates.HANDWRITTEN[label], templates.HANDWRITTEN_VAL[label]):
            assert any(not templates.names_part(t) for t in bank), AFFORDANCES[label]
            assert any(t.endswith("?") for t in bank) and any("{alias}" in t for t in bank), AFFORDANCES[label]
    assert templates.fill("Lift it, holding the {alias}.", "pot", "lid-knob", "") == \
        "Lift it, holding the knob on the lid."
    written = templates.write(WRAP_GRASP, "mug", "body", 6, np.random.default_rng(0), "handwritten")
    assert {w.part for w in written} == {"body", ""}     # "Close your whole hand around it." names no part


def test_a_frame_turns_an_instruction_into_a_request_or_a_question():
    framed = {templates.frame("Grip the handle of the mug.", np.random.default_rng(k)) for k in range(40)}
    assert "Could you grip the handle of the mug?" in framed and "Please grip the handle of the mug." in framed
    assert len(framed) == len(templates.FRAMES)


def test_a_purpose_never_points_at_another_part():
    assert templates.purposes("pot", LIFT, "lid-knob") == ("to take the lid off",)
    assert all("lid" not in why for why in templates.purposes("pot", LIFT, "handle"))
    assert templates.purposes("mug", SUPPORT, "bottom") == ("to prevent spills",)


def test_templates_are_deterministic_for_a_seed_and_distinct_within_a_sample():
    a = templates.write(TWIST, "bottle", "cap", 5, np.random.default_rng(3))
    b = templates.write(TWIST, "bottle", "cap", 5, np.random.default_rng(3))
    assert a == b and len({w.text for w in a}) == 5 and {w.part for w in a} == {"cap"}
    assert any("cap" in w.text and "bottle" in w.text for w in a)
    assert not {w.text for w in a} & {w.text for w in templates.write(TWIST, "bottle", "cap", 3,
                                                                      np.random.default_rng(3), "held_out")}
    assert templates.fill("Grab the {obj}'s {part} firmly.", "scissors", "finger-loop", "") == \
        "Grab the scissors' finger loops firmly."


def fake_ctx(tmp_path, **params):
    return types.SimpleNamespace(params=InstructionsParams(**params), log=Logger("instructions"),
                                 rng=lambda *s: np.random.default_rng(abs(hash(s)) % 2**32), out=tmp_path)


MUG_PARTS = {"mug-0": [("body", (WRAP_GRASP,)), ("handle", (HANDLE_GRASP,)), ("bottom", (7,))]}


def test_named_part_is_the_target_part_or_one_that_affords_the_class(tmp_path):
    w = Writer(fake_ctx(tmp_path), MUG_PARTS)
    sample = {"object_id": "mug-0", "target_part": "handle"}
    rng = np.random.default_rng(0)
    assert w.part(sample, HANDLE_GRASP, rng) == "handle"
    assert w.part(sample, WRAP_GRASP, rng) == "body"          # a pseudo-label that disagrees with the grasp's part
    assert w.part(sample, NO_GRASP, rng) == ""
    assert w.part(sample, TWIST, rng) == "handle" and w.not_afforded == 1   # no part affords it: the touched one


def test_llm_replies_are_checked_and_failures_fall_back_to_templates(tmp_path, monkeypatch):
    monkeypatch.setenv("GRASPLINE_CACHE", str(tmp_path / "cache"))
    server = ChatServer()
    good = ["Grip the handle of the mug.", "Hold the mug by its handle.", "Grab the mug's handle."]
    server.script = [(0, 200, server.reply(json.dumps(good + ["Twist the mug.", "Grip the handle."]))),
                     (0, 200, server.reply("I cannot help with that.")),
                     (0, 500, {"error": "down"})]
    try:
        w = Writer(fake_ctx(tmp_path, llm_url=server.url, llm_model="qwen", per_sample=3, llm_retries=0), MUG_PARTS)
        first, backends = w.texts(HANDLE_GRASP, "mug", "handle", np.random.default_rng(0))
        assert sorted(w.text for w in first) == sorted(good) and backends == ["llm"] * 3
        assert w.fallbacks == {"wrong_action": 1, "no_object": 1}
        texts, backends = w.texts(WRAP_GRASP, "mug", "body", np.random.default_rng(0))   # prose reply
        assert backends == ["template"] * 3 and len({w.text for w in texts}) == 3 and w.fallbacks["malformed"] == 3
        texts, backends = w.texts(7, "mug", "bottom", np.random.default_rng(0))           # HTTP 500
        assert backends == ["template"] * 3 and w.fallbacks["http"] == 3
        again = Writer(fake_ctx(tmp_path, llm_url=server.url, llm_model="qwen", per_sample=3), MUG_PARTS)
        assert again.texts(HANDLE_GRASP, "mug", "handle", np.random.default_rng(0))[0] == first
        assert len(server.requests) == 3 and again.client.cache_hits == 1   # the rerun read the cache
    finally:
        server.close()


def test_hashing_embedding_is_deterministic_and_normalised():
    log = Logger("t")
    s1, t1, m1 = encode(["Grip the handle of the mug.", "Twist the cap."], "hashing", 8, 1, log)
    s2, t2, _ = encode(["Grip the handle of the mug.", "Twist the cap."], "hashing", 8, 2, log)
    assert np.array_equal(s1, s2) and np.array_equal(t1, t2)
    assert np.allclose(np.linalg.norm(s1, axis=1), 1, atol=1e-5)
    assert m1.sum(1).tolist() == [7, 4] and s1.shape == (2, layout.EMBEDDING_DIM)


def _table(rows, columns):
    return pa.Table.from_pylist(rows, schema=arrow_schema(columns))


def fake_upstream(root: Path):
    """An ingest artifact with two objects and four samples, and a pseudo_label artifact for them."""
    ingest, labels = root / "ingest", root / "pseudo_label"
    (ingest / "objects").mkdir(parents=True)
    (ingest / "samples").mkdir()
    (labels / "labels").mkdir(parents=True)
    objects = [
        {"object_id": "mug-l000", "category": "mug", "pool": "labelled", "split": "train", "params_json": "{}",
         "part_names_json": '["body", "handle", "bottom"]', "part_affordances_json": "[[5], [1], [7]]", "mesh": "",
         "row": 0},
        {"object_id": "bottle-u000", "category": "bottle", "pool": "unlabelled", "split": "test", "params_json": "{}",
         "part_names_json": '["body", "cap"]', "part_affordances_json": "[[5], [6]]", "mesh": "", "row": 1}]
    pq.write_table(_table(objects, ingest_layout.OBJECT_COLUMNS), ingest / ingest_layout.OBJECTS_TABLE)
    base = {"hand_model": "shadowhand", "hand_pose_json": "{}", "shard": 0, "row": 0, "sim_displacement_cm": 0.0,
            "penetration_volume_cm3": 0.0, "contact": True, "held_6dir": True}
    samples = [
        {**base, "sample_id": "mug-l000-000", "object_id": "mug-l000", "category": "mug", "pool": "labelled",
         "split": "train", "label": HANDLE_GRASP, "target_part": "handle"},
        {**base, "sample_id": "mug-l000-001", "object_id": "mug-l000", "category": "mug", "pool": "labelled",
         "split": "train", "label": NO_GRASP, "target_part": ""},
        {**base, "sample_id": "bottle-u000-000", "object_id": "bottle-u000", "category": "bottle", "pool": "unlabelled",
         "split": "test", "label": -1, "target_part": "cap"},
        {**base, "sample_id": "bottle-u000-001", "object_id": "bottle-u000", "category": "bottle", "pool": "unlabelled",
         "split": "test", "label": -1, "target_part": "body"}]
    pq.write_table(_table(samples, ingest_layout.SAMPLE_COLUMNS), ingest / ingest_layout.SAMPLES_TABLE)
    verdicts = [
        {"sample_id": "mug-l000-000", "label": HANDLE_GRASP, "status": "labelled", "confidence": 1.0, "round": 0},
        {"sample_id": "mug-l000-001", "label": NO_GRASP, "status": "labelled", "confidence": 1.0, "round": 0},
        {"sample_id": "bottle-u000-000", "label": TWIST, "status": "pseudo", "confidence": 0.99, "round": 1},
        {"sample_id": "bottle-u000-001", "label": -1, "status": "unresolved", "confidence": 0.4, "round": -1}]
    pq.write_table(_table(verdicts, labels_layout.LABEL_COLUMNS), labels / labels_layout.LABELS_TABLE)
    return {"ingest": types.SimpleNamespace(path=ingest), "pseudo_label": types.SimpleNamespace(path=labels)}


def run_stage(tmp_path, upstream, **params):
    out = tmp_path / "out"
    out.mkdir(parents=True)
    ctx = Context("instructions", "k", InstructionsParams(encoder="hashing", **params), 0, out, upstream, {}, None,
                  Logger("instructions"))
    run(ctx)
    return out, ctx


def test_stage_writes_instructions_for_classed_samples_only_with_their_embeddings(tmp_path):
    out, ctx = run_stage(tmp_path, fake_upstream(tmp_path), per_sample=3)
    rows = layout.read_instructions(out)
    classed = ("mug-l000-000", "mug-l000-001", "bottle-u000-000")
    # a test sample gets 3 held-out and 3 hand-written instructions besides its 3 seen ones
    per_sample = {"mug-l000-000": 3, "mug-l000-001": 3, "bottle-u000-000": 9}
    assert [r["instruction_id"] for r in rows] == [f"{s}/{k}" for s in classed for k in range(per_sample[s])]
    assert {r["sample_id"]: r["label"] for r in rows}["bottle-u000-000"] == TWIST       # the pseudo-label
    bottle = [r for r in rows if r["sample_id"] == "bottle-u000-000"]
    assert [r["phrasing"] for r in bottle] == ["seen"] * 3 + ["held_out"] * 3 + ["handwritten"] * 3
    assert {r["part"] for r in bottle} <= {"cap", ""} and {r["part"] for r in bottle[:6]} == {"cap"}
    assert {r["phrasing"] for r in rows if r["split"] == "train"} == {"seen"}
    assert all(r["backend"] == "template" for r in rows)
    sentence, tokens, mask = layout.read_embeddings(out)
    texts = pq.read_table(out / layout.TEXTS_TABLE)["text"].to_pylist()
    assert len(texts) == len(sentence) == len(tokens) == len(mask) == len({r["text"] for r in rows})
    assert all(texts[r["text_row"]] == r["text"] for r in rows)
    assert tokens.shape[1:] == (InstructionsParams().max_tokens, layout.EMBEDDING_DIM) and tokens.dtype == np.float16
    assert ctx.metrics["samples_with_class"] == 3 and ctx.metrics["samples_without_class"] == 1
    assert ctx.metrics["instructions"] == 15 and ctx.metrics["instructions_handwritten"] == 3


def test_composed_instructions_never_repeat_a_held_out_or_hand_written_phrasing():
    rng = np.random.default_rng(0)
    for category, parts in PART_AFFORDANCES.items():
        for part, affordances in parts.items():
            for label in affordances:
                evaluated = {templates.fill(t, category, part, why) for t in
                             templates.HELD_OUT[label] + templates.HANDWRITTEN[label] + templates.HANDWRITTEN_VAL[label]
                             for why in ("",) + templates.purposes(category, label, part)}
                composed = [templates.compose(label, category, part, rng) for _ in range(30)]
                assert not {w.text for w in composed} & evaluated
                assert all(w.part == part and llm.check(w.text, label, category) == "" for w in composed), composed
                partless = [templates.compose(label, category, part, rng, partless=True) for _ in range(30)]
                assert not {w.text for w in partless} & evaluated
                assert all(w.part == "" and templates.names_action(w.text, label) for w in partless), partless
                assert not any(templates.part_name(part) in w.text.replace(templates.object_name(category), "")
                               for w in partless), partless


def test_frames_and_composition_touch_only_training_instructions(tmp_path):
    up = fake_upstream(tmp_path / "up")
    plain, _ = run_stage(tmp_path / "plain", up, frame_rate=0.0, compose_rate=0.0, partless_rate=0.0)
    composed, ctx = run_stage(tmp_path / "composed", up, frame_rate=0.0, compose_rate=1.0, partless_rate=0.0)
    train = [(a, b) for a, b in zip(layout.read_instructions(plain), layout.read_instructions(composed))
             if a["split"] == "train"]
    assert all((a["text"] != b["text"]) == (a["label"] in ACTIONS) for a, b in train)   # No-grasp is not composed
    assert ctx.metrics["instructions_train_composed"] == 3
    partless, ctx = run_stage(tmp_path / "partless", up, frame_rate=0.0, partless_rate=1.0)
    train = [r for r in layout.read_instructions(partless) if r["split"] == "train" and r["label"] in ACTIONS]
    assert all(r["part"] == "" for r in train) and ctx.metrics["instructions_train_partless"] == len(train) == 3
    framed, ctx = run_stage(tmp_path / "framed", up, frame_rate=1.0, compose_rate=0.0, partless_rate=0.0)
    before, after = layout.read_instructions(plain), layout.read_instructions(framed)
    train = [(a["text"], b["text"]) for a, b in zip(before, after) if a["split"] == "train"]
    assert all(b.lower().rstrip("?.").endswith(a.lower().rstrip(".")) and a != b for a, b in train)
    assert ctx.metrics["instructions_train_framed"] == len(train) == 6
    keep = ("instruction_id", "text", "part", "phrasing")   # text_row follows the sorted texts
    assert [[a[k] for k in keep] for a in before if a["split"] != "train"] == \
        [[b[k] for k in keep] for b in after if b["split"] != "train"]


def test_stage_is_deterministic(tmp_path):
    up = fake_upstream(tmp_path / "up")
    a, _ = run_stage(tmp_path / "a", up)
    b, _ = run_stage(tmp_path / "b", up)
    for rel in (layout.INSTRUCTIONS_TABLE, layout.SENTENCE_EMBEDDINGS, layout.TOKEN_EMBEDDINGS):
        assert (a / rel).read_bytes() == (b / rel).read_bytes()


def test_a_labels_table_missing_a_sample_is_a_clear_error(tmp_path):
    up = fake_upstream(tmp_path)
    path = up["pseudo_label"].path / labels_layout.LABELS_TABLE
    table = pq.read_table(path)
    pq.write_table(table.slice(0, 2), path)
    with pytest.raises(ValueError, match=r"labels table lacks 2 ingest samples, e.g. 'bottle-u000-000'"):
        run_stage(tmp_path, up)
