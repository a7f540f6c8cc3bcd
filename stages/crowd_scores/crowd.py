"""The two sources of ratings: a simulated crowd for the rendered images, or CSV exports of a real one.

Both return `ratings` (one dict per worker, image and action: RATING_COLUMNS) and `catch`
({worker_id: (failed, asked)}).
"""
from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from schemas import errors
from schemas import images as layout


def latent_plausibility(views: list[dict], parts: list[dict], masks: np.ndarray, visible_share: float) -> np.ndarray:
    """(n_images, 4) latent score 0-100 per image and action, from the visible parts' degrees: the best
    visible part (a handle is enough to clench a mug) blended with the area-weighted mean (how much
    of what is seen affords it), so the same object differs a little from view to view."""
    by_object: dict[str, list[dict]] = {}
    for q in parts:
        by_object.setdefault(q["object_id"], []).append(q)
    out = np.zeros((len(views), len(layout.HAND_ACTIONS)))
    for i, view in enumerate(views):
        object_parts = sorted(by_object[view["object_id"]], key=lambda q: q["part"])
        counts = np.bincount(masks[i][masks[i] >= 0], minlength=len(object_parts))[:len(object_parts)]
        share = counts / max(counts.sum(), 1)
        visible = np.clip(share / visible_share, 0, 1)
        degree = np.array([[q[a] for a in layout.HAND_ACTIONS] for q in object_parts])  # (n_parts, 4)
        best = (degree * visible[:, None]).max(0)
        mean = (degree * share[:, None]).sum(0)
        out[i] = 100 * (0.1 + 0.8 * (0.6 * best + 0.4 * mean))
    return out


def familiarity(views: list[dict], rng: np.random.Generator) -> np.ndarray:
    """(n_images,) how familiar an object looks, 0-100: by category, with some spread per image."""
    categories = sorted({v["category"] for v in views})
    base = dict(zip(categories, rng.uniform(40, 90, len(categories))))
    return np.clip([base[v["category"]] + rng.normal(0, 5) for v in views], 0, 100)


def simulate(views, latent: np.ndarray, p, rng: np.random.Generator):
    """Annotators with a personal bias and noise around the latent scores; careless ones answer at
    random and tend to fail catch questions. Each image gets ~ratings_per_image distinct workers."""
    n_images = len(views)
    n_workers = max(int(p.ratings_per_image) + 2, math.ceil(n_images * p.ratings_per_image / p.images_per_worker))
    careless = rng.uniform(size=n_workers) < p.careless_share
    bias = rng.normal(0, p.bias_sd, (n_workers, 4))
    familiar = familiarity(views, rng)
    familiar_bias = rng.normal(0, p.bias_sd, n_workers)
    sd = np.asarray(p.disagreement_sd)
    ratings = []
    for i, view in enumerate(views):
        k = int(p.ratings_per_image) + int(rng.uniform() < p.ratings_per_image % 1)
        for w in rng.choice(n_workers, min(k, n_workers), replace=False):
            if careless[w]:
                scores, fam = rng.uniform(0, 100, 4), rng.uniform(0, 100, 4)
            else:
                scores = latent[i] + bias[w] + rng.normal(0, sd) + rng.normal(0, p.measurement_sd, 4)
                fam = familiar[i] + familiar_bias[w] + rng.normal(0, p.measurement_sd, 4)
            for a, action in enumerate(layout.HAND_ACTIONS):
                ratings.append({"worker_id": f"w{w:04d}", "image_id": view["image_id"], "action": action,
                                "score": float(np.clip(scores[a], 0, 100)),
                                "familiarity": float(np.clip(fam[a], 0, 100))})
    fail = np.where(careless, p.careless_catch_fail, p.careful_catch_fail)
    failed = rng.binomial(p.catch_questions, fail)
    catch = {f"w{w:04d}": (int(failed[w]), p.catch_questions) for w in range(n_workers)}
    return ratings, catch


class CrowdFileError(errors.DatasetError):
    pass


def read_folder(folder: Path, image_ids: set[str]):
    """Ratings and catch answers from the CSVs of a real crowd (layout in schemas/images.py)."""
    rating_files = sorted(folder.glob(layout.CROWD_RATINGS_GLOB))
    catch_files = sorted(folder.glob(layout.CROWD_CATCH_GLOB))
    if not rating_files:
        raise CrowdFileError(f"{folder}: no {layout.CROWD_RATINGS_GLOB} files")
    ratings = [r for f in rating_files for r in read_ratings(f, image_ids)]
    catch: dict[str, list[int]] = {}
    for f in catch_files:
        for worker, failed in read_catch(f):
            entry = catch.setdefault(worker, [0, 0])
            entry[0] += failed
            entry[1] += 1
    return ratings, {w: tuple(v) for w, v in catch.items()}


RATING_FIELDS = ("worker_id", "image_id", "action", "score", "familiarity")
CATCH_FIELDS = ("worker_id", "question", "answer", "expected")


def _rows(path: Path, fields: tuple[str, ...]):
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        missing = [c for c in fields if c not in (reader.fieldnames or [])]
        if missing:
            raise CrowdFileError(f"{path}: line 1: missing column(s) {', '.join(missing)}; expected {','.join(fields)}")
        for row in reader:
            yield reader.line_num, row


def _number(path, line, row, field, lo=0.0, hi=100.0) -> float:
    try:
        value = float(row[field])
    except (TypeError, ValueError):
        raise CrowdFileError(f"{path}: line {line}: field {field!r} = {row[field]!r} is not a number") from None
    if not lo <= value <= hi:
        raise CrowdFileError(f"{path}: line {line}: field {field!r} = {value} is outside {lo:g}-{hi:g}")
    return value


def read_ratings(path: Path, image_ids: set[str]) -> list[dict]:
    out, seen, first_line = [], {}, {}
    for line, row in _rows(path, RATING_FIELDS):
        if not row["worker_id"]:
            raise CrowdFileError(f"{path}: line {line}: field 'worker_id' is empty")
        if row["image_id"] not in image_ids:
            raise CrowdFileError(f"{path}: line {line}: field 'image_id' = {row['image_id']!r} is not a rendered image")
        if row["action"] not in layout.HAND_ACTIONS:
            raise CrowdFileError(f"{path}: line {line}: field 'action' = {row['action']!r}; "
                                 f"expected one of {', '.join(layout.HAND_ACTIONS)}")
        pair = (row["worker_id"], row["image_id"])
        if row["action"] in seen.setdefault(pair, set()):
            raise CrowdFileError(f"{path}: line {line}: field 'action': {row['action']!r} given twice for "
                                 f"worker {pair[0]!r} on image {pair[1]!r}")
        seen[pair].add(row["action"])
        first_line.setdefault(pair, line)
        out.append({"worker_id": row["worker_id"], "image_id": row["image_id"], "action": row["action"],
                    "score": _number(path, line, row, "score"), "familiarity": _number(path, line, row, "familiarity")})
    for pair, actions in seen.items():
        if len(actions) < len(layout.HAND_ACTIONS):
            missing = [a for a in layout.HAND_ACTIONS if a not in actions]
            raise CrowdFileError(f"{path}: line {first_line[pair]}: field 'action': worker {pair[0]!r} on image "
                                 f"{pair[1]!r} is missing action(s) {', '.join(missing)}")
    return out


def read_catch(path: Path):
    for line, row in _rows(path, CATCH_FIELDS):
        if not row["worker_id"]:
            raise CrowdFileError(f"{path}: line {line}: field 'worker_id' is empty")
        if not row["expected"].strip():
            raise CrowdFileError(f"{path}: line {line}: field 'expected' is empty")
        yield row["worker_id"], int(row["answer"].strip().lower() != row["expected"].strip().lower())
