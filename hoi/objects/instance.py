"""An object instance: one watertight mesh, its named parts, and a part label per face."""
from dataclasses import dataclass, field

import manifold3d as mf
import numpy as np
import trimesh

from schemas.taxonomy import AFFORDANCES, NULL, NUM_CLASSES


@dataclass(frozen=True)
class Part:
    name: str
    affordances: tuple[int, ...]  # AffordPose ids; empty = Null

    @property
    def primary(self) -> int:
        """The per-point label of this part: its first affordance, or Null."""
        return self.affordances[0] if self.affordances else NULL

    def describe(self) -> str:
        return f"{self.name}: {', '.join(AFFORDANCES[a] for a in self.affordances) or 'Null'}"


@dataclass(frozen=True, eq=False)
class ObjectInstance:
    """`mesh` is watertight, in metres, in the object frame (see hoi.objects.categories);
    `face_part[f]` indexes `parts` for face f; `params` are the instance's sampled parameters;
    `part_solids[i]` is part i alone (its primitives' union, watertight, possibly several bodies,
    overlapping the other parts where they fuse), in the same frame - for per-part convex
    decomposition and per-part distances."""
    category: str
    mesh: trimesh.Trimesh
    parts: tuple[Part, ...]
    face_part: np.ndarray  # (F,) int16
    params: dict[str, float] = field(default_factory=dict)
    part_solids: tuple[trimesh.Trimesh, ...] = ()

    @property
    def part_names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.parts)

    def part_index(self, name: str) -> int:
        try:
            return self.part_names.index(name)
        except ValueError:
            raise KeyError(f"{self.category} has no part {name!r}; parts: {', '.join(self.part_names)}") from None

    @property
    def part_affordances(self) -> np.ndarray:
        """(n_parts, NUM_CLASSES) bool multi-hot; a part with no affordance is hot on Null."""
        table = np.zeros((len(self.parts), NUM_CLASSES), dtype=bool)
        for i, part in enumerate(self.parts):
            table[i, list(part.affordances) or [NULL]] = True
        return table

    @property
    def part_primary(self) -> np.ndarray:
        """(n_parts,) int16: the per-point label each part gives its points."""
        return np.array([p.primary for p in self.parts], dtype=np.int16)

    @property
    def actions(self) -> frozenset[int]:
        return frozenset(a for p in self.parts for a in p.affordances)


def assemble(category: str, parts: list[tuple[Part, list[mf.Manifold]]], params: dict[str, float]) -> ObjectInstance:
    """Union the primitives of all parts into one mesh, keeping for each face the part whose
    primitive it came from (manifold3d tracks every output triangle's input mesh), and move it to the
    object frame: bounding-box centre at the origin."""
    owner: dict[int, int] = {}
    solids = []
    for index, (_, primitives) in enumerate(parts):
        for primitive in primitives:
            solid = primitive.as_original()
            owner[solid.original_id()] = index
            solids.append(solid)
    union = _union(category, solids, params)
    out = union.to_mesh64()
    vertices = np.asarray(out.vert_properties, dtype=np.float64)[:, :3]
    faces = np.asarray(out.tri_verts, dtype=np.int64)
    run_index = np.asarray(out.run_index, dtype=np.int64) // 3
    run_part = [owner[int(i)] for i in np.asarray(out.run_original_id)]
    face_part = np.repeat(np.asarray(run_part, dtype=np.int16), np.diff(run_index))
    shift = 0.5 * (vertices.min(axis=0) + vertices.max(axis=0))
    mesh = trimesh.Trimesh(vertices - shift, faces, process=False)
    if len(face_part) != len(faces):
        raise ValueError(f"{category}: {len(face_part)} face labels for {len(faces)} faces")
    if not mesh.is_watertight or not mesh.volume > 0:
        raise ValueError(f"{category}: mesh not watertight with positive volume "
                         f"(watertight={mesh.is_watertight}, volume={mesh.volume:.3g}) with params {params}")
    if len(union.decompose()) != 1:
        raise ValueError(f"{category}: parts do not fuse into one body with params {params}")
    empty = [p.name for i, (p, _) in enumerate(parts) if not np.any(face_part == i)]
    if empty:
        raise ValueError(f"{category}: parts {empty} are buried in the union with params {params}")
    part_solids = tuple(_to_trimesh(_union(category, primitives, params), shift) for _, primitives in parts)
    return ObjectInstance(category, mesh, tuple(p for p, _ in parts), face_part, dict(params), part_solids)


def _union(category: str, solids: list[mf.Manifold], params: dict[str, float]) -> mf.Manifold:
    union = mf.Manifold.batch_boolean(solids, mf.OpType.Add)
    if union.status() != mf.Error.NoError:
        raise ValueError(f"{category}: union failed ({union.status()}) with params {params}")
    return union


def _to_trimesh(solid: mf.Manifold, shift: np.ndarray) -> trimesh.Trimesh:
    out = solid.to_mesh64()
    vertices = np.asarray(out.vert_properties, dtype=np.float64)[:, :3] - shift
    return trimesh.Trimesh(vertices, np.asarray(out.tri_verts, dtype=np.int64), process=False)
