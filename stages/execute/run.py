"""execute: grasp_model's generated grasps and the test split's own grasps carried out by the scripted
ShadowHand on a table; one shard per test object, its episodes' frames in one MCAP file."""
from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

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
    ctx.log(f"{len(specs)} episodes on {len({s.object_id for s in specs})} test objects "
            f"({sum(s.source == 'generated' for s in specs)} generated, {sum(s.source == 'data' for s in specs)} data)")
    rows = execute(ctx, by_object(specs), "objects", "script")
    write_previews(ctx, rows)
    ctx.metrics.update(summarise(rows))
    if p.policy_timesteps > 0:
        rows += learned_policy(ctx, [s for s in specs if s.source == "generated"])
    _write_table(ctx.out / layout.EPISODES_TABLE, [{k: v for k, v in r.items() if k != "strip"} for r in rows])
    scripted = [r for r in rows if r["policy"] == "script"]
    success = {source: ctx.metrics.get(f"{source}_success", float("nan")) for source in ("generated", "data")}
    ctx.log(f"{len(scripted)} scripted episodes, {sum(not r['feasible'] for r in scripted)} infeasible on a table; "
            f"success: generated {success['generated']:.3f}, data {success['data']:.3f}")


def by_object(specs: list[EpisodeSpec], weights: str = "") -> list[dict]:
    objects = sorted({s.object_id for s in specs})
    return [{"object_id": o, "episodes": [asdict(s) for s in specs if s.object_id == o], "weights": weights}
            for o in objects]


def execute(ctx, items: list[dict], name: str, policy: str) -> list[dict]:
    """Run the items' episodes in shards; write each shard's MCAP file; the rows (with their strips)."""
    results = ctx.map(execute_objects, items, shard_size=ctx.params.shard_objects, name=name, unit="objects")
    return shard_rows(ctx, results, policy)


def shard_rows(ctx, results: list[dict], policy: str) -> list[dict]:
    """Write each shard's MCAP file; the shards' rows, with their strips."""
    rows = []
    for shard, result in enumerate(results):
        path = ctx.out / layout.ROLLOUTS.format(policy=policy, shard=shard)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(result["rollouts"].tobytes())
        strips = dict(zip(result["strip_ids"], result["strips"]))
        rows += [row | {"shard": shard, "strip": strips.get(row["episode_id"])} for row in result["episodes"]]
    return rows


def learned_policy(ctx, generated: list[EpisodeSpec]) -> list[dict]:
    """PPO on the train split's grasps (checkpointed), the script and the policy side by side on val grasps,
    then the policy on the generated test grasps; the policy's rows."""
    from hoi.hand_layers import hand_layer
    from stages.execute import params as constants
    from stages.execute.policy import ingest_tasks, train_policy

    p, ingest = ctx.params, ctx.upstream["ingest"].path
    layer = hand_layer("shadowhand", constants.HAND_POINTS)
    tasks = ingest_tasks(ingest, "train", layer)
    ctx.log(f"policy: PPO on {len(tasks)} train grasps a table allows, {p.policy_timesteps} timesteps, "
            f"{p.policy_envs} envs")
    weights = train_policy(tasks, p.policy_timesteps, p.policy_envs, ctx.seed, ctx.out / "_checkpoints" / "policy",
                           ctx.log, params=p)
    path = ctx.out / layout.POLICY_WEIGHTS
    path.parent.mkdir(parents=True, exist_ok=True)
    weights.save(path)
    ctx.metrics.update(weights.figures.metrics())
    val = ingest_tasks(ingest, "val", layer)
    pick = np.sort(ctx.rng("val").permutation(len(val))[:p.policy_val_episodes])
    val_items = [{"task": val[i], "weights": str(path)} for i in pick]
    # one map for both (each map starts its worker processes): val comparisons first, then the test objects
    results = ctx.map(run_policy_items, val_items + by_object(generated, str(path)), shard_size=1, name="policy",
                      unit="items")
    compared, tested = results[:len(val_items)], results[len(val_items):]
    for policy in ("script", "ppo"):
        ctx.metrics[f"val_{policy}_success"] = float(np.mean([c[f"{policy}_success"] for c in compared]))
    ctx.metrics["val_episodes"] = float(len(compared))
    rows = shard_rows(ctx, tested, "ppo")
    ctx.metrics.update({f"ppo_{k}": v for k, v in summarise(rows).items()})
    return rows


def run_policy_items(shard) -> dict:
    """Shard function: a val comparison or a test object's generated episodes, by the learned policy."""
    return compare_on_val(shard) if "task" in shard.items[0] else execute_objects(shard)


def execute_objects(shard) -> dict:
    """Shard function: every episode of the shard's objects, each in a fresh scene (PyBullet warm-starts
    its contacts from a scene's history), by the script or, with `weights`, the learned policy; their
    rows, MCAP bytes and (script) preview strips."""
    import pyarrow.parquet as pq
    import torch

    from hoi.hand_layers import hand_layer
    from stages.execute import params as constants
    from stages.execute.episodes import load_object, targets
    from stages.execute.rollouts import encode_rollouts
    from stages.execute.scene import feasible_placement, stable_placements

    torch.set_num_threads(1)
    ingest = shard.upstream["ingest"]
    params_table = np.load(shard.upstream["grasp_model"] / grasp_layout.PARAMS, mmap_mode="r")
    objects = {o["object_id"]: o for o in pq.read_table(ingest / ingest_layout.OBJECTS_TABLE).to_pylist()}
    layer = hand_layer("shadowhand", constants.HAND_POINTS)
    policy = _load_policy(shard.items[0]["weights"])
    rows, records, strips = [], [], []
    for item in shard.items:
        specs = [EpisodeSpec(**e) for e in item["episodes"]]
        object_row = objects[item["object_id"]]
        model = load_object(ingest, object_row)
        placements = stable_placements(model.mesh, constants.STABLE_POSES)
        goals = targets(layer, np.asarray(params_table[[s.grasp_row for s in specs]]), specs, object_row)
        for spec, target in zip(specs, goals):
            placement = feasible_placement(placements, target.hand_points, constants.TABLE_PENETRATION_M)
            if placement is None:
                rows.append(_row(spec, None, -1, policy))
                continue
            outcome, record, strip = run_episode(layer.hand, model, target, placements[placement], shard.params,
                                                 spec, policy)
            rows.append(_row(spec, outcome, placement, policy))
            records.append(record)
            strips += [strip] if strip is not None else []
    return {"episodes": rows, "rollouts": np.frombuffer(encode_rollouts(records), dtype=np.uint8),
            "strips": np.stack(strips) if strips else np.zeros((0, STRIP_PX, STRIP_PX * len(STRIP_FRAMES), 3), "u1"),
            "strip_ids": [r["episode_id"] for r in rows if r["feasible"]] if strips else []}


def _load_policy(weights: str):
    if not weights:
        return None
    from stages.execute.policy import PolicyWeights, ResidualPolicy

    return ResidualPolicy.from_weights(PolicyWeights.load(weights))


def run_episode(hand, model, target, placement, params, spec: EpisodeSpec, policy=None):
    """One episode in a fresh scene: its Outcome, its EpisodeRecord, and (scripted) a strip of STRIP_FRAMES
    pictures."""
    from stages.execute.policy import run_policy_episode
    from stages.execute.scene import TableScene
    from stages.execute.script import Episode

    scene = TableScene(hand, model)
    try:
        if policy is not None:
            outcome, episode = run_policy_episode(scene, target, placement, params, policy)
            strip = None
        else:
            episode, pictures = Episode(scene, target, placement, params), []
            while not episode.done:
                phase_before = episode.command(episode.time_s + episode.tick_s)[0]
                episode.tick()
                if phase_before != episode.command(episode.time_s + episode.tick_s)[0] and phase_before in STRIP_FRAMES:
                    pictures.append(scene.render(STRIP_PX))
            pictures.append(scene.render(STRIP_PX))
            outcome, strip = episode.outcome(), np.concatenate(pictures[-len(STRIP_FRAMES):], axis=1)
    finally:
        scene.close()
    meta = asdict(spec) | {"policy": "ppo" if policy is not None else "script", "success": outcome.success}
    return outcome, episode.record(meta), strip


def compare_on_val(shard) -> dict:
    """Shard function: one val grasp by the script and by the learned policy, each in a fresh scene."""
    import torch

    from hoi.hand_layers import hand_layer
    from stages.execute import params as constants
    from stages.execute.episodes import load_object, targets
    from stages.execute.scene import stable_placements

    torch.set_num_threads(1)
    item = shard.items[0]
    task, policy = item["task"], _load_policy(item["weights"])
    layer = hand_layer("shadowhand", constants.HAND_POINTS)
    model = load_object(Path(task.ingest), task.object_row)
    target = targets(layer, np.array([task.hand_params], dtype=np.float32), [task.spec], task.object_row)[0]
    placement = stable_placements(model.mesh, constants.STABLE_POSES)[task.placement]
    out = {}
    for name, chosen in (("script", None), ("ppo", policy)):
        outcome, _, _ = run_episode(layer.hand, model, target, placement, shard.params, task.spec, chosen)
        out[f"{name}_success"] = bool(outcome.success)
    return out


def _row(spec: EpisodeSpec, outcome, placement: int, policy) -> dict:
    nan = float("nan")
    return {"episode_id": spec.episode_id, "object_id": spec.object_id, "category": spec.category,
            "action": spec.action, "source": spec.source, "policy": "script" if policy is None else "ppo",
            "grasp_row": spec.grasp_row,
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


def write_previews(ctx, rows: list[dict]) -> None:
    """Per action: up to 3 successful and 3 failed scripted episodes, generated first, as frame strips."""
    from PIL import Image

    from hoi.render import contact_sheet

    folder = ctx.out / layout.PREVIEWS
    folder.mkdir(parents=True, exist_ok=True)
    for action in sorted({r["action"] for r in rows}):
        chosen = []
        for success in (True, False):
            pool = [r for r in rows if r["action"] == action and r["strip"] is not None and r["success"] == success]
            chosen += sorted(pool, key=lambda r: (r["source"] != "generated", r["episode_id"]))[:3]
        if chosen:
            labels = [f"{'ok' if r['success'] else 'fail'} {r['source']} {r['object_id']}" for r in chosen]
            sheet = contact_sheet([r["strip"] for r in chosen], labels, columns=1)
            Image.fromarray(sheet).save(folder / f"{action}.png")


def _write_table(path, rows) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.Table.from_pylist(rows, schema=arrow_schema(layout.EPISODE_COLUMNS)), path)
