"""Read the ShadowHand MJCF shipped with gymnasium-robotics into plain numpy records.

MuJoCo compiles the MJCF (includes, `<default>` classes, angle units, mesh re-centring), so every number
here is what MuJoCo itself simulates; nothing is parsed from the XML by hand. Frames: each link frame is
the MuJoCo body frame; quaternions are (w, x, y, z).
"""
import hashlib
import importlib.util
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

PREFIX = "robot0:"
ROOT_BODY = "forearm"  # the "hand mount" body above it is a fixed fixture of the gym scene, not hand
XML_FILES = ("robot.xml", "shared.xml", "shared_asset.xml")
# A minimal scene around the three hand files; MuJoCo resolves the includes from the assets dict.
_WRAPPER = """<mujoco><compiler angle="radian" coordinate="local"/><include file="shared.xml"/>
<asset><include file="shared_asset.xml"/></asset><worldbody><include file="robot.xml"/></worldbody></mujoco>"""
_VISUAL_GROUP, _COLLISION_GROUP = 1, 4  # classes robot0:D_Vizual and robot0:DC_Hand
_GEOM_KIND = {mujoco.mjtGeom.mjGEOM_CAPSULE: "capsule", mujoco.mjtGeom.mjGEOM_BOX: "box",
              mujoco.mjtGeom.mjGEOM_MESH: "mesh"}


@dataclass(frozen=True)
class Link:
    name: str
    parent: int  # index into HandSpec.links, -1 for the root (forearm)
    pos: np.ndarray  # (3,) body origin in the parent frame
    quat: np.ndarray  # (4,) body orientation in the parent frame, at zero joint angle
    joint: int  # index into HandSpec.joints of the hinge moving this link, -1 if none
    mass: float
    inertia: np.ndarray  # (3,) principal moments, in the frame (ipos, iquat)
    ipos: np.ndarray  # (3,)
    iquat: np.ndarray  # (4,)


@dataclass(frozen=True)
class Joint:
    name: str
    link: int
    axis: np.ndarray  # (3,) unit hinge axis in the link frame, through the link origin
    lower: float
    upper: float
    damping: float
    frictionloss: float
    armature: float  # rotor inertia MuJoCo adds to this joint's dof
    effort: float  # max |force| of the joint's position actuator; a coupled J0 takes its J1's


@dataclass(frozen=True)
class Visual:
    link: int
    file: Path  # original STL
    scale: np.ndarray  # (3,)
    pos: np.ndarray  # (3,) pose of the STL's own frame in the link frame
    quat: np.ndarray  # (4,)


@dataclass(frozen=True)
class Collision:
    name: str
    link: int
    kind: str  # "capsule" | "box" | "mesh"
    size: np.ndarray  # (3,) MuJoCo size: capsule (radius, half length, -), box half extents
    pos: np.ndarray  # (3,) geom frame in the link frame (capsule axis = geom z)
    quat: np.ndarray  # (4,)
    vertices: np.ndarray | None  # (V, 3) mesh vertices in the geom frame (MuJoCo collides their hull)
    mesh: Visual | None  # the STL and its pose, for writing the URDF


@dataclass(frozen=True)
class Coupling:
    """A fixed tendon `coef_distal * q_distal + coef_middle * q_middle` held inside [lower, upper]."""
    distal: int
    middle: int
    coef_distal: float
    coef_middle: float
    lower: float
    upper: float


@dataclass(frozen=True)
class HandSpec:
    links: tuple[Link, ...]
    joints: tuple[Joint, ...]
    visuals: tuple[Visual, ...]
    collisions: tuple[Collision, ...]
    couplings: tuple[Coupling, ...]
    sites: dict[str, tuple[int, np.ndarray]]  # name -> (link, (3,) position in the link frame)
    source_hash: str  # sha256 over every source file, in a fixed order
    license_file: Path


def asset_dir() -> Path:
    spec = importlib.util.find_spec("gymnasium_robotics")  # locate without importing (it prints)
    if spec is None or not spec.submodule_search_locations:
        raise FileNotFoundError("gymnasium-robotics is not installed; it ships the ShadowHand MJCF")
    root = Path(next(iter(spec.submodule_search_locations))) / "envs" / "assets"
    if not (root / "hand" / "robot.xml").is_file():
        raise FileNotFoundError(f"no ShadowHand MJCF at {root / 'hand'}")
    return root


def _read_sources(root: Path) -> tuple[dict[str, bytes], dict[str, Path], str]:
    files = {name: root / "hand" / name for name in XML_FILES}
    files |= {p.name: p for p in sorted((root / "stls" / "hand").glob("*.stl"))}
    files["LICENSE.md"] = root / "LICENSE.md"
    missing = [str(p) for p in files.values() if not p.is_file()]
    if missing:
        raise FileNotFoundError(f"ShadowHand asset files missing: {missing}")
    data = {name: path.read_bytes() for name, path in files.items()}
    digest = hashlib.sha256()
    for name in sorted(data):
        digest.update(name.encode() + b"\0" + hashlib.sha256(data[name]).digest())
    return data, files, digest.hexdigest()


def _name(model, kind, index) -> str:
    return getattr(model, kind)(index).name.removeprefix(PREFIX)


def _mesh_visual(model, geom, link, files) -> Visual:
    """MuJoCo re-centres mesh vertices on their centroid; undo that to place the original STL."""
    mesh = model.geom_dataid[geom]
    geom_rot, mesh_rot = np.zeros(9), np.zeros(9)
    mujoco.mju_quat2Mat(geom_rot, model.geom_quat[geom])
    mujoco.mju_quat2Mat(mesh_rot, model.mesh_quat[mesh])
    rot = geom_rot.reshape(3, 3) @ mesh_rot.reshape(3, 3).T
    pos = model.geom_pos[geom] - rot @ model.mesh_pos[mesh]
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, rot.ravel())
    path = model.mesh_pathadr[mesh]
    file = model.paths[path:].split(b"\0", 1)[0].decode()
    return Visual(link, files[file], model.mesh_scale[mesh].copy(), pos, quat)


def load_spec() -> HandSpec:
    root = asset_dir()
    data, files, source_hash = _read_sources(root)
    model = mujoco.MjModel.from_xml_string(_WRAPPER, {k: v for k, v in data.items() if k != "LICENSE.md"})

    first = next(b for b in range(model.nbody) if _name(model, "body", b) == ROOT_BODY)
    bodies = list(range(first, model.nbody))  # MuJoCo numbers bodies depth first: the subtree follows
    link_of = {b: i for i, b in enumerate(bodies)}
    joint_ids = [j for j in range(model.njnt) if model.jnt_bodyid[j] in link_of]
    joint_of = {j: i for i, j in enumerate(joint_ids)}

    links = []
    for b in bodies:
        body_joints = [j for j in joint_ids if model.jnt_bodyid[j] == b]
        if len(body_joints) > 1:
            raise ValueError(f"body {_name(model, 'body', b)} has {len(body_joints)} joints; expected ≤ 1")
        links.append(Link(
            _name(model, "body", b), link_of.get(int(model.body_parentid[b]), -1),
            model.body_pos[b].copy(), model.body_quat[b].copy(),
            joint_of[body_joints[0]] if body_joints else -1, float(model.body_mass[b]),
            model.body_inertia[b].copy(), model.body_ipos[b].copy(), model.body_iquat[b].copy()))

    effort = {int(model.actuator_trnid[a, 0]): float(np.abs(model.actuator_forcerange[a]).max())
              for a in range(model.nu)}
    couplings = _couplings(model, joint_of)
    for c in couplings:  # the tendon transmits the middle joint's actuator force to the distal joint
        effort.setdefault(joint_ids[c.distal], effort[joint_ids[c.middle]])
    joints = []
    for j in joint_ids:
        if model.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE or np.any(model.jnt_pos[j] != 0):
            raise ValueError(f"joint {_name(model, 'joint', j)}: only hinges through the body origin supported")
        dof = model.jnt_dofadr[j]
        joints.append(Joint(
            _name(model, "joint", j), link_of[int(model.jnt_bodyid[j])], model.jnt_axis[j].copy(),
            float(model.jnt_range[j, 0]), float(model.jnt_range[j, 1]), float(model.dof_damping[dof]),
            float(model.dof_frictionloss[dof]), float(model.dof_armature[dof]), effort[j]))

    visuals, collisions = [], []
    for g in range(model.ngeom):
        link = link_of.get(int(model.geom_bodyid[g]))
        if link is None:
            continue
        kind = _GEOM_KIND.get(int(model.geom_type[g]))
        if model.geom_group[g] == _VISUAL_GROUP and kind == "mesh":
            visuals.append(_mesh_visual(model, g, link, files))
        elif model.geom_group[g] == _COLLISION_GROUP:
            if kind is None:
                raise ValueError(f"collision geom {_name(model, 'geom', g)} has unsupported type")
            verts, mesh = None, None
            if kind == "mesh":
                m = model.geom_dataid[g]
                verts = model.mesh_vert[model.mesh_vertadr[m]:model.mesh_vertadr[m] + model.mesh_vertnum[m]]
                verts, mesh = verts.astype(np.float64), _mesh_visual(model, g, link, files)
            collisions.append(Collision(_name(model, "geom", g), link, kind, model.geom_size[g].copy(),
                                        model.geom_pos[g].copy(), model.geom_quat[g].copy(), verts, mesh))
        # group-1 boxes of 1 mm (V_thbase, V_thhub) are placeholders inside the thumb capsules: skipped

    sites = {_name(model, "site", s): (link_of[int(model.site_bodyid[s])], model.site_pos[s].copy())
             for s in range(model.nsite) if int(model.site_bodyid[s]) in link_of}
    return HandSpec(tuple(links), tuple(joints), tuple(visuals), tuple(collisions), couplings, sites,
                    source_hash, files["LICENSE.md"])


def _couplings(model, joint_of) -> tuple[Coupling, ...]:
    """Fixed tendons over two joints with opposite-sign coefficients tie those joints together
    (T_xxJ1c: 0.00705 q_J0 - 0.00805 q_J1 in ±0.001); same-sign pairs (J1u/J1d) only bound their sum."""
    out = []
    for t in range(model.ntendon):
        adr, num = model.tendon_adr[t], model.tendon_num[t]
        if num != 2 or not model.tendon_limited[t]:
            continue
        (j0, c0), (j1, c1) = [(int(model.wrap_objid[k]), float(model.wrap_prm[k])) for k in (adr, adr + 1)]
        if c0 * c1 >= 0 or j0 not in joint_of or j1 not in joint_of:
            continue
        if model.jnt_bodyid[j0] == model.body_parentid[model.jnt_bodyid[j1]]:
            (j0, c0), (j1, c1) = (j1, c1), (j0, c0)  # make j0 the distal joint
        if model.jnt_bodyid[j1] != model.body_parentid[model.jnt_bodyid[j0]]:
            raise ValueError(f"tendon {_name(model, 'tendon', t)} couples joints of non-adjacent links")
        lo, hi = model.tendon_range[t]
        out.append(Coupling(joint_of[j0], joint_of[j1], c0, c1, float(lo), float(hi)))
    return tuple(out)
