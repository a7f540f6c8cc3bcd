import functools
import gc

import numpy as np
import pytest
import torch

from hoi.objects import CATEGORIES, PARAMS, PART_AFFORDANCES, generate, physics, sample_params
from hoi.objects.sampling import point_affordance, point_affordance_multihot, sample_surface
from hoi.objects.sdf import ExactSDF, ObjectSDF
from schemas.taxonomy import ACTIONS, AFFORDANCES, NULL, NUM_CLASSES

SEEDS = (0, 1, 2)

# Real-world size bounds, metres: (height z, longest horizontal side) of the bounding box.
PLAUSIBLE = {
    "bag": ((0.25, 0.50), (0.22, 0.45)),
    "bottle": ((0.15, 0.30), (0.04, 0.09)),
    "dispenser": ((0.12, 0.26), (0.05, 0.13)),
    "earphone": ((0.14, 0.24), (0.15, 0.26)),
    "faucet": ((0.10, 0.25), (0.10, 0.30)),
    "handle-bottle": ((0.20, 0.35), (0.12, 0.22)),
    "jar": ((0.07, 0.18), (0.06, 0.13)),
    "keyboard": ((0.012, 0.045), (0.33, 0.48)),
    "knife": ((0.010, 0.025), (0.20, 0.35)),
    "laptop": ((0.14, 0.30), (0.28, 0.42)),
    "mug": ((0.075, 0.11), (0.09, 0.14)),
    "pot": ((0.08, 0.22), (0.20, 0.45)),
    "scissors": ((0.005, 0.015), (0.13, 0.23)),
}


@functools.cache
def instance(category: str, seed: int):
    return generate(category, np.random.default_rng(seed))


@functools.cache
def grid(category: str, seed: int) -> ObjectSDF:
    return ObjectSDF(instance(category, seed).mesh)


@pytest.fixture(scope="module", autouse=True)
def release_grids():
    """Drop the cached grids before the interpreter exits: open3d reports ray-casting scenes still
    alive at teardown as leaks and makes the process exit 1."""
    yield
    grid.cache_clear()
    gc.collect()


@pytest.mark.parametrize("category", CATEGORIES)
def test_every_category_generates_watertight_single_body_meshes_of_real_size(category):
    for seed in SEEDS:
        obj = instance(category, seed)
        mesh = obj.mesh
        assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
        assert mesh.body_count == 1
        assert 300 <= len(mesh.faces) <= 12_000
        (z_lo, z_hi), (xy_lo, xy_hi) = PLAUSIBLE[category]
        ext = mesh.extents
        assert z_lo <= ext[2] <= z_hi, f"{category} seed {seed}: height {ext[2]:.3f}"
        assert xy_lo <= max(ext[:2]) <= xy_hi, f"{category} seed {seed}: length {max(ext[:2]):.3f}"
        np.testing.assert_allclose(mesh.bounds.sum(axis=0), 0.0, atol=1e-9)  # frame: bbox centre at origin
        assert all(isinstance(v, float) for v in obj.params.values()) and set(obj.params) == set(PARAMS[category])


@pytest.mark.parametrize("category", CATEGORIES)
def test_parameter_extremes_still_give_watertight_meshes(category):
    spec = PARAMS[category]
    for pick in (lambda s: s.lo, lambda s: s.hi):
        mesh = generate(category, np.random.default_rng(0), {k: pick(s) for k, s in spec.items()}).mesh
        assert mesh.is_watertight and mesh.volume > 0 and mesh.body_count == 1


def test_same_seed_gives_identical_mesh_bytes_and_other_seeds_differ():
    for category in CATEGORIES:
        a = generate(category, np.random.default_rng(7))
        b = generate(category, np.random.default_rng(7))
        assert a.mesh.vertices.tobytes() == b.mesh.vertices.tobytes()
        assert a.mesh.faces.tobytes() == b.mesh.faces.tobytes()
        assert np.array_equal(a.face_part, b.face_part) and a.params == b.params
        assert physics.mesh_hash(a.mesh) != physics.mesh_hash(instance(category, 0).mesh)


def test_stored_params_rebuild_the_same_instance_whatever_the_rng():
    for category in CATEGORIES:
        original = instance(category, 1)
        rebuilt = generate(category, np.random.default_rng(12345), original.params)
        assert physics.mesh_hash(rebuilt.mesh) == physics.mesh_hash(original.mesh)


def test_errors_name_the_category_and_the_parameter():
    with pytest.raises(ValueError, match="unknown category 'cup'"):
        generate("cup", np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"mug: parameter 'height'=0\.5 must be in"):
        generate("mug", np.random.default_rng(0), {"height": 0.5})
    with pytest.raises(ValueError, match="mug: unknown parameter 'hieght'"):
        sample_params("mug", np.random.default_rng(0), {"hieght": 0.09})
    with pytest.raises(ValueError, match="pot: parameter 'long_handle'=0.5 must be an integer"):
        generate("pot", np.random.default_rng(0), {"long_handle": 0.5})


@pytest.mark.parametrize("category", CATEGORIES)
def test_every_face_has_a_part_and_every_part_has_faces(category):
    for seed in SEEDS:
        obj = instance(category, seed)
        assert obj.face_part.shape == (len(obj.mesh.faces),) and obj.face_part.dtype == np.int16
        assert obj.face_part.min() >= 0 and obj.face_part.max() < len(obj.parts)
        assert set(np.unique(obj.face_part)) == set(range(len(obj.parts)))
        assert len(obj.part_solids) == len(obj.parts) and all(s.is_watertight for s in obj.part_solids)
        table = PART_AFFORDANCES[category]
        assert all(p.affordances == table[p.name] for p in obj.parts)


def test_part_labels_are_the_part_faces_they_came_from():
    """A face labelled with a part lies on that part's own solid (the union only trims primitives)."""
    for category in ("mug", "pot", "scissors", "laptop"):
        obj = instance(category, 0)
        centres = obj.mesh.triangles_center
        for i, solid in enumerate(obj.part_solids):
            sdf = ExactSDF(solid)
            on_own = np.abs(sdf.signed_distance(centres[obj.face_part == i]))
            assert np.quantile(on_own, 0.99) < 1e-4, f"{category}/{obj.parts[i].name}"


def test_every_action_is_offered_by_at_least_two_categories():
    for action in ACTIONS:
        offering = [c for c, parts in PART_AFFORDANCES.items() if any(action in a for a in parts.values())]
        assert len(offering) >= 2, f"{AFFORDANCES[action]} only on {offering}"
    assert all(a in ACTIONS for parts in PART_AFFORDANCES.values() for aff in parts.values() for a in aff)


def test_every_category_offers_two_actions_except_the_knife():
    for category, parts in PART_AFFORDANCES.items():
        actions = {a for aff in parts.values() for a in aff}
        assert len(actions) >= (1 if category == "knife" else 2), category


def test_every_part_in_the_table_appears_in_some_instance():
    """Variant parts (faucet lever or knob) are reachable from the parameter draw."""
    for category, table in PART_AFFORDANCES.items():
        seen = set()
        for seed in range(12):
            seen |= set(generate(category, np.random.default_rng(seed)).part_names)
        assert seen == set(table), category


def test_part_affordance_table_is_multi_hot_with_null_for_bare_parts():
    obj = instance("faucet", 0)
    table = obj.part_affordances
    assert table.shape == (len(obj.parts), NUM_CLASSES) and table.dtype == bool
    for row, part in zip(table, obj.parts):
        expected = set(part.affordances) or {NULL}
        assert set(np.flatnonzero(row)) == expected
    assert obj.part_primary[obj.part_index("spout")] == NULL


def test_surface_samples_are_deterministic_on_the_surface_and_labelled_by_their_face():
    obj = instance("mug", 0)
    a = sample_surface(obj, 5000, np.random.default_rng(3))
    b = sample_surface(obj, 5000, np.random.default_rng(3))
    for x, y in zip(a, b):
        assert x.tobytes() == y.tobytes()
    points, normals, part = a
    assert points.dtype == normals.dtype == np.float32 and part.dtype == np.int16 and points.shape == (5000, 3)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-5)
    sdf = grid("mug", 0)
    assert np.abs(sdf.signed_distance(points)).max() < 5e-5  # float32 open3d
    # Each point's part is the part of the face it lies on.
    face = sdf.closest_faces(points)
    assert np.mean(obj.face_part[face] == part) > 0.995  # points on a shared edge may pick either face
    labels = point_affordance(obj, part)
    assert np.array_equal(labels, obj.part_primary[part])
    assert np.array_equal(point_affordance_multihot(obj, part), obj.part_affordances[part])
    handle = obj.part_index("handle")
    assert set(np.unique(labels[part == handle])) == {PART_AFFORDANCES["mug"]["handle"][0]}


def test_surface_samples_are_area_weighted():
    obj = instance("pot", 0)
    _, _, part = sample_surface(obj, 40_000, np.random.default_rng(0))
    area = np.bincount(obj.face_part, weights=obj.mesh.area_faces, minlength=len(obj.parts))
    share = np.bincount(part, minlength=len(obj.parts)) / len(part)
    np.testing.assert_allclose(share, area / area.sum(), atol=0.01)


@pytest.mark.parametrize("category", ["mug", "scissors", "knife", "handle-bottle"])
def test_sdf_grid_sign_agrees_with_exact_inside_test_away_from_the_surface(category):
    sdf = grid(category, 0)
    rng = np.random.default_rng(0)
    points = rng.uniform(sdf.lo, sdf.hi, (20_000, 3)).astype(np.float32)
    # Plus points just inside and outside the surface, where a sign error would matter.
    surf, normal, _ = sample_surface(instance(category, 0), 5000, rng)
    offsets = rng.choice([-1.0, 1.0], (5000, 1)) * rng.uniform(0.001, 0.01, (5000, 1))
    points = np.concatenate([points, surf + (normal * offsets).astype(np.float32)])
    exact = sdf.signed_distance(points)
    away = np.abs(exact) > sdf.pitch
    inside = sdf.contains(points[away])
    assert inside.any() and (~inside).any()
    values = sdf(torch.from_numpy(points[away])).numpy()
    assert np.array_equal(values < 0, inside)


@pytest.mark.parametrize("category", ["mug", "scissors", "keyboard"])
def test_sdf_grid_is_within_a_millimetre_or_two_of_exact_near_the_surface(category):
    sdf, rng = grid(category, 0), np.random.default_rng(1)
    surf, normal, _ = sample_surface(instance(category, 0), 10_000, rng)
    points = surf + normal * rng.uniform(-0.005, 0.005, (len(surf), 1)).astype(np.float32)
    error = np.abs(sdf(torch.from_numpy(points)).numpy() - sdf.signed_distance(points))
    assert error.mean() < 0.0005 and error.max() < 0.003


def test_sdf_is_differentiable_with_gradient_along_the_surface_normal():
    sdf, rng = grid("mug", 0), np.random.default_rng(2)
    surf, normal, _ = sample_surface(instance("mug", 0), 2000, rng)
    points = torch.from_numpy(surf + 0.004 * normal).reshape(4, 500, 3).double().requires_grad_(True)
    values = sdf(points)
    assert values.shape == (4, 500) and values.dtype == torch.float64
    values.sum().backward()
    grad = points.grad.reshape(-1, 3).numpy()
    # Where the sample is the nearest surface point, the true SDF gradient is its normal.
    clear = np.abs(sdf.signed_distance(surf + 0.004 * normal) - 0.004) < 1e-4
    cosine = np.einsum("ij,ij->i", grad, normal)[clear] / np.linalg.norm(grad[clear], axis=1)
    assert clear.mean() > 0.8 and np.median(cosine) > 0.99 and np.mean(cosine > 0.9) > 0.97


def test_sdf_outside_the_grid_keeps_growing_with_distance():
    sdf = grid("jar", 0)
    far = torch.tensor([[0.0, 0.0, sdf.hi[2] + 0.1], [0.0, 0.0, sdf.hi[2] + 0.2]], requires_grad=True)
    values = sdf(far)
    exact = sdf.signed_distance(far.detach().numpy())
    np.testing.assert_allclose(values.detach().numpy(), exact, atol=0.002)
    values.sum().backward()
    np.testing.assert_allclose(far.grad[:, 2].numpy(), 1.0, atol=1e-5)


def test_vhacd_second_call_reuses_the_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("GRASPLINE_CACHE", str(tmp_path))
    calls = []
    real = physics.pybullet.vhacd

    def counting(*args, **kwargs):
        calls.append(args)
        return real(*args, **kwargs)

    monkeypatch.setattr(physics.pybullet, "vhacd", counting)
    mesh = instance("bottle", 0).mesh
    first = physics.vhacd(mesh)
    assert first.parent == tmp_path / "vhacd" and len(calls) == 1
    monkeypatch.setattr(physics.pybullet, "vhacd", lambda *a, **k: pytest.fail("recomputed a cached decomposition"))
    assert physics.vhacd(mesh) == first
    pieces = physics.convex_parts(mesh)
    assert pieces and all(p.is_watertight and p.volume > 0 for p in pieces)


def test_convex_decomposition_keeps_handle_openings_open(tmp_path, monkeypatch):
    """Per-part pieces stay within a few mm of the surface: no hull spans a pot's side-handle hole."""
    monkeypatch.setenv("GRASPLINE_CACHE", str(tmp_path))
    obj = instance("pot", 0)
    assert obj.params["long_handle"] == 0
    pieces = physics.convex_decomposition(obj)
    sdf, rng = grid("pot", 0), np.random.default_rng(0)
    inner = []  # points inside each piece: from its centroid part-way to its vertices
    for piece in pieces:
        centre = piece.vertices.mean(0)
        corner = piece.vertices[rng.integers(0, len(piece.vertices), 300)]
        inner.append(centre + (corner - centre) * rng.random((300, 1)))
    inner = np.concatenate(inner)
    assert sdf.signed_distance(inner).max() < 0.005


def test_export_obj_round_trips_vertices_and_faces(tmp_path):
    mesh = instance("knife", 0).mesh
    path = physics.export_obj(mesh, tmp_path / "knife.obj")
    (loaded,) = physics.load_obj_parts(path)
    assert np.array_equal(loaded.faces, mesh.faces)
    np.testing.assert_allclose(loaded.vertices, mesh.vertices, atol=1e-7)


def _opening(sdf, start, direction, length, step=0.0005):
    """The last free stretch between two solid stretches along a ray: (entry, exit) points."""
    t = np.arange(0.0, length, step)
    points = start + t[:, None] * direction
    inside = sdf.contains(points.astype(np.float32))
    change = np.flatnonzero(np.diff(inside.astype(np.int8)))
    gaps = [(a + 1, b) for a, b in zip(change[:-1], change[1:]) if not inside[a + 1] and inside[a]]
    a, b = gaps[-1]
    return points[a], points[b]


def _free_run(sdf, start, direction, length=0.3, step=0.0005):
    t = np.arange(0.0, length, step)
    inside = sdf.contains((start + t[:, None] * direction).astype(np.float32))
    return t[np.argmax(inside)] if inside.any() else length


@pytest.mark.parametrize("category, min_vertical", [("mug", 0.028), ("handle-bottle", 0.055)])
def test_handle_opening_admits_fingers(category, min_vertical):
    """A 20 mm finger fits between body and handle; the opening is tall enough for 1 (mug) or 3 fingers."""
    for seed in SEEDS:
        obj, sdf = instance(category, seed), ExactSDF(instance(category, seed).mesh)
        handle = obj.mesh.vertices[np.unique(obj.mesh.faces[obj.face_part == obj.part_index("handle")])]
        body = obj.mesh.vertices[np.unique(obj.mesh.faces[obj.face_part == obj.part_index("body")])]
        axis = 0.5 * (body.min(0) + body.max(0))
        start = np.array([axis[0], axis[1], 0.5 * (handle[:, 2].min() + handle[:, 2].max())])
        entry, exit_ = _opening(sdf, start, np.array([1.0, 0, 0]), obj.mesh.bounds[1, 0] - start[0])
        middle = 0.5 * (entry + exit_)
        assert exit_[0] - entry[0] >= 0.020, f"{category} seed {seed}"
        assert sdf.signed_distance(middle[None].astype(np.float32))[0] >= 0.0095
        up, down = _free_run(sdf, middle, np.array([0, 0, 1.0])), _free_run(sdf, middle, np.array([0, 0, -1.0]))
        assert up + down >= min_vertical, f"{category} seed {seed}: {up + down:.3f}"


def test_sdf_grid_nodes_are_exact_within_a_centimetre_of_the_surface_and_signed_right_beyond():
    sdf = grid("pot", 0)
    nz, ny, nx = sdf.values.shape[2:]
    rng = np.random.default_rng(2)
    idx = np.stack([rng.integers(0, n, 30_000) for n in (nx, ny, nz)], 1)
    nodes = (sdf.lo + idx * sdf.pitch).astype(np.float32)
    stored = sdf.values[0, 0].numpy()[idx[:, 2], idx[:, 1], idx[:, 0]]
    exact = sdf.signed_distance(nodes)
    # The reference sign far from the surface is a 3-ray vote: the single ray behind open3d's signed
    # distance can graze an edge and flip it (1 node in 25,000 here on one CPU model, none on another).
    reference = np.where(sdf.contains(nodes), -1.0, 1.0) * np.abs(exact)
    near = np.abs(exact) < 0.01
    assert near.sum() > 1000 and (~near).sum() > 1000
    np.testing.assert_allclose(stored[near], exact[near], atol=1e-6)
    assert np.array_equal(stored[~near] < 0, reference[~near] < 0)
    assert np.abs(stored[~near] - reference[~near]).max() < sdf.COARSEN * sdf.pitch * np.sqrt(3) / 2
