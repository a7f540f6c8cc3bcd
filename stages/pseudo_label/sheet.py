"""A round's validation sheet: a self-contained HTML page (works from file://, no network) and a CSV
template with the same items. Each item shows two rendered views of hand + object, the category, the
predicted class and its confidence, with controls correct / wrong (+ the right class) / unsure; the
page counts progress and saves the verdicts as `round-<k>.csv` in the format `verdicts.py` reads.
"""
from __future__ import annotations

import base64
import csv
import html
import io
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from schemas.taxonomy import AFFORDANCES
from stages.pseudo_label.verdicts import COLUMNS, FILE_NAME

TEMPLATE_EXTRA = ("category", "predicted_label", "confidence")
OBJECT_RGB = np.array([110, 135, 185], np.float32)
HAND_RGB = np.array([235, 140, 60], np.float32)
VIEWS = ((35.0, 25.0), (215.0, 25.0))  # (yaw, elevation) in degrees, the ingest previews' two sides


@dataclass(frozen=True)
class Item:
    sample_id: str
    category: str
    predicted: int
    confidence: float
    views: tuple[bytes, ...]  # PNG files


def render_view(cloud: np.ndarray, yaw_deg: float, elevation_deg: float, size: int) -> bytes:
    """A PNG of an (M, 4) canonical cloud (xyz, hand flag) seen from (yaw, elevation), z up, depth-shaded."""
    from PIL import Image

    yaw, elev = np.radians(yaw_deg), np.radians(elevation_deg)
    right = np.array([-np.sin(yaw), np.cos(yaw), 0.0])
    forward = np.array([np.cos(elev) * np.cos(yaw), np.cos(elev) * np.sin(yaw), np.sin(elev)])  # towards the camera
    up = np.cross(forward, right)
    xyz = cloud[:, :3].astype(np.float64)
    u, v, depth = xyz @ right, xyz @ up, xyz @ forward
    extent = max(np.abs(u).max(), np.abs(v).max(), 1e-6) * 1.08
    px = ((u / extent + 1) / 2 * (size - 1)).round().astype(int)
    py = ((1 - (v / extent + 1) / 2) * (size - 1)).round().astype(int)
    shade = 0.55 + 0.45 * (depth - depth.min()) / max(np.ptp(depth), 1e-9)   # nearer is brighter
    colour = np.where(cloud[:, 3:4] > 0.5, HAND_RGB, OBJECT_RGB) * shade[:, None]
    image = np.full((size, size, 3), 255, np.uint8)
    order = np.argsort(depth, kind="stable")                                  # far first, near painted last
    radius = max(1, size // 120)
    for dy in range(-radius, radius + 1):
        for dx in range(-radius, radius + 1):
            x, y = np.clip(px[order] + dx, 0, size - 1), np.clip(py[order] + dy, 0, size - 1)
            image[y, x] = colour[order].astype(np.uint8)
    buffer = io.BytesIO()
    Image.fromarray(image).save(buffer, format="PNG", optimize=True)
    return buffer.getvalue()


def make_items(ids, categories, predicted, confidence, clouds, size: int) -> list[Item]:
    return [Item(i, c, int(p), float(q), tuple(render_view(cloud, yaw, elev, size) for yaw, elev in VIEWS))
            for i, c, p, q, cloud in zip(ids, categories, predicted, confidence, clouds)]


def write_csv_template(path: Path, items: list[Item]) -> None:
    with open(path, "w", newline="") as f:
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow(COLUMNS + TEMPLATE_EXTRA)
        for it in items:
            writer.writerow([it.sample_id, "", "", "", "", it.category, AFFORDANCES[it.predicted],
                             f"{it.confidence:.4f}"])


def write_html(path: Path, items: list[Item], round_: int, title: str) -> None:
    path.write_text(_page(items, round_, title), encoding="utf-8")


def _item_html(index: int, it: Item) -> str:
    images = "".join(f'<img alt="view {v + 1}" src="data:image/png;base64,{base64.b64encode(png).decode()}">'
                     for v, png in enumerate(it.views))
    options = "".join(f'<option value="{html.escape(name)}">{html.escape(name)}</option>'
                      for c, name in enumerate(AFFORDANCES) if c != it.predicted)
    radios = "".join(f'<label><input type="radio" name="verdict-{index}" value="{v}"> {v}</label>'
                     for v in ("correct", "wrong", "unsure"))
    return (f'<div class="item" data-index="{index}" data-sample-id="{html.escape(it.sample_id)}">'
            f'<div class="views">{images}</div><div class="info">'
            f'<div class="n">{index + 1}.</div><div class="id">{html.escape(it.sample_id)}</div>'
            f'<div>category <b>{html.escape(it.category)}</b></div>'
            f'<div>predicted <b class="pred">{html.escape(AFFORDANCES[it.predicted])}</b> '
            f'({100 * it.confidence:.1f}%)</div>'
            f'<div class="controls">{radios}</div>'
            f'<div>right class <select name="label-{index}" disabled><option value="">(not given)</option>'
            f'{options}</select></div></div></div>')


def _page(items: list[Item], round_: int, title: str) -> str:
    file_name = FILE_NAME.format(round=round_)
    body = "\n".join(_item_html(i, it) for i, it in enumerate(items))
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)} — round {round_}</title>
<style>
body {{ font-family: sans-serif; margin: 0; background: #f4f4f4; }}
header {{ position: sticky; top: 0; background: #223; color: #fff; padding: 8px 16px; z-index: 1; }}
header input {{ margin-right: 12px; }}
main {{ display: flex; flex-wrap: wrap; gap: 10px; padding: 12px; }}
.item {{ background: #fff; border: 2px solid #ccc; border-radius: 6px; padding: 6px; width: 430px; }}
.item.done {{ border-color: #3a3; }} .item.wrong {{ border-color: #c33; }}
.views img {{ width: 50%; image-rendering: auto; }}
.id {{ font-family: monospace; color: #555; }} .n {{ float: right; color: #999; }}
.controls label {{ margin-right: 10px; }}
#status {{ color: #fc6; margin-left: 12px; }}
</style></head><body>
<header><b>{html.escape(title)} — round {round_}</b> · {len(items)} accepted pseudo-labels drawn at random ·
orange = hand, blue = object · <span id="progress">0 / {len(items)} reviewed</span><br>
annotator <input id="annotator" placeholder="your name">
<button id="save">Save verdicts (CSV)</button> save as <code>reviews/pseudo_label/{file_name}</code>
<span id="status"></span></header>
<main>
{body}
</main>
<script>
const COLUMNS = {json.dumps(list(COLUMNS))};
const FILE_NAME = {json.dumps(file_name)};
const items = Array.from(document.querySelectorAll('.item'));
function verdictOf(item) {{
  const checked = item.querySelector('input[type=radio]:checked');
  return checked ? checked.value : '';
}}
function update() {{
  let done = 0;
  for (const item of items) {{
    const v = verdictOf(item);
    const select = item.querySelector('select');
    select.disabled = v !== 'wrong';
    if (v !== 'wrong') select.value = '';
    item.classList.toggle('done', v !== '');
    item.classList.toggle('wrong', v === 'wrong');
    if (v) done += 1;
  }}
  document.getElementById('progress').textContent = done + ' / ' + items.length + ' reviewed';
}}
function cell(text) {{
  return /[",\\n]/.test(text) ? '"' + text.replace(/"/g, '""') + '"' : text;
}}
function save() {{
  const annotator = document.getElementById('annotator').value.trim();
  const status = document.getElementById('status');
  if (!annotator) {{ status.textContent = 'enter your name first'; return; }}
  const now = new Date().toISOString();
  const lines = [COLUMNS.join(',')];
  for (const item of items) {{
    const v = verdictOf(item);
    if (!v) continue;
    const label = v === 'wrong' ? item.querySelector('select').value : '';
    lines.push([item.dataset.sampleId, v, label, annotator, now].map(cell).join(','));
  }}
  const blob = new Blob([lines.join('\\n') + '\\n'], {{type: 'text/csv'}});
  const link = document.createElement('a');
  link.href = URL.createObjectURL(blob);
  link.download = FILE_NAME;
  document.body.appendChild(link);
  link.click();
  link.remove();
  status.textContent = 'saved ' + (lines.length - 1) + ' verdicts as ' + FILE_NAME;
}}
document.querySelector('main').addEventListener('change', update);
document.getElementById('save').addEventListener('click', save);
update();
</script></body></html>
"""
