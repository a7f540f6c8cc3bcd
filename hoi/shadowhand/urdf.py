"""Write a URDF of the compiled ShadowHand MJCF (plus its STLs and license) into the graspline cache.

The URDF tree is the MJCF's: base link = forearm, one revolute joint per other link, link frames =
MuJoCo body frames, so a link pose read from PyBullet (`getLinkState(...)[4:6]`, the URDF link frame)
equals the MuJoCo body pose. Collision shapes are the MJCF's capsules, boxes and the forearm's convex
mesh; visuals are the original STLs. Inertials are MuJoCo's (a link without one would get 1 kg in
PyBullet). MuJoCo's joint armature (rotor inertia, 1e-3 kg m^2: 100x a finger link's own inertia) is
folded into the link inertia as a thin rotor disk on the joint axis (axial moment = armature,
transverse = armature / 2, so the tensor stays physical for PyBullet's check). PyBullet has no
armature, and without it the MJCF damping on 1e-5 kg m^2 links is unstable at PyBullet's default
1/240 s step (measured: joints then oscillate by 0.5 rad). Not carried over: the tendons (see
`ShadowHand.couple` and the gear constraints in `bullet.py`) and the actuators' gains.
"""
import hashlib
import os
import tempfile
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np
from scipy.spatial.transform import Rotation

from hoi.cache import cache_dir
from hoi.shadowhand.mjcf import Collision, HandSpec, Visual

CONVERTER_VERSION = "3"  # bump when the URDF written below changes
URDF_NAME = "shadowhand.urdf"
VELOCITY_LIMIT = 10.0  # rad/s; the MJCF has none but URDF requires one (PyBullet does not enforce it)


def urdf_path(spec: HandSpec) -> Path:
    """The cached URDF for `spec`, written on first use (safe under concurrent writers)."""
    key = hashlib.sha256(f"{spec.source_hash}:{CONVERTER_VERSION}".encode()).hexdigest()[:16]
    folder = cache_dir("shadowhand", key)
    target = folder / URDF_NAME
    if target.is_file():
        return target
    files = {v.file for v in spec.visuals} | {c.mesh.file for c in spec.collisions if c.mesh}
    for src in sorted(files) + [spec.license_file]:  # LICENSE.md must stay beside the derived files
        _atomic_write(folder / src.name, src.read_bytes())
    _atomic_write(target, to_urdf(spec).encode())  # written last: its presence marks the entry complete
    return target


def _atomic_write(path: Path, data: bytes) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.replace(tmp, path)


def _num(values) -> str:
    return " ".join(f"{v:.12g}" for v in np.round(np.asarray(values, dtype=float), 12) + 0.0)


def _origin(pos, quat_wxyz) -> str:
    w, x, y, z = quat_wxyz
    rpy = Rotation.from_quat([x, y, z, w]).as_euler("xyz")  # URDF rpy: R = Rz(y) Ry(p) Rx(r), extrinsic
    return f'<origin xyz="{_num(pos)}" rpy="{_num(rpy)}"/>'


def _mesh(visual: Visual) -> str:
    return (f'{_origin(visual.pos, visual.quat)}<geometry><mesh filename={quoteattr(visual.file.name)} '
            f'scale="{_num(visual.scale)}"/></geometry>')


def _collision(c: Collision) -> str:
    if c.kind == "mesh":
        body = _mesh(c.mesh)  # PyBullet collides a mesh of a moving link as its convex hull, as MuJoCo
    else:
        body = _origin(c.pos, c.quat)
        if c.kind == "capsule":  # PyBullet's URDF parser reads <capsule>; length = cylinder part
            body += f'<geometry><capsule radius="{c.size[0]:.12g}" length="{2 * c.size[1]:.12g}"/></geometry>'
        else:
            body += f'<geometry><box size="{_num(2 * c.size)}"/></geometry>'
    return f'    <collision name="{c.name}">{body}</collision>'


def _inertia(spec: HandSpec, link) -> np.ndarray:
    """(3, 3) inertia in the link's inertial frame, plus the joint's armature as a rotor disk."""
    inertia = np.diag(link.inertia)
    if link.joint >= 0:
        joint = spec.joints[link.joint]
        w, x, y, z = link.iquat
        axis = Rotation.from_quat([x, y, z, w]).inv().apply(joint.axis)  # into the inertial frame
        disk = 0.5 * (np.eye(3) + np.outer(axis, axis))  # moments: 1 along the axis, 1/2 across
        inertia = inertia + joint.armature * disk
    return inertia


def to_urdf(spec: HandSpec) -> str:
    lines = ['<?xml version="1.0"?>', "<!-- Converted from the gymnasium-robotics ShadowHand MJCF by "
             f"graspline (converter {CONVERTER_VERSION}). See LICENSE.md, kept beside this file. -->",
             '<robot name="shadowhand">', '  <material name="hand"><color rgba="0.8 0.8 0.8 1"/></material>']
    for i, link in enumerate(spec.links):
        lines.append(f'  <link name="{link.name}">')
        inertia = _inertia(spec, link)
        (ixx, ixy, ixz), (_, iyy, iyz), (_, _, izz) = inertia
        lines.append(f'    <inertial>{_origin(link.ipos, link.iquat)}<mass value="{link.mass:.12g}"/>'
                     f'<inertia ixx="{ixx:.12g}" iyy="{iyy:.12g}" izz="{izz:.12g}" ixy="{ixy:.12g}" '
                     f'ixz="{ixz:.12g}" iyz="{iyz:.12g}"/></inertial>')
        lines += [f'    <visual>{_mesh(v)}<material name="hand"/></visual>' for v in spec.visuals if v.link == i]
        lines += [_collision(c) for c in spec.collisions if c.link == i]
        lines.append("  </link>")
    for link in spec.links:
        if link.parent < 0:
            continue
        if link.joint < 0:
            raise ValueError(f"link {link.name} is welded to its parent; the converter expects a hinge")
        j = spec.joints[link.joint]
        lines += [f'  <joint name="{j.name}" type="revolute">',
                  f'    <parent link="{spec.links[link.parent].name}"/><child link="{link.name}"/>',
                  f'    {_origin(link.pos, link.quat)}<axis xyz="{_num(j.axis)}"/>',
                  f'    <limit lower="{j.lower:.12g}" upper="{j.upper:.12g}" effort="{j.effort:.12g}" '
                  f'velocity="{VELOCITY_LIMIT:g}"/>',
                  f'    <dynamics damping="{j.damping:.12g}" friction="{j.frictionloss:.12g}"/>',
                  "  </joint>"]
    lines.append("</robot>")
    return "\n".join(lines) + "\n"
