"""Mesh export and a cached V-HACD convex decomposition (for physics simulators)."""
import contextlib
import hashlib
import os
import sys
import tempfile
from importlib.metadata import version
from pathlib import Path

import numpy as np
import pybullet
import trimesh

from hoi.cache import cache_dir

from .instance import ObjectInstance

VHACD_RESOLUTION = 100_000  # voxels; pybullet's default (1e6) takes ~10x longer for no gain here
CONVEX_SLACK = 1.02  # a body whose convex hull is within 2% of its volume is taken as convex


def mesh_hash(mesh: trimesh.Trimesh) -> str:
    """sha256 of the mesh's vertex (float64) and face (int64) arrays: the same bytes, the same hash."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    return h.hexdigest()


def export_obj(mesh: trimesh.Trimesh, path: str | os.PathLike) -> Path:
    """Write vertices and triangles as a Wavefront OBJ (1e-7 m resolution, no normals or header)."""
    path = Path(path)
    lines = [f"v {x:.7f} {y:.7f} {z:.7f}" for x, y, z in np.asarray(mesh.vertices)]
    lines += [f"f {a} {b} {c}" for a, b, c in np.asarray(mesh.faces) + 1]
    path.write_text("\n".join(lines) + "\n")
    return path


def load_obj_parts(path: str | os.PathLike) -> list[trimesh.Trimesh]:
    """The objects (`o` groups) of an OBJ file as separate meshes; a file without groups is one."""
    vertices, groups = [], [[]]
    for line in Path(path).read_text().splitlines():
        fields = line.split()
        if not fields:
            continue
        if fields[0] == "v":
            vertices.append([float(x) for x in fields[1:4]])
        elif fields[0] == "f":
            groups[-1].append([int(f.split("/")[0]) - 1 for f in fields[1:4]])
        elif fields[0] == "o" and groups[-1]:
            groups.append([])
    vertices = np.asarray(vertices, dtype=np.float64)
    parts = []
    for faces in filter(None, groups):
        faces = np.asarray(faces, dtype=np.int64)
        used, local = np.unique(faces, return_inverse=True)
        parts.append(trimesh.Trimesh(vertices[used], local.reshape(-1, 3), process=False))
    return parts


def vhacd(mesh: trimesh.Trimesh, resolution: int = VHACD_RESOLUTION) -> Path:
    """Path of the V-HACD decomposition of `mesh` (an OBJ with one `o` group per convex piece),
    computed once per mesh content and resolution under hoi.cache.cache_dir("vhacd")."""
    key = hashlib.sha256(f"{mesh_hash(mesh)}|res={resolution}|pybullet={version('pybullet')}".encode()).hexdigest()
    folder = cache_dir("vhacd")
    out = folder / f"{key[:32]}.obj"
    if out.exists():
        return out
    with tempfile.TemporaryDirectory(dir=folder) as tmp:
        source, result, log = Path(tmp, "in.obj"), Path(tmp, "out.obj"), Path(tmp, "log.txt")
        export_obj(mesh, source)
        with _stdout_to(log.with_suffix(".stdout")):
            pybullet.vhacd(str(source), str(result), str(log), resolution=int(resolution))
        if not result.exists() or not load_obj_parts(result):
            raise RuntimeError(f"V-HACD produced no convex parts for mesh {key[:12]}; log:\n{log.read_text()[-2000:]}")
        os.replace(result, out)  # atomic: a concurrent reader sees no half-written file
    return out


@contextlib.contextmanager
def _stdout_to(path: Path):
    """Send the C library's stdout (V-HACD prints its progress there) to a file."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(path, "wb") as sink:
            os.dup2(sink.fileno(), 1)
            yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)


def convex_parts(mesh: trimesh.Trimesh, resolution: int = VHACD_RESOLUTION) -> list[trimesh.Trimesh]:
    """The convex pieces of the (cached) V-HACD decomposition of a whole mesh."""
    return load_obj_parts(vhacd(mesh, resolution))


def convex_decomposition(instance: ObjectInstance, resolution: int = VHACD_RESOLUTION) -> list[trimesh.Trimesh]:
    """Convex pieces for simulating `instance`: each connected body of each part on its own - its
    convex hull where it is (nearly) convex, else its cached V-HACD pieces. Decomposing the whole
    mesh instead lets V-HACD fill a pot's side handles or a bag's strap arch into one hull with the
    body, since their concavity is small next to the body's volume; a hand then cannot close
    around them."""
    pieces = []
    for solid in instance.part_solids:
        for body in solid.split(only_watertight=True):
            hull = body.convex_hull
            if hull.volume <= CONVEX_SLACK * body.volume:
                pieces.append(hull)
            else:
                pieces += convex_parts(body, resolution)
    return pieces
