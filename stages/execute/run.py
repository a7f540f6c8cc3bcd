"""execute: grasp_model's generated grasps and the test split's own grasps carried out by the scripted
ShadowHand on a table; one shard per test object, its episodes' frames in one MCAP file."""
from __future__ import annotations

import json
from dataclasses import asdict

import numpy as np

from schemas import execute as layout
from schemas import grasp_model as grasp_layout
from schemas import ingest as ingest_layout
from schemas.errors import GrasplineError
from schemas.outputs import arrow_schema
from stages.execute.episodes import EpisodeSpec, plan_episodes

STRIP_FRAMES = ("approach", "close", "end")  # the moments a preview strip shows
STRIP_PX = 112


def run(ctx):
    import pyarrow.parquet as pq

    p = ctx.params
    grasp_model = ctx.upstream["grasp_model"].path
    config = json.loads((grasp_model / grasp_layout.CONFIG).read_text())
    if config["hand_model"] != "shadowhand":
        raise GrasplineError(f"execute: grasp_model's hand model is {config['hand_model']!r}; the simulated hand "
                             f"is the ShadowHand (a MANO grasp is retargeted first: hoi/retarget.py)")
    grasps = pq.read_table(grasp_model / grasp_layout.GRASPS_TABLE).to_pylist()
    specs = plan_episodes(grasps, p.episodes_per_condition, ctx.seed, ctx.stage)
    objects = sorted({s.object_id for s in specs})
    items = [{"object_id": o, "episodes": [asdict(s) for s in specs if s.object_id == o]} for o in objects]
    ctx.log(f"{len(specs)} episodes on {len(objects)} test objects "
            f"({sum(s.source == 'generated' for s in specs)} generated, {sum(s.source == 'data' for s in specs)} data)")
    results = ctx.map(execute_objects, items, shard_size=p.shard_objects, name="objects", unit="objects")
    rows = []
    for shard, result in enumerate(results):
        path = ctx.out / layout.ROLLOUTS.format(shard=shard)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(result["rollouts"].tobytes())
        rows += [row | {"shard": shard} for row in result["episodes"]]
    _write_table(ctx.out / layout.EPISODES_TABLE, rows)
    write_previews(ctx, rows, results)
    ctx.metrics.update(summarise(rows))
    run_rows = [r for r in rows if r["feasible"]]
    success = {source: ctx.metrics.get(f"{source}_success", float("nan")) for source in ("generated", "data")}
    ctx.log(f"{len(rows)} episodes, {len(rows) - len(run_rows)} infeasible on a table; success: generated "
            f"{success['generated']:.3f}, data {success['data']:.3f}")


def execute_objects(shard) -> dict:
    """Shard function: every episode of the shard's objects, scripted; their rows, MCAP bytes and strips."""
    import pyarrow.parquet as pq
    import torch

    from hoi.hand_layers import hand_layer
    from stages.execute import params as constants
    from stages.execute.episodes import load_object, targets
    from stages.execute.rollouts import encode_rollouts
    from stages.execute.scene import TableScene, feasible_placement, stable_placements

    torch.set_num_threads(1)
    ingest = shard.upstream["ingest"]
    params_table = np.load(shard.upstream["grasp_model"] / grasp_layout.PARAMS, mmap_mode="r")
    objects = {o["object_id"]: o for o in pq.read_table(ingest / ingest_layout.OBJECTS_TABLE).to_pylist()}
    layer = hand_layer("shadowhand", constants.HAND_POINTS)
    rows, records, strips = [], [], []
    for item in shard.items:
        specs = [EpisodeSpec(**e) for e in item["episodes"]]
        object_row = objects[item["object_id"]]
        model = load_object(ingest, object_row)
        scene = TableScene(layer.hand, model)
        try:
            placements = stable_placements(model.mesh, constants.STABLE_POSES)
            goals = targets(layer, np.asarray(params_table[[s.grasp_row for s in specs]]), specs, object_row)
            for spec, target in zip(specs, goals):
                placement = feasible_placement(placements, target.hand_points, constants.TABLE_PENETRATION_M)
                if placement is None:
                    rows.append(_row(spec, None, -1))
                    continue
                outcome, record, strip = run_episode(scene, target, placements[placement], shard.params, spec)
                rows.append(_row(spec, outcome, placement))
                records.append(record)
                strips.append(strip)
        finally:
            scene.close()
    return {"episodes": rows, "rollouts": np.frombuffer(encode_rollouts(records), dtype=np.uint8),
            "strips": np.stack(strips) if strips else np.zeros((0, STRIP_PX, STRIP_PX * len(STRIP_FRAMES), 3), "u1"),
            "strip_ids": [r["episode_id"] for r in rows if r["feasible"]]}


def run_episode(scene, target, placement, params, spec: EpisodeSpec):
    """One scripted episode: its Outcome, its EpisodeRecord, and a strip of STRIP_FRAMES pictures."""
    from stages.execute.script import Episode

    episode = Episode(scene, target, placement, params)
    pictures = []
    while not episode.done:
        phase_before = episode.command(episode.time_s + episode.tick_s)[0]
        episode.tick()
        phase_after = episode.command(episode.time_s + episode.tick_s)[0]
        if phase_before != phase_after and phase_before in STRIP_FRAMES:
            pictures.append(scene.render(STRIP_PX))
    pictures.append(scene.render(STRIP_PX))
    outcome = episode.outcome()
    meta = asdict(spec) | {"policy": "script", "success": outcome.success}
    return outcome, episode.record(meta), np.concatenate(pictures[-len(STRIP_FRAMES):], axis=1)


def _row(spec: EpisodeSpec, outcome, placement: int) -> dict:
    nan = float("nan")
    return {"episode_id": spec.episode_id, "object_id": spec.object_id, "category": spec.category,
            "action": spec.action, "source": spec.source, "policy": "script", "grasp_row": spec.grasp_row,
            "feasible": outcome is not None, "placement": placement,
            "success": bool(outcome and outcome.success),
            "lifted_m": outcome.lifted_m if outcome else nan,
            "touching_at_end": bool(outcome and outcome.touching_at_end),
            "part_contact_s": outcome.part_contact_s if outcome else nan,
            "max_move_m": outcome.max_move_m if outcome else nan,
            "mpjpe_cm": outcome.mpjpe_cm if outcome else nan, "fol_cm": outcome.fol_cm if outcome else nan}


def summarise(rows: list[dict]) -> dict[str, float]:
    """Success (over the episodes a table allows), MPJPE and FOL medians and means, and the infeasible
    share: per source, per source × action and source × category."""
    out = {}
    for source in ("generated", "data"):
        mine = [r for r in rows if r["source"] == source]
        _put(out, source, mine)
        for key in ("action", "category"):
            for value in sorted({r[key] for r in mine}):
                _put(out, f"{source}_{key}_{value}", [r for r in mine if r[key] == value])
    return out


def _put(out: dict, scope: str, rows: list[dict]) -> None:
    if not rows:
        return
    run_rows = [r for r in rows if r["feasible"]]
    out[f"{scope}_episodes"] = float(len(rows))
    out[f"{scope}_infeasible_share"] = 1 - len(run_rows) / len(rows)
    if run_rows:
        out[f"{scope}_success"] = float(np.mean([r["success"] for r in run_rows]))
        for name in ("mpjpe_cm", "fol_cm"):
            values = np.array([r[name] for r in run_rows], dtype=float)
            out[f"{scope}_{name}_median"] = float(np.nanmedian(values))
            out[f"{scope}_{name}_mean"] = float(np.nanmean(values))


def write_previews(ctx, rows: list[dict], results: list[dict]) -> None:
    """Per action: up to 3 successful and 3 failed episodes, generated first, as frame strips."""
    from PIL import Image

    from hoi.render import contact_sheet

    strips = {i: s for r in results for i, s in zip(r["strip_ids"], r["strips"])}
    folder = ctx.out / layout.PREVIEWS
    folder.mkdir(parents=True, exist_ok=True)
    for action in sorted({r["action"] for r in rows}):
        chosen = []
        for success in (True, False):
            pool = [r for r in rows if r["action"] == action and r["feasible"] and r["success"] == success]
            chosen += sorted(pool, key=lambda r: (r["source"] != "generated", r["episode_id"]))[:3]
        if chosen:
            labels = [f"{'ok' if r['success'] else 'fail'} {r['source']} {r['object_id']}" for r in chosen]
            sheet = contact_sheet([strips[r["episode_id"]] for r in chosen], labels, columns=1)
            Image.fromarray(sheet).save(folder / f"{action}.png")


def _write_table(path, rows) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.Table.from_pylist(rows, schema=arrow_schema(layout.EPISODE_COLUMNS)), path)
