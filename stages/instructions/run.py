"""instructions: write instructions for every classed sample (templates or an LLM), embed them, save."""
from __future__ import annotations

import json
import time
from collections import Counter

import numpy as np

from hoi.text import encode
from schemas import ingest as ingest_layout
from schemas import instructions as layout
from schemas.outputs import arrow_schema
from schemas.pseudo_label import read_labels
from schemas.taxonomy import AFFORDANCES, NO_GRASP, NULL
from stages.instructions import llm, templates


def run(ctx):
    p = ctx.params
    samples, parts_of = read_ingest(ctx.upstream["ingest"].path)
    labels = read_class_labels(ctx, samples)
    classed = [s for s in samples if labels[s["sample_id"]] >= 0]
    ctx.log(f"{len(classed)} of {len(samples)} samples have a class; backend "
            f"{'llm ' + p.llm_model + ' at ' + p.llm_url if p.llm_url else 'templates'}")
    writer = Writer(ctx, parts_of)
    rows = []
    for s in classed:
        rows += writer.instructions(s, labels[s["sample_id"]])
    texts = sorted({r["text"] for r in rows})
    text_row = {t: i for i, t in enumerate(texts)}
    for r in rows:
        r["text_row"] = text_row[r["text"]]
    t0 = time.perf_counter()
    sentence, tokens, mask = encode(texts, p.encoder, p.max_tokens, p.batch_size, ctx.log)
    embed_s = time.perf_counter() - t0
    write(ctx, rows, texts, sentence, tokens, mask)
    ctx.metrics.update(metrics(rows, texts, mask, samples, classed, writer))
    ctx.timings.update(embed_seconds=embed_s, embed_sentences_per_s=len(texts) / max(embed_s, 1e-9))
    ctx.log(f"{len(rows)} instructions ({len(texts)} distinct) for {len(classed)} samples; "
            f"embedded with {p.encoder} in {embed_s:.1f} s")


def read_ingest(path) -> tuple[list[dict], dict[str, list[tuple[str, tuple[int, ...]]]]]:
    """Samples, and per object its parts as (name, affordances) in part-index order."""
    import pyarrow.parquet as pq

    samples = pq.read_table(path / ingest_layout.SAMPLES_TABLE).to_pylist()
    parts_of = {}
    for o in pq.read_table(path / ingest_layout.OBJECTS_TABLE).to_pylist():
        names, affordances = json.loads(o["part_names_json"]), json.loads(o["part_affordances_json"])
        if len(names) != len(affordances):
            raise ValueError(f"{path / ingest_layout.OBJECTS_TABLE}: object {o['object_id']}: "
                             f"{len(names)} part names but {len(affordances)} part affordance lists")
        parts_of[o["object_id"]] = [(n, tuple(a)) for n, a in zip(names, affordances)]
    for s in samples:
        if s["object_id"] not in parts_of:
            raise ValueError(f"{path / ingest_layout.SAMPLES_TABLE}: sample {s['sample_id']}: field 'object_id' "
                             f"= {s['object_id']!r} is not in objects.parquet")
    return samples, parts_of


def read_class_labels(ctx, samples: list[dict]) -> dict[str, int]:
    """{sample_id: class} from pseudo_label (UNLABELLED where unresolved)."""
    path = ctx.upstream["pseudo_label"].path
    labels = read_labels(path)
    missing = [s["sample_id"] for s in samples if s["sample_id"] not in labels]
    if missing:
        raise ValueError(f"{path}: labels table lacks {len(missing)} ingest samples, e.g. {missing[0]!r}")
    out = {}
    for sid, (label, _) in labels.items():
        if not -1 <= label < len(AFFORDANCES):
            raise ValueError(f"{path}: sample {sid!r}: field 'label' = {label} is not a class id or -1")
        out[sid] = int(label)
    return out


class Writer:
    """Instructions for one sample at a time; counts what the LLM backend did."""

    def __init__(self, ctx, parts_of):
        self.ctx, self.p, self.parts_of = ctx, ctx.params, parts_of
        self.client = None
        if self.p.llm_url:
            from hoi.cache import cache_dir

            self.client = llm.ChatClient(self.p.llm_url, self.p.llm_model, cache_dir("llm"), self.p.llm_timeout_s,
                                         self.p.llm_retries, log=ctx.log)
        self.replies: dict[str, list[str] | str] = {}   # prompt -> valid candidates, or the failure reason
        self.fallbacks = Counter()
        self.not_afforded = 0
        self.framed = 0
        self.composed = 0
        self.partless = 0

    def instructions(self, s: dict, label: int) -> list[dict]:
        """The sample's seen-bank instructions (train-split ones framed at frame_rate), then on val/test
        its held-out ones and its hand-written ones (val's from its own bank: templates.bank)."""
        rng = self.ctx.rng("sample", s["sample_id"])
        part = self.part(s, label, rng)
        written, backends = self.texts(label, s["category"], part, rng)
        phrasings = ["seen"] * len(written)
        if s["split"] == "train":
            written = self.composed_some(written, label, s["category"], part, self.ctx.rng("compose", s["sample_id"]))
            written = self.framed_some(written, self.ctx.rng("frame", s["sample_id"]))
        for phrasing, n, splits in (("held_out", self.p.held_out_per_sample, ("val", "test")),
                                    ("handwritten", self.p.handwritten_per_sample, ("val", "test"))):
            if s["split"] in splits and label in templates.BANKS[phrasing]:
                more = templates.write(label, s["category"], part, n, self.ctx.rng(phrasing, s["sample_id"]), phrasing,
                                       s["split"])
                written, backends, phrasings = written + more, backends + ["template"] * n, phrasings + [phrasing] * n
        return [{"instruction_id": f"{s['sample_id']}/{k}", "sample_id": s["sample_id"], "object_id": s["object_id"],
                 "category": s["category"], "split": s["split"], "label": label, "part": w.part, "text": w.text,
                 "backend": backend, "phrasing": phrasing}
                for k, (w, backend, phrasing) in enumerate(zip(written, backends, phrasings))]

    def composed_some(self, written: list[templates.Written], label: int, category: str, part: str,
                      rng) -> list[templates.Written]:
        if label not in templates.VERB_PHRASES or self.p.compose_rate + self.p.partless_rate <= 0:
            return written
        out = []
        for w in written:
            draw = rng.random()
            partless = draw < self.p.partless_rate
            composed = draw < self.p.partless_rate + self.p.compose_rate
            out.append(templates.compose(label, category, part, rng, partless) if composed else w)
            self.composed += composed and not partless
            self.partless += partless
        return out

    def framed_some(self, written: list[templates.Written], rng) -> list[templates.Written]:
        out = []
        for w in written:
            framed = self.p.frame_rate > 0 and rng.random() < self.p.frame_rate
            out.append(templates.Written(templates.frame(w.text, rng), w.part) if framed else w)
            self.framed += framed
        return out

    def part(self, s: dict, label: int, rng) -> str:
        """The sample's target part when it affords `label`, else a part of the object that does."""
        if label == NO_GRASP:
            return ""
        parts = self.parts_of[s["object_id"]]
        affording = [n for n, a in parts if (not a if label == NULL else label in a)]
        targets = [t for t in s["target_part"].split("+") if t]
        chosen = [t for t in targets if t in affording] or affording
        if not chosen:  # a pseudo-label no part of this object affords: name the part that was touched
            self.not_afforded += 1
            chosen = targets or [parts[0][0]]
        return chosen[int(rng.integers(len(chosen)))]

    def texts(self, label: int, category: str, part: str, rng) -> tuple[list[templates.Written], list[str]]:
        n = self.p.per_sample
        if self.client is None:
            return templates.write(label, category, part, n, rng), ["template"] * n
        candidates = self.llm_candidates(label, category, part)
        picked = ([templates.Written(candidates[int(i)], part) for i in rng.permutation(len(candidates))[:n]]
                  if isinstance(candidates, list) else [])
        from_llm = len(picked)
        if from_llm < n:
            reason = candidates if isinstance(candidates, str) else "too_few_valid"
            self.fallbacks[reason] += n - from_llm
            taken = {w.text for w in picked}
            filler = [w for w in templates.write(label, category, part, len(templates.TEMPLATES[label]), rng)
                      if w.text not in taken]
            picked += filler[:n - from_llm]
        return picked, ["llm"] * from_llm + ["template"] * (n - from_llm)

    def llm_candidates(self, label: int, category: str, part: str) -> list[str] | str:
        """The checked instructions the LLM gave for this prompt, or why there are none."""
        text = llm.prompt(label, category, part, self.p.llm_candidates)
        if text in self.replies:
            return self.replies[text]
        try:
            items = llm.parse_reply(self.client.complete(text))
        except llm.LLMError as e:
            self.ctx.log(f"LLM: {AFFORDANCES[label]} {category}/{part or '-'}: {e}; using templates")
            self.replies[text] = e.reason
            return e.reason
        if items is None:
            self.ctx.log(f"LLM: {AFFORDANCES[label]} {category}/{part or '-'}: reply is not a JSON list of strings; "
                         f"using templates")
            self.replies[text] = "malformed"
            return "malformed"
        valid = []
        for item in dict.fromkeys(items):
            why = llm.check(item, label, category)
            if why:
                self.fallbacks[why] += 1
                self.ctx.log(f"LLM: {AFFORDANCES[label]} {category}: rejected {item!r} ({why})")
            else:
                valid.append(item)
        self.replies[text] = valid
        return valid


def write(ctx, rows, texts, sentence, tokens, mask) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    for rel in (layout.INSTRUCTIONS_TABLE, layout.TEXTS_TABLE, layout.SENTENCE_EMBEDDINGS):
        (ctx.out / rel).parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.Table.from_pylist(rows, schema=arrow_schema(layout.INSTRUCTION_COLUMNS)),
                   ctx.out / layout.INSTRUCTIONS_TABLE)
    pq.write_table(pa.Table.from_pylist([{"text": t, "n_tokens": int(m.sum())} for t, m in zip(texts, mask)],
                                        schema=arrow_schema(layout.TEXT_COLUMNS)), ctx.out / layout.TEXTS_TABLE)
    np.save(ctx.out / layout.SENTENCE_EMBEDDINGS, sentence)
    np.save(ctx.out / layout.TOKEN_EMBEDDINGS, tokens)
    np.save(ctx.out / layout.TOKEN_MASK, mask)


def metrics(rows, texts, mask, samples, classed, writer) -> dict[str, float]:
    m = {"samples": len(samples), "samples_with_class": len(classed),
         "samples_without_class": len(samples) - len(classed),
         "instructions": len(rows), "distinct_texts": len(texts),
         "tokens_per_text_max": int(mask.sum(1).max(initial=0)),
         "instructions_class_not_afforded_by_object": writer.not_afforded}
    for label in sorted({r["label"] for r in rows}):
        mine = [r for r in rows if r["label"] == label]
        m[f"instructions_{AFFORDANCES[label]}"] = len(mine)
        m[f"distinct_texts_{AFFORDANCES[label]}"] = len({r["text"] for r in mine})
    for phrasing in templates.PHRASINGS:
        m[f"instructions_{phrasing}"] = sum(r["phrasing"] == phrasing for r in rows)
    m["instructions_train_framed"] = writer.framed
    m["instructions_train_composed"] = writer.composed
    m["instructions_train_partless"] = writer.partless
    m["instructions_llm"] = sum(r["backend"] == "llm" for r in rows)
    m["instructions_template"] = sum(r["backend"] == "template" for r in rows)
    for reason, count in sorted(writer.fallbacks.items()):
        m[f"llm_fallback_{reason}"] = count
    if writer.client is not None:
        m["llm_requests"] = writer.client.requests
        m["llm_cache_hits"] = writer.client.cache_hits
    return m
