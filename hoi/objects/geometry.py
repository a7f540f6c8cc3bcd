"""Solid primitives (manifold3d) from which the parametric objects are unioned.

Every builder returns a `manifold3d.Manifold` in metres. Curved primitives use fixed segment counts so
that a category's face count does not depend on its random size.
"""
import manifold3d as mf
import numpy as np

BODY_SEGMENTS = 64      # around a revolved body
SMALL_SEGMENTS = 40     # around a cap, knob, collar
TUBE_SIDES = 16         # around a swept tube
CORNER_SEGMENTS = 16    # per 360 degrees of a rounded profile corner
SPHERE_SEGMENTS = 12    # corner spheres of a rounded box


def revolve(profile_rz, rounding: float = 0.0, segments: int = BODY_SEGMENTS) -> mf.Manifold:
    """Revolve an outline about +z. `profile_rz` runs counter-clockwise from the axis at the bottom,
    outwards and up, back to the axis at the top (r >= 0). `rounding` fillets its corners."""
    half = np.asarray(profile_rz, dtype=np.float64)
    if np.any(half[:, 0] < 0):
        raise ValueError("revolve profile has a negative radius")
    # Mirrored about the axis, so rounding the corners does not dimple the axis points.
    mirror = half[::-1].copy()
    mirror[:, 0] *= -1
    outline = np.concatenate([half, mirror[1:-1]])
    section = mf.CrossSection([outline], mf.FillRule.NonZero)
    if rounding > 0:
        section = (section.offset(rounding, mf.JoinType.Round, circular_segments=CORNER_SEGMENTS)
                   .offset(-2 * rounding, mf.JoinType.Round, circular_segments=CORNER_SEGMENTS)
                   .offset(rounding, mf.JoinType.Round, circular_segments=CORNER_SEGMENTS))
    return mf.Manifold.revolve(section, segments)


def torus(ring_radius: float, tube_radius: float, segments: int = BODY_SEGMENTS) -> mf.Manifold:
    """A ring about +z in the plane z = 0."""
    section = mf.CrossSection.circle(tube_radius, TUBE_SIDES).translate((ring_radius, 0.0))
    return mf.Manifold.revolve(section, segments)


def _mesh_solid(vertices: np.ndarray, faces: np.ndarray) -> mf.Manifold:
    v0, v1, v2 = (vertices[faces[:, i]] for i in range(3))
    if np.einsum("ij,ij->i", v0, np.cross(v1, v2)).sum() < 0:  # inward winding: flip
        faces = faces[:, ::-1]
    solid = mf.Manifold(mf.Mesh64(np.ascontiguousarray(vertices, np.float64),
                                  np.ascontiguousarray(faces, np.uint64)))
    if solid.status() != mf.Error.NoError or solid.is_empty():
        raise ValueError(f"swept solid is not a closed 2-manifold: {solid.status()}")
    return solid


def tube(path_uv, origin, u_axis, v_axis, half_in: float, half_out: float, closed: bool = False,
         sides: int = TUBE_SIDES) -> mf.Manifold:
    """Sweep an elliptical section along a planar path.

    The path lies in the plane origin + u*u_axis + v*v_axis; the section's half-width is `half_in` in
    that plane (across the path) and `half_out` along the plane normal. Open paths get flat end caps.
    The path's bend radius must exceed `half_in` everywhere (not checked: callers use gentle curves).
    """
    path = np.asarray(path_uv, dtype=np.float64)
    u_axis, v_axis, origin = (np.asarray(a, dtype=np.float64) for a in (u_axis, v_axis, origin))
    step = np.diff(np.concatenate([path, path[:1]]) if closed else path, axis=0)
    step /= np.linalg.norm(step, axis=1, keepdims=True)
    before = np.roll(step, 1, axis=0) if closed else np.concatenate([step[:1], step])
    after = step if closed else np.concatenate([step, step[-1:]])
    # Bisector of the adjacent segments, so a long straight run between two rings stays straight.
    tangent = before + after
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    normal_2d = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
    centre = origin + path[:, :1] * u_axis + path[:, 1:] * v_axis
    normal = normal_2d[:, :1] * u_axis + normal_2d[:, 1:] * v_axis
    binormal = np.cross(u_axis, v_axis)
    theta = 2 * np.pi * np.arange(sides) / sides
    rings = (centre[:, None] + half_in * np.cos(theta)[None, :, None] * normal[:, None]
             + half_out * np.sin(theta)[None, :, None] * binormal)
    n = len(path)
    vertices = rings.reshape(-1, 3)
    i = np.arange(n if closed else n - 1)[:, None]
    k = np.arange(sides)[None, :]
    a, b = i * sides + k, i * sides + (k + 1) % sides
    c, d = ((i + 1) % n) * sides + (k + 1) % sides, ((i + 1) % n) * sides + k
    faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    if not closed:
        start, end = n * sides, n * sides + 1
        vertices = np.concatenate([vertices, centre[:1], centre[-1:]])
        ring0, ring1 = np.arange(sides), (n - 1) * sides + np.arange(sides)
        cap0 = np.stack([np.full(sides, start), np.roll(ring0, -1), ring0], -1)
        cap1 = np.stack([np.full(sides, end), ring1, np.roll(ring1, -1)], -1)
        faces = np.concatenate([faces, cap0, cap1])
    return _mesh_solid(vertices, faces)


def ellipse_arc(centre_uv, semi_u: float, semi_v: float, start_deg: float, end_deg: float, n: int) -> np.ndarray:
    t = np.radians(np.linspace(start_deg, end_deg, n))
    return np.stack([centre_uv[0] + semi_u * np.cos(t), centre_uv[1] + semi_v * np.sin(t)], axis=1)


def loop_handle_path(u_top: float, u_bottom: float, u_far: float, v_top: float, v_bottom: float,
                     corner: float, n_corner: int = 12) -> np.ndarray:
    """A D-shaped handle centreline in a (u outward, v up) plane: from (u_top, v_top) straight out,
    round a corner of radius `corner`, down the outermost line u = u_far, round the lower corner, and
    straight back in to (u_bottom, v_bottom). The ends start inside the body the handle fuses to;
    `corner` must not exceed half the span or u_far - max(u_top, u_bottom)."""
    corner = min(corner, 0.5 * (v_top - v_bottom))
    top = ellipse_arc((u_far - corner, v_top - corner), corner, corner, 90.0, 0.0, n_corner)
    bottom = ellipse_arc((u_far - corner, v_bottom + corner), corner, corner, 0.0, -90.0, n_corner)
    if np.allclose(top[-1], bottom[0]):
        bottom = bottom[1:]
    return np.concatenate([[[u_top, v_top]], top, bottom, [[u_bottom, v_bottom]]])


def box(size, centre) -> mf.Manifold:
    return mf.Manifold.cube(tuple(float(s) for s in size), center=True).translate(tuple(float(c) for c in centre))


def rounded_hull(corners, radius: float) -> mf.Manifold:
    """Convex hull of spheres of `radius` at `corners`: a box (or wedge, slab) with rounded edges."""
    ball = mf.Manifold.sphere(radius, SPHERE_SEGMENTS)
    return mf.Manifold.batch_hull([ball.translate(tuple(float(x) for x in c)) for c in np.asarray(corners)])


def rounded_box(size, centre, radius: float) -> mf.Manifold:
    half = np.maximum(np.asarray(size, dtype=np.float64) / 2 - radius, 1e-5)
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
    return rounded_hull(np.asarray(centre, dtype=np.float64) + signs * half, radius)


def frustum(bottom_size, top_size, z0: float, z1: float, centre_xy) -> mf.Manifold:
    """A key cap: rectangle `bottom_size` at z0 tapering to `top_size` at z1."""
    cx, cy = centre_xy
    pts = []
    for (w, d), z in ((bottom_size, z0), (top_size, z1)):
        pts += [(cx + sx * w / 2, cy + sy * d / 2, z) for sx in (-1, 1) for sy in (-1, 1)]
    return mf.Manifold.hull_points(np.asarray(pts, dtype=np.float64))


def cylinder(radius: float, z0: float, z1: float, centre_xy=(0.0, 0.0), segments: int = SMALL_SEGMENTS) -> mf.Manifold:
    return mf.Manifold.cylinder(z1 - z0, radius, radius, segments).translate((centre_xy[0], centre_xy[1], z0))


def extrude_xy(polygon_xy, z0: float, z1: float) -> mf.Manifold:
    """A flat plate: the polygon in the xy plane, from z0 to z1."""
    section = mf.CrossSection([np.asarray(polygon_xy, dtype=np.float64)], mf.FillRule.NonZero)
    return mf.Manifold.extrude(section, z1 - z0).translate((0.0, 0.0, z0))
