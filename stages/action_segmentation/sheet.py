"""§6.3's human evaluation: the sheet (original above, the top predicted action's segmentation below,
pick one of the four actions; catch trials), and the verdicts scored against chance (0.25)."""
from __future__ import annotations

import base64
import csv
import html
import io
from pathlib import Path

import numpy as np

from schemas import errors
from schemas import images as layout
from schemas.outputs import arrow_schema

VERDICT_FIELDS = ("stimulus_id", "annotator", "action", "created_at")
CHANCE = 1 / len(layout.HAND_ACTIONS)


def eligible(preds: list[dict], medians: np.ndarray) -> list[int]:
    """Rows whose prediction exceeds the truth's median for exactly one action (§6.3's selection)."""
    scores = np.array([[q[a] for a in layout.HAND_ACTIONS] for q in preds])
    return [int(i) for i in np.flatnonzero((scores > medians).sum(1) == 1)]


def truth_medians(ctx) -> np.ndarray:
    import json

    metrics = json.loads((ctx.upstream["action_affordance"].path / "metrics.json").read_text())
    return np.array([metrics[f"median_{a}"] for a in layout.HAND_ACTIONS])


def choose_stimuli(ctx, preds) -> list[dict]:
    p = ctx.params
    rows = eligible(preds, truth_medians(ctx))
    rng = ctx.rng("stimuli")
    chosen = sorted(rng.choice(rows, min(p.stimuli, len(rows)), replace=False).tolist()) if rows else []
    stimuli = []
    for k, row in enumerate(chosen):
        scores = [preds[row][a] for a in layout.HAND_ACTIONS]
        stimuli.append({"stimulus_id": f"s{k:03d}", "image_id": preds[row]["image_id"], "row": row,
                        "predicted_action": layout.HAND_ACTIONS[int(np.argmax(scores))], "catch_action": ""})
    for k, s in enumerate(rng.choice(stimuli, min(p.catch_trials, len(stimuli)), replace=False) if stimuli else []):
        stimuli.append({**s, "stimulus_id": f"catch{k}", "catch_action": str(rng.choice(layout.HAND_ACTIONS))})
    return stimuli


def segmentation_image(rgb: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """The segment in its own colours; the rest of the object faded to light grey."""
    out = np.full_like(rgb, 255)
    object_px = rgb.min(axis=2) < 250
    out[object_px] = (0.25 * rgb[object_px] + 0.75 * 230).astype(np.uint8)
    out[mask] = rgb[mask]
    return out


def _png(rgb: np.ndarray, text: str = "") -> str:
    from PIL import Image, ImageDraw

    image = Image.fromarray(rgb).resize((224, 224), Image.NEAREST)
    if text:
        draw = ImageDraw.Draw(image)
        draw.rectangle([4, 90, 220, 130], fill=(255, 255, 200), outline=(200, 0, 0))
        draw.text((10, 102), text, fill=(200, 0, 0))
    buffer = io.BytesIO()
    image.save(buffer, format="PNG")
    return base64.b64encode(buffer.getvalue()).decode()


def write_sheet(ctx, views, preds, masks, size: int) -> list[dict]:
    import pyarrow as pa
    import pyarrow.parquet as pq

    stimuli = choose_stimuli(ctx, preds)
    images = np.load(ctx.upstream["render_views"].path / layout.IMAGES, mmap_mode="r")
    row_of = {v["image_id"]: i for i, v in enumerate(views)}
    cards = []
    for s in stimuli:
        rgb = np.asarray(images[row_of[s["image_id"]]])
        shown = layout.unpack_masks(masks[s["row"]], size)[layout.HAND_ACTIONS.index(s["predicted_action"])]
        note = f"Attention check: select '{s['catch_action']}'" if s["catch_action"] else ""
        choices = "".join(f'<label><input type="radio" name="{s["stimulus_id"]}" value="{a}"> {a}</label> '
                          for a in layout.HAND_ACTIONS)
        cards.append(f'<div class="card"><img src="data:image/png;base64,{_png(rgb)}"><br>'
                     f'<img src="data:image/png;base64,{_png(segmentation_image(rgb, shown), note)}"><br>'
                     f'<b>{html.escape(s["stimulus_id"])}</b>: which hand action suits the highlighted region best?'
                     f'<br>{choices}</div>')
    page = SHEET_PAGE.replace("{cards}", "\n".join(cards)).replace("{n}", str(len(stimuli)))
    for path in (layout.SHEET_HTML, layout.SHEET_CSV, layout.STIMULI_TABLE):
        (ctx.out / path).parent.mkdir(parents=True, exist_ok=True)
    (ctx.out / layout.SHEET_HTML).write_text(page)
    with open(ctx.out / layout.SHEET_CSV, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(VERDICT_FIELDS)
        writer.writerows([s["stimulus_id"], "", "", ""] for s in stimuli)
    columns = {k: [s[k] for s in stimuli] for k in layout.STIMULUS_COLUMNS}
    pq.write_table(pa.table(columns, schema=arrow_schema(layout.STIMULUS_COLUMNS)), ctx.out / layout.STIMULI_TABLE)
    return stimuli


SHEET_PAGE = """<!doctype html><html><head><meta charset="utf-8">\
<title>Hand-action segmentation: human evaluation</title>
<style>body{font-family:sans-serif;margin:20px}.card{display:inline-block;margin:8px;padding:8px;border:1px solid #ccc;
width:240px;vertical-align:top;font-size:13px}img{border:1px solid #eee}\
textarea{width:100%;height:120px}</style></head><body>
<h2>Which hand action suits the highlighted region? ({n} stimuli)</h2>
<p>Each stimulus shows an object (top) and a highlighted region of it (bottom). Pick the one action among
pinch, clench, poke and palm that suits the highlighted region best. Some stimuli ask you to pick a given action.</p>
<p>Your name: <input id="annotator"> <button onclick="save()">Make CSV</button></p>
{cards}
<p><textarea id="out" readonly></textarea></p>
<script>function save(){const who=document.getElementById('annotator').value.trim();if(!who){alert('name?');return;}
const now=new Date().toISOString();let rows=['stimulus_id,annotator,action,created_at'];
document.querySelectorAll('input[type=radio]:checked').forEach(r=>rows.push([r.name,who,r.value,now].join(',')));
document.getElementById('out').value=rows.join('\\n');}</script></body></html>
"""


class VerdictError(errors.VerdictError):
    pass


def read_verdicts(folder: Path, stimuli: dict[str, dict]) -> list[dict]:
    out = []
    for path in sorted(folder.glob("*.csv")) if folder.is_dir() else []:
        with open(path, newline="") as f:
            reader = csv.DictReader(f)
            missing = [c for c in VERDICT_FIELDS if c not in (reader.fieldnames or [])]
            if missing:
                raise VerdictError(f"{path}: line 1: missing column(s) {', '.join(missing)}; "
                                   f"expected {','.join(VERDICT_FIELDS)}")
            for row in reader:
                line = reader.line_num
                if row["stimulus_id"] not in stimuli:
                    raise VerdictError(f"{path}: line {line}: field 'stimulus_id' = {row['stimulus_id']!r} is not "
                                       f"on this sheet")
                if not row["annotator"]:
                    raise VerdictError(f"{path}: line {line}: field 'annotator' is empty")
                if row["action"] not in layout.HAND_ACTIONS:
                    raise VerdictError(f"{path}: line {line}: field 'action' = {row['action']!r}; expected one of "
                                       f"{', '.join(layout.HAND_ACTIONS)}")
                out.append({"stimulus_id": row["stimulus_id"], "annotator": row["annotator"], "action": row["action"]})
    return out


def score_verdicts(ctx, stimuli: list[dict]) -> dict:
    """§6.3: drop annotators who failed any catch trial or answered none; per stimulus, the share of
    annotations naming the predicted action; mean against chance by a one-sample t-test."""
    from scipy import stats

    by_id = {s["stimulus_id"]: s for s in stimuli}
    verdicts = read_verdicts(ctx.inputs["reviews"], by_id)
    m = {"sheet_stimuli": sum(not s["catch_action"] for s in stimuli),
         "sheet_catch_trials": sum(bool(s["catch_action"]) for s in stimuli),
         "human_eval_verdicts": len(verdicts)}
    if not verdicts:
        return m
    passed: dict[str, list[bool]] = {}
    for v in verdicts:
        s = by_id[v["stimulus_id"]]
        if s["catch_action"]:
            passed.setdefault(v["annotator"], []).append(v["action"] == s["catch_action"])
    good = {a for a, checks in passed.items() if checks and all(checks)}
    annotators = {v["annotator"] for v in verdicts}
    hits: dict[str, list[bool]] = {}
    for v in verdicts:
        s = by_id[v["stimulus_id"]]
        if v["annotator"] in good and not s["catch_action"]:
            hits.setdefault(v["stimulus_id"], []).append(v["action"] == s["predicted_action"])
    m.update({"human_eval_annotators": len(annotators), "human_eval_annotators_kept": len(good),
              "human_eval_stimuli_rated": len(hits), "human_eval_chance": CHANCE})
    if not hits:
        return m
    acc = {sid: float(np.mean(h)) for sid, h in hits.items()}
    m["human_eval_annotations_per_stimulus"] = float(np.mean([len(h) for h in hits.values()]))
    m.update(_t_test("human_eval", list(acc.values()), stats))
    for a in layout.HAND_ACTIONS:
        group = [x for sid, x in acc.items() if by_id[sid]["predicted_action"] == a]
        if group:
            m.update(_t_test(f"human_eval_{a}", group, stats))
    return m


def _t_test(prefix: str, values: list[float], stats) -> dict:
    out = {f"{prefix}_accuracy": float(np.mean(values)), f"{prefix}_n": len(values)}
    if len(values) > 1 and np.std(values) > 0:
        out[f"{prefix}_p_value"] = float(stats.ttest_1samp(values, CHANCE, alternative="greater").pvalue)
    return out


def write_preview(ctx, views, preds, masks, size: int) -> None:
    """Rows of: the image, its 4 normalised saliency maps, its 4 masks (previews/grid.png)."""
    import cv2
    from PIL import Image

    from hoi.render import contact_sheet

    images = np.load(ctx.upstream["render_views"].path / layout.IMAGES, mmap_mode="r")
    saliency = np.load(ctx.upstream["action_affordance"].path / layout.SALIENCY, mmap_mode="r")
    row_of = {v["image_id"]: i for i, v in enumerate(views)}
    rng = ctx.rng("preview")
    pick = sorted(rng.choice(len(preds), min(ctx.params.preview_images, len(preds)), replace=False).tolist())
    tiles, labels = [], []
    for k in pick:
        rgb = np.asarray(images[row_of[preds[k]["image_id"]]])
        tiles.append(rgb)
        labels.append(preds[k]["image_id"])
        for a, action in enumerate(layout.HAND_ACTIONS):
            s = cv2.resize(np.asarray(saliency[k, a], np.float32), (size, size))
            s = (255 * s / max(float(s.max()), 1e-12)).astype(np.uint8)
            tiles.append(cv2.applyColorMap(s, cv2.COLORMAP_INFERNO)[..., ::-1].copy())
            labels.append(f"{action} {preds[k][action]:.0f}")
        unpacked = layout.unpack_masks(masks[k], size)
        for a, action in enumerate(layout.HAND_ACTIONS):
            tiles.append(segmentation_image(rgb, unpacked[a]))
            labels.append(f"{action} mask")
    (ctx.out / layout.SEGMENTATION_PREVIEW).parent.mkdir(parents=True, exist_ok=True)
    if tiles:
        Image.fromarray(contact_sheet(tiles, labels, columns=9)).save(ctx.out / layout.SEGMENTATION_PREVIEW)
