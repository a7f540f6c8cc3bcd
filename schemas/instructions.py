"""The instructions artifact: natural-language instructions per classed sample, and their embeddings.

    instructions/instructions.parquet  one row per (sample, instruction) (INSTRUCTION_COLUMNS), sample order
                                       of ingest, then instruction index
    texts/texts.parquet                one row per distinct instruction text (TEXT_COLUMNS); row = embedding row
    embeddings/sentence.npy            (n_texts, 384) float32 L2-normalised sentence embeddings
    embeddings/tokens.npy              (n_texts, T, 384) float16 per-token embeddings, zero-padded to T
    embeddings/token_mask.npy          (n_texts, T) bool: True where a token exists
    metrics.json                       counts, distinct phrasings per action, LLM replies and fallbacks

Every sample whose class is known (the labelled pool, accepted pseudo-labels, corrections) gets
instructions, of every class: the 8 actions and also Null ("touch a part that affords nothing") and
No-grasp ("hover near, do not touch"). Unresolved samples get none. `part` is the object part the
instruction names: the sample's target part when it affords the class, otherwise the first part of
the object that does (a pseudo-label can disagree with the part the grasp was made for), and "" where
the text names no part ("Wrap your fingers around the mug.").

`phrasing` says which bank a text comes from (stages/instructions/templates.py): "seen" (the bank
training uses; every sample gets `per_sample` of these), "held_out" (whole phrasings never trained
on, on val and test samples) and "handwritten" (hand-written sets of other forms, on val and test
samples of the 8 actions; val's sentences and part words are not test's, so that val can choose for
them). Consumers that train must use only "seen" rows of the train split.
"""
from __future__ import annotations

from pathlib import Path

from schemas.outputs import Array, Table

INSTRUCTIONS_TABLE = "instructions/instructions.parquet"
TEXTS_TABLE = "texts/texts.parquet"
SENTENCE_EMBEDDINGS = "embeddings/sentence.npy"
TOKEN_EMBEDDINGS = "embeddings/tokens.npy"
TOKEN_MASK = "embeddings/token_mask.npy"

EMBEDDING_DIM = 384
BACKENDS = ("template", "llm")
PHRASINGS = ("seen", "held_out", "handwritten")

INSTRUCTION_COLUMNS = {
    "instruction_id": "string",  # "<sample_id>/<k>"
    "sample_id": "string", "object_id": "string", "category": "string", "split": "string",
    "label": "int16",            # the class the instruction asks for (AffordPose id)
    "part": "string",            # the part it names ("" for No-grasp)
    "text": "string",
    "backend": "string",         # one of BACKENDS: who wrote the text
    "text_row": "int32",         # row in texts.parquet and embeddings/*.npy
    "phrasing": "string",        # one of PHRASINGS: the bank the text comes from
}
TEXT_COLUMNS = {"text": "string", "n_tokens": "int16"}

OUTPUTS = (
    Table(INSTRUCTIONS_TABLE, INSTRUCTION_COLUMNS),
    Table(TEXTS_TABLE, TEXT_COLUMNS),
    Array(SENTENCE_EMBEDDINGS, "float32", 2),
    Array(TOKEN_EMBEDDINGS, "float16", 3),
    Array(TOKEN_MASK, "bool", 2),
)


def read_instructions(artifact_path: Path) -> list[dict]:
    """The instruction rows of an instructions artifact, as dicts (INSTRUCTION_COLUMNS)."""
    import pyarrow.parquet as pq

    return pq.read_table(Path(artifact_path) / INSTRUCTIONS_TABLE).to_pylist()


def read_embeddings(artifact_path: Path, mmap: bool = True):
    """(sentence (n, 384) float32, tokens (n, T, 384) float16, token_mask (n, T) bool), rows = text_row."""
    import numpy as np

    mode = "r" if mmap else None
    root = Path(artifact_path)
    return tuple(np.load(root / name, mmap_mode=mode) for name in (SENTENCE_EMBEDDINGS, TOKEN_EMBEDDINGS, TOKEN_MASK))
