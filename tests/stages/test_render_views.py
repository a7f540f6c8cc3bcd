"""render_views: part degrees follow geometry, renders are white with exact part masks, size is metric."""
import json

import numpy as np
import pytest

from schemas.taxonomy import HANDLE_GRASP, PRESS
from stages.render_views.hand_actions import degrees
from stages.render_views.params import RenderViewsParams
from stages.render_views.run import droppable_parts, dropped_parts, render_object


def features(thickness, length, width, flat):
    return {"thickness_m": thickness, "length_m": length, "width_m": width, "flat_share": flat}


def test_hand_action_degrees_follow_the_parts_geometry():
    handle = degrees(features(0.02, 0.12, 0.03, 0.2), ())
    plate = degrees(features(0.015, 0.35, 0.25, 0.9), ())
    cap = degrees(features(0.025, 0.03, 0.03, 0.3), ())
    key = degrees(features(0.015, 0.30, 0.10, 0.4), (PRESS,))
    assert handle["clench"] >= 0.5 > handle["palm"]
    assert plate["palm"] >= 0.5 > plate["clench"]
    assert cap["pinch"] >= 0.5 > cap["palm"]
    assert key["poke"] == 1.0
    assert degrees(features(0.1, 0.3, 0.2, 0.2), (HANDLE_GRASP,))["clench"] >= 0.5  # afforded, whatever its size


@pytest.fixture(scope="module")
def mug_ingest(tmp_path_factory):
    """A one-object ingest artifact laid out as schemas/ingest.py says."""
    import trimesh

    from hoi.objects import generate, sample_surface
    from schemas import ingest

    root = tmp_path_factory.mktemp("ingest")
    rng = np.random.default_rng(3)
    inst = generate("mug", rng)
    points, normals, part_index = sample_surface(inst, 1024, rng)
    (root / ingest.MESH_DIR).mkdir(parents=True)
    trimesh.Trimesh(inst.mesh.vertices, inst.mesh.faces, process=False).export(root / ingest.MESH_DIR / "mug-l000.obj")
    for name, array in ((ingest.OBJECT_POINTS, points), (ingest.OBJECT_NORMALS, normals),
                        (ingest.OBJECT_PART_INDEX, part_index)):
        np.save(root / name, np.asarray(array)[None])
    obj = {"object_id": "mug-l000", "category": "mug", "params_json": json.dumps(inst.params),
           "part_names_json": json.dumps(list(inst.part_names)),
           "part_affordances_json": json.dumps([list(p.affordances) for p in inst.parts]),
           "mesh": f"{ingest.MESH_DIR}/mug-l000.obj", "row": 0}
    return root, obj, inst


def test_render_is_white_off_the_object_and_the_part_mask_covers_exactly_the_object(mug_ingest):
    root, obj, inst = mug_ingest
    views, parts, images, masks = render_object(root, obj, RenderViewsParams(views_per_object=2, size=96),
                                                np.random.default_rng(0))
    assert images.shape == (2, 96, 96, 3) and masks.shape == (2, 96, 96)
    assert np.all(images[masks < 0] == 255)
    assert set(np.unique(masks)) - {-1} <= set(range(len(inst.parts)))
    assert len(np.unique(masks[0])) >= 3   # background, body and handle at least
    assert [q["name"] for q in parts] == list(inst.part_names)
    body, handle = parts[inst.part_index("body")], parts[inst.part_index("handle")]
    assert body["clench"] >= 0.5 and handle["clench"] >= 0.5
    assert all(v["pixel_count"] == int((m >= 0).sum()) for v, m in zip(views, masks))


def test_size_information_does_not_depend_on_the_zoom(mug_ingest):
    root, obj, _ = mug_ingest
    sizes = []
    for fill in (0.6, 1.0):
        views, *_ = render_object(root, obj, RenderViewsParams(views_per_object=1, size=128, fill=fill),
                                  np.random.default_rng(0))
        sizes.append(views[0])
    assert sizes[0]["pixel_count"] < sizes[1]["pixel_count"]
    assert sizes[0]["size_pixels"] == pytest.approx(sizes[1]["size_pixels"], rel=0.1)
    assert sizes[0]["size_long_px"] == pytest.approx(sizes[1]["size_long_px"], rel=0.1)
    # a mug ~10 cm tall on a 2 m / 224 px reference is ~11 px long
    assert 5 < sizes[1]["size_long_px"] < 25


def test_a_hidden_part_leaves_the_picture_and_the_rest_stays_where_it_was(mug_ingest):
    from stages.render_views.scene import PartsScene, part_colours

    _, _, inst = mug_ingest
    colours = part_colours(len(inst.parts), np.random.default_rng(0), 1.0)
    scene = PartsScene(inst.mesh, np.asarray(inst.face_part), colours)
    handle = inst.part_index("handle")
    _, whole = scene.render(90.0, -20.0, 96, 40.0, 0.95)
    rgb, without = scene.render(90.0, -20.0, 96, 40.0, 0.95, hidden=(handle,))
    _, again = scene.render(90.0, -20.0, 96, 40.0, 0.95)
    scene.close()
    assert (whole == handle).any() and not (without == handle).any()
    assert np.all(rgb[without < 0] == 255)
    kept = (whole >= 0) & (whole != handle)
    assert np.mean(without[kept] == whole[kept]) > 0.95          # only what the handle hid is new
    assert np.array_equal(again, whole)                           # the part comes back for the next view


def test_part_dropout_leaves_out_each_part_independently_but_never_the_largest():
    droppable = droppable_parts(np.array([0] * 10 + [1] * 3 + [2] * 2 + [3] * 2), 4)
    assert droppable == [1, 2, 3]
    rng = np.random.default_rng(0)
    assert all(dropped_parts(droppable, RenderViewsParams(part_dropout=1.0), rng) == (1, 2, 3) for _ in range(20))
    half = [dropped_parts(droppable, RenderViewsParams(part_dropout=0.5), rng) for _ in range(400)]
    per_part = [sum(q in d for d in half) for q in droppable]
    assert all(150 < n < 250 for n in per_part)                   # each part about half the time
    sizes = np.bincount([len(d) for d in half], minlength=4)
    assert sizes[0] > 20 and sizes[3] > 20                        # none and all happen: draws are independent


def test_no_part_dropout_draws_nothing_so_the_default_world_is_unchanged():
    rng = np.random.default_rng(0)
    state = rng.bit_generator.state
    assert dropped_parts([1], RenderViewsParams(), rng) == ()
    assert rng.bit_generator.state == state
