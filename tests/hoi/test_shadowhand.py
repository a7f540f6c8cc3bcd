import math

import numpy as np
import pybullet as p
import pytest
import torch
import trimesh
from scipy.spatial import Delaunay
from scipy.spatial.transform import Rotation

from hoi.shadowhand import (
    KEYPOINT_NAMES,
    ShadowHand,
    axis_angle_to_matrix,
    collision,
    matrix_to_rot6d,
    mjcf,
    rot6d_to_matrix,
    surface,
    urdf,
)
from hoi.shadowhand import hand as hand_module
from hoi.shadowhand.bullet import BulletHand


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    with pytest.MonkeyPatch.context() as mp:
        root = tmp_path_factory.mktemp("cache")
        mp.setenv("GRASPLINE_CACHE", str(root))
        hand_module._load.cache_clear()
        yield root
    hand_module._load.cache_clear()


@pytest.fixture(scope="module")
def hand(cache):
    return ShadowHand.load()


@pytest.fixture
def client():
    cid = p.connect(p.DIRECT)
    yield cid
    p.disconnect(cid)


def random_palms(n, seed):
    rot = torch.tensor(Rotation.random(n, random_state=seed).as_matrix(), dtype=torch.float32)
    trans = torch.tensor(np.random.default_rng(seed).uniform(-1, 1, (n, 3)), dtype=torch.float32)
    return trans, rot


def test_model_has_the_mjcf_joints_in_order_with_their_limits(hand):
    model = mjcf.load_spec()
    assert hand.joint_names[:6] == ("WRJ1", "WRJ0", "FFJ3", "FFJ2", "FFJ1", "FFJ0")
    assert len(hand.joint_names) == 24 and len(hand.link_names) == 25 and hand.link_names[0] == "forearm"
    assert hand.joint_names == tuple(j.name for j in model.joints)
    assert torch.equal(hand.lower, torch.tensor([j.lower for j in model.joints], dtype=torch.float32))
    assert hand.upper[hand.joint_names.index("THJ4")] == pytest.approx(1.047)
    assert len(hand.reduced_joint_names) == 20 and "FFJ0" not in hand.reduced_joint_names


def test_urdf_is_cached_once_with_the_license_beside_every_file(hand, cache):
    folder = hand.urdf_path.parent
    assert folder.parent == cache / "shadowhand"
    files = {f.name for f in folder.iterdir()}
    assert "LICENSE.md" in files and urdf.URDF_NAME in files and "palm.stl" in files
    assert "Apache License" in (folder / "LICENSE.md").read_text()
    stamp = hand.urdf_path.stat().st_mtime_ns
    assert urdf.urdf_path(mjcf.load_spec()) == hand.urdf_path
    assert hand.urdf_path.stat().st_mtime_ns == stamp  # reused, not rewritten


def test_pybullet_loads_urdf_with_mjcf_limits_damping_and_masses(hand, client):
    body = p.loadURDF(str(hand.urdf_path), flags=p.URDF_USE_INERTIA_FROM_FILE, physicsClientId=client)
    spec = mjcf.load_spec()
    assert p.getNumJoints(body, physicsClientId=client) == 24
    for j, joint in enumerate(spec.joints):
        info = p.getJointInfo(body, j, physicsClientId=client)
        assert info[1].decode() == joint.name and info[2] == p.JOINT_REVOLUTE
        assert (info[8], info[9], info[6]) == pytest.approx((joint.lower, joint.upper, joint.damping))
        assert info[10] > 0  # effort
    masses = [p.getDynamicsInfo(body, i, physicsClientId=client)[0] for i in range(-1, 24)]
    assert masses == pytest.approx([link.mass for link in spec.links])  # none left at PyBullet's 1 kg
    shapes = {d[2] for i in range(-1, 24) for d in p.getCollisionShapeData(body, i, physicsClientId=client)}
    assert {p.GEOM_CAPSULE, p.GEOM_BOX, p.GEOM_MESH} <= shapes


def test_torch_fk_matches_pybullet_link_frames_on_100_random_configurations(hand, client):
    body = p.loadURDF(str(hand.urdf_path), useFixedBase=True, flags=p.URDF_USE_INERTIA_FROM_FILE,
                      physicsClientId=client)
    n = 100
    q = hand.sample_joints(n, torch.Generator().manual_seed(0))
    q[:50] = hand.lower + (hand.upper - hand.lower) * torch.rand(50, 24, generator=torch.Generator().manual_seed(1))
    trans, rot = random_palms(n, 2)
    poses = hand.forward_kinematics(trans, rot, q)
    in_base = torch.linalg.inv(poses[:, :1].double()) @ poses.double()  # PyBullet's base sits at the origin
    worst_pos, worst_rot = 0.0, 0.0
    for b in range(n):
        for j in range(24):
            p.resetJointState(body, j, float(q[b, j]), physicsClientId=client)
        for j in range(24):
            state = p.getLinkState(body, j, computeForwardKinematics=True, physicsClientId=client)
            link = hand.link_names.index(p.getJointInfo(body, j, physicsClientId=client)[12].decode())
            worst_pos = max(worst_pos, np.abs(np.array(state[4]) - in_base[b, link, :3, 3].numpy()).max())
            worst_rot = max(worst_rot, np.abs(Rotation.from_quat(state[5]).as_matrix()
                                              - in_base[b, link, :3, :3].numpy()).max())
    assert worst_pos < 1e-4 and worst_rot < 1e-4
    palm = hand.link_names.index("palm")
    assert torch.allclose(poses[:, palm, :3, 3], trans) and torch.allclose(poses[:, palm, :3, :3], rot, atol=1e-6)


def test_bullet_hand_puts_the_palm_where_torch_fk_does(hand, client):
    trans, rot = random_palms(3, 5)
    q = hand.sample_joints(3, torch.Generator().manual_seed(3))
    poses = hand.forward_kinematics(trans, rot, q).double().numpy()
    assert np.array_equal(hand.base_pose(trans, rot, q).double().numpy(), poses[:, 0])
    for b in range(3):
        palm = poses[b, hand.link_names.index("palm")]
        bullet = BulletHand(hand, client, palm, q[b].numpy(), use_fixed_base=b == 0)
        assert np.abs(bullet.link_poses() - poses[b]).max() < 1e-5
        assert np.abs(bullet.joint_positions() - q[b].numpy()).max() < 1e-6


def test_bullet_hand_tracks_position_targets_with_distal_joints_following_their_gear(hand, client):
    q = hand.sample_joints(1, torch.Generator().manual_seed(4))[0]
    bullet = BulletHand(hand, client, np.eye(4), np.zeros(24), use_fixed_base=True)
    p.setGravity(0, 0, -9.81, physicsClientId=client)
    target = q.numpy().copy()
    distal = [d for d, _ in hand.coupled]
    target[distal] = 0.0  # ignored: the gears drive the distal joints
    bullet.set_targets(target)
    for _ in range(480):
        p.stepSimulation(physicsClientId=client)
    reached = bullet.joint_positions()
    assert np.abs(reached - q.numpy()).max() < 0.01  # the distal joints too: `couple` is the gear's relation


def test_hand_collisions_with_a_floor_can_be_switched_off(hand, client):
    floor = p.createMultiBody(0, p.createCollisionShape(p.GEOM_PLANE, physicsClientId=client), physicsClientId=client)
    palm = np.eye(4)
    palm[2, 3] = 0.05  # palm up, the forearm reaching down through the floor
    bullet = BulletHand(hand, client, palm, np.zeros(24), self_collision=True)
    bullet.set_collision_with(floor, enabled=False)
    p.stepSimulation(physicsClientId=client)
    assert not p.getContactPoints(bullet.body, floor, physicsClientId=client)
    bullet.set_collision_with(floor, enabled=True)
    p.stepSimulation(physicsClientId=client)
    assert p.getContactPoints(bullet.body, floor, physicsClientId=client)


def test_sampled_clamped_and_coupled_joints_stay_within_limits(hand):
    q = hand.sample_joints(2000, torch.Generator().manual_seed(0))
    assert (q >= hand.lower).all() and (q <= hand.upper).all()
    wild = 5 * torch.randn(2000, 24, generator=torch.Generator().manual_seed(1))
    for out in (hand.clamp(wild), hand.couple(wild), hand.expand(hand.reduce(wild))):
        assert (out >= hand.lower).all() and (out <= hand.upper).all()


def test_coupling_sets_each_distal_j0_to_1_1418_times_its_j1_inside_the_mjcf_band(hand):
    assert [(hand.joint_names[d], hand.joint_names[m]) for d, m in hand.coupled] == [
        ("FFJ0", "FFJ1"), ("MFJ0", "MFJ1"), ("RFJ0", "RFJ1"), ("LFJ0", "LFJ1")]
    assert hand.coupling_coef[0].tolist() == pytest.approx([0.00705, -0.00805])
    assert hand.coupling_range[0].tolist() == pytest.approx([-0.001, 0.001])
    wild = 3 * torch.randn(4000, 24, generator=torch.Generator().manual_seed(2))
    q = hand.couple(wild)
    distal, middle = [d for d, _ in hand.coupled], [m for _, m in hand.coupled]
    assert torch.allclose(q[:, distal], 0.00805 / 0.00705 * q[:, middle], atol=1e-6)
    assert hand.tendon_lengths(q).abs().max() < 1e-7  # the centre of the +-1 mm band
    assert q[:, middle].max() == pytest.approx(1.571 * 0.00705 / 0.00805, abs=1e-6)  # J0 at its limit
    assert torch.equal(hand.couple(q), q)  # a projection
    assert torch.equal(hand.expand(hand.reduce(q)), q)


def test_gradients_of_keypoints_and_surface_points_are_finite_for_joints_and_root(hand):
    q = hand.reduce(hand.sample_joints(8, torch.Generator().manual_seed(0))).requires_grad_()
    trans = torch.zeros(8, 3, requires_grad=True)
    r6 = matrix_to_rot6d(torch.eye(3).expand(8, 3, 3)).clone().requires_grad_()
    aa = torch.zeros(8, 3, requires_grad=True)  # zero angle: the Taylor branch
    rot = rot6d_to_matrix(r6) @ axis_angle_to_matrix(aa)
    poses = hand.forward_kinematics(trans, rot, hand.expand(q))
    loss = hand.keypoints(poses).square().sum() + hand.surface_points(poses).square().sum() \
        + (hand.surface_normals(poses) * torch.tensor([0.3, -0.5, 0.8])).sum()
    loss.backward()
    for grad in (q.grad, trans.grad, r6.grad, aa.grad):
        assert torch.isfinite(grad).all() and grad.abs().sum() > 0


def test_keypoints_are_the_wrist_joint_centres_and_tips_in_documented_order(hand):
    assert len(KEYPOINT_NAMES) == 21
    assert KEYPOINT_NAMES[:5] == ("wrist", "thumb_cmc", "thumb_mcp", "thumb_ip", "thumb_tip")
    assert KEYPOINT_NAMES[5:9] == ("index_mcp", "index_pip", "index_dip", "index_tip")
    trans, rot = random_palms(4, 7)
    q = hand.sample_joints(4, torch.Generator().manual_seed(7))
    poses = hand.forward_kinematics(trans, rot, q)
    kp = hand.keypoints(poses)
    assert kp.shape == (4, 21, 3) and torch.allclose(kp[:, 0], trans)  # the wrist is the palm origin
    links = hand.link_names
    for name, link in (("index_pip", "ffmiddle"), ("little_mcp", "lfknuckle"), ("thumb_mcp", "thhub")):
        assert torch.allclose(kp[:, KEYPOINT_NAMES.index(name)], poses[:, links.index(link), :3, 3])
    tip = poses[:, links.index("ffdistal")] @ torch.tensor([0, 0, 0.026, 1.0])
    assert torch.allclose(kp[:, KEYPOINT_NAMES.index("index_tip")], tip[:, :3], atol=1e-6)
    rest = hand.keypoints(hand.forward_kinematics(torch.zeros(1, 3), torch.eye(3)[None], torch.zeros(1, 24)))[0]
    for f in range(5):  # at rest every finger's chain runs away from the wrist
        assert (rest[1 + 4 * f: 5 + 4 * f].norm(dim=-1).diff() > 0).all()


def test_surface_points_are_a_fixed_seeded_area_weighted_sample_on_the_link_meshes(hand):
    again = ShadowHand.load()
    assert torch.equal(again.surface.points, hand.surface.points)
    other = ShadowHand.load(n_surface_points=300, seed=1)
    assert other.surface.points.shape == (300, 3) and hand.surface.points.shape == (1000, 3)
    assert not torch.equal(surface.sample_surface(mjcf.load_spec(), 1000, seed=1).points.float(), hand.surface.points)
    meshes = surface.link_meshes(mjcf.load_spec())
    for link in (hand.link_names.index("palm"), hand.link_names.index("ffdistal")):
        on = hand.surface.link == link
        _, dist, _ = trimesh.proximity.closest_point(meshes[link], hand.surface.points[on].double().numpy())
        assert dist.max() < 1e-6
        share = on.float().mean().item()
        assert share == pytest.approx(meshes[link].area / sum(m.area for m in meshes.values()), abs=2e-3)
    assert hand.link_names.index("forearm") not in hand.surface.link.tolist()
    normals = hand.surface.normals
    assert torch.allclose(normals.norm(dim=-1), torch.ones(len(normals)), atol=1e-5)
    contact = hand.contact_indices
    palm_side = normals[hand.surface.link == hand.link_names.index("palm")][:, 1] < -0.5
    assert 50 < len(contact) < 500 and palm_side.any()


def test_signed_distance_matches_brute_force_on_a_capsule_and_a_box(hand):
    gen = torch.Generator().manual_seed(0)
    h64 = hand.to(dtype=torch.float64)
    trans, rot = random_palms(1, 9)
    poses = h64.forward_kinematics(trans.double(), rot.double(), h64.sample_joints(1, gen))
    prims = h64.primitives
    prim_rot, prim_pos = collision.primitive_poses(prims, poses)
    for name in ("C_ffproximal", "C_palm0"):
        k = prims.names.index(name)
        size = prims.size[k]
        local = (torch.rand(400, 3, generator=gen, dtype=torch.float64) * 2 - 1) * (size.max() + 0.01)
        if prims.kinds[k] == "capsule":  # inside: nearer than the radius to some point of the axis
            r, h = size[0].item(), size[1].item()
            shape = trimesh.creation.capsule(height=2 * h, radius=r, count=[96, 96])
            axis = torch.stack([torch.zeros(2001), torch.zeros(2001), torch.linspace(-h, h, 2001)], -1).double()
            inside = torch.cdist(local, axis).amin(1) < r
        else:
            shape = trimesh.creation.box(extents=2 * size.numpy())
            inside = (local.abs() < size).all(-1)
        dense = torch.tensor(trimesh.sample.sample_surface_even(shape, 40000, seed=0)[0])
        world = local @ prim_rot[0, k].T + prim_pos[0, k]
        sdf = collision.primitive_distances(prims, poses, world[None])[0, :, k]
        assert torch.equal(sdf < 0, inside) and 0 < inside.sum() < len(inside)
        assert torch.allclose(sdf.abs(), torch.cdist(local, dense).amin(1), atol=1e-3)  # dense-sample spacing


def test_signed_distance_of_the_forearm_hull_agrees_with_its_inside_test(hand):
    prims = hand.to(dtype=torch.float64).primitives
    k = prims.names.index("C_forearm")
    spec = mjcf.load_spec()
    vertices = next(c.vertices for c in spec.collisions if c.name == "C_forearm")
    local = torch.tensor(np.random.default_rng(0).uniform(vertices.min(0) - 0.02, vertices.max(0) + 0.02, (4000, 3)))
    sdf = collision.local_sdf(prims, local[:, None].expand(-1, len(prims.names), -1))[:, k]
    inside = torch.tensor(Delaunay(vertices).find_simplex(local.numpy()) >= 0)
    certain = sdf.abs() > 1e-3  # the merged planes may bulge out by < 1 mm
    assert torch.equal((sdf < 0)[certain], inside[certain]) and certain.float().mean() > 0.9


def test_signed_distance_is_min_over_primitives_differentiable_and_negative_inside(hand):
    trans, rot = random_palms(2, 3)
    q = hand.sample_joints(2, torch.Generator().manual_seed(3)).requires_grad_()
    poses = hand.forward_kinematics(trans, rot, q)
    _, centres = collision.primitive_poses(hand.primitives, poses)
    points = torch.cat([centres[:, 1:-1], trans[:, None] + 0.3 * torch.randn(2, 50, 3)], 1).detach().requires_grad_()
    sdf = hand.signed_distance(points, poses)
    assert sdf.shape == (2, points.shape[1]) and (sdf[:, : centres.shape[1] - 2] < 0).all()
    assert torch.equal(hand.inside(points, poses), sdf < 0)
    assert torch.allclose(hand.signed_distance(points, poses, forearm=False)[:, :10], sdf[:, :10])
    sdf.sum().backward()
    assert torch.isfinite(points.grad).all() and torch.isfinite(q.grad).all() and q.grad.abs().sum() > 0


def test_self_penetration_is_zero_at_rest_and_grows_when_fingers_cross(hand):
    zero = torch.zeros(1, 24)
    rest = hand.forward_kinematics(torch.zeros(1, 3), torch.eye(3)[None], zero)
    assert hand.self_penetration(rest).item() == 0
    names = hand.joint_names
    crossed = zero.clone()
    crossed[0, names.index("FFJ3")], crossed[0, names.index("MFJ3")] = -0.1, 0.1  # index against middle
    crossed.requires_grad_()
    energy = hand.self_penetration(hand.forward_kinematics(torch.zeros(1, 3), torch.eye(3)[None], crossed))
    assert energy.item() > 1e-3
    energy.sum().backward()
    grad = crossed.grad[0]
    assert torch.isfinite(grad).all()
    assert grad[names.index("FFJ3")] < 0 and grad[names.index("MFJ3")] > 0  # spreading them apart helps


def test_rotation_helpers_agree_with_scipy_and_round_trip():
    aa = torch.tensor(Rotation.random(50, random_state=1).as_rotvec())
    rot = axis_angle_to_matrix(aa)
    assert torch.allclose(rot, torch.tensor(Rotation.from_rotvec(aa.numpy()).as_matrix()), atol=1e-10)
    assert torch.allclose(rot6d_to_matrix(matrix_to_rot6d(rot)), rot, atol=1e-10)
    r = rot6d_to_matrix(torch.randn(50, 6, dtype=torch.float64))
    assert torch.allclose(r @ r.transpose(-1, -2), torch.eye(3, dtype=torch.float64).expand(50, 3, 3), atol=1e-10)
    assert torch.allclose(torch.linalg.det(r), torch.ones(50, dtype=torch.float64))
    assert torch.allclose(axis_angle_to_matrix(torch.full((3,), 1e-6)), torch.eye(3), atol=1e-5)
    assert math.isclose(float(axis_angle_to_matrix(torch.tensor([0.0, 0.0, math.pi / 2]))[1, 0]), 1.0, abs_tol=1e-6)


def test_inside_tests_only_points_near_a_primitive_and_agrees_with_the_signed_distance(hand):
    g = torch.Generator().manual_seed(3)
    q = hand.sample_joints(4, g)
    poses = hand.forward_kinematics(torch.zeros(4, 3), torch.eye(3).expand(4, 3, 3), q)
    points = (torch.rand(4, 6000, 3, generator=g) - 0.5) * torch.tensor([0.3, 0.3, 0.7]) + torch.tensor([0, 0, 0.05])
    inside = hand.inside(points, poses)
    assert inside.any() and not inside.all()
    assert torch.equal(inside, hand.signed_distance(points, poses) < 0)
    _, centre = collision.primitive_poses(hand.primitives, poses)
    far = (torch.cdist(points.to(centre.dtype), centre) > hand.primitives.reach).all(-1)
    assert far.any() and not (hand.signed_distance(points, poses) < 0)[far].any()  # the balls hold the primitives


def test_capsules_measured_in_the_world_frame_match_their_own_frames_formula(hand):
    """primitive_distances' dot-product path for capsules gives local_sdf's values (float32)."""
    trans, rot = random_palms(8, 5)
    poses = hand.forward_kinematics(trans, rot, hand.sample_joints(8, torch.Generator().manual_seed(5)))
    points = torch.randn(8, 500, 3, generator=torch.Generator().manual_seed(6)) * 0.08
    prims = hand.primitives
    fast = collision.primitive_distances(prims, poses, points)
    reference = collision.local_sdf(prims, collision.to_local(points, *collision.primitive_poses(prims, poses)))
    assert fast.shape == reference.shape == (8, 500, len(prims.names))
    assert torch.allclose(fast, reference, atol=1e-5)
