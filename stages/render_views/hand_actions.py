"""How much each part of an object affords each hand action (pinch, clench, poke, palm), from its
geometry and its AffordPose affordances: small parts and thin edges afford pinch, graspable bodies
and handles clench, buttons and keys poke, broad flat surfaces palm (the image paper's §1 reading of
the four actions). A degree is in [0, 1]; these are the parts whose pixels an action's true mask holds.
"""
from __future__ import annotations

import numpy as np

from schemas.taxonomy import HANDLE_GRASP, PRESS, SUPPORT, TWIST, WRAP_GRASP


def ramp(x, lo: float, hi: float):
    """0 below lo, 1 above hi, linear between."""
    return np.clip((np.asarray(x, dtype=np.float64) - lo) / (hi - lo), 0.0, 1.0)


def local_thickness(mesh, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """(P,) distance from each surface point, inwards along its normal, to the opposite wall: the
    cross-section a hand closes around (a tube's diameter, a plate's thickness). inf if no hit."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)),
                        o3d.core.Tensor(np.asarray(mesh.faces, np.uint32)))
    start = points - 1e-4 * normals
    rays = np.concatenate([start, -normals], axis=1).astype(np.float32)  # (P, 6) origin + direction
    return scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy().astype(np.float64) + 1e-4


def part_features(points: np.ndarray, normals: np.ndarray, thickness: np.ndarray) -> dict[str, float]:
    """Principal extents, median local thickness and flat share of one part's surface points."""
    centred = points - points.mean(0)
    axes = np.linalg.svd(centred, full_matrices=False)[2] if len(points) >= 3 else np.eye(3)
    proj = centred @ axes.T
    extents = np.sort(proj.max(0) - proj.min(0))[::-1] if len(points) else np.zeros(3)
    finite = thickness[np.isfinite(thickness)]
    # A flat face: the share of normals within ~18° of the part's most common normal direction.
    flat = 0.0
    if len(normals):
        flat = float(np.max(np.mean(np.abs(normals @ normals.T) > 0.95, axis=1)))
    return {"length_m": float(extents[0]), "width_m": float(extents[1]),
            "thickness_m": float(np.median(finite)) if len(finite) else float(extents[2]),
            "flat_share": flat}


def degrees(features: dict[str, float], affordances: tuple[int, ...]) -> dict[str, float]:
    """The four hand-action degrees of one part."""
    d, length, width = features["thickness_m"], features["length_m"], features["width_m"]
    small = (1 - ramp(d, 0.02, 0.04)) * (1 - ramp(length, 0.05, 0.10))
    thin_edge = 1 - ramp(d, 0.004, 0.009)
    pinch = max(float(small), 0.6 * float(thin_edge), 0.7 if TWIST in affordances else 0.0)
    # A fist closes around the cross-section (thickness and width), along a length of a palm's width.
    fist_fit = (ramp(d, 0.008, 0.016) * (1 - ramp(d, 0.06, 0.09)) * (1 - ramp(width, 0.08, 0.12))
                * ramp(length, 0.05, 0.09))
    clench = max(float(fist_fit), 0.9 if {HANDLE_GRASP, WRAP_GRASP} & set(affordances) else 0.0)
    poke = 1.0 if PRESS in affordances else 0.2 * float(small)
    broad = ramp(width, 0.07, 0.15) * ramp(length, 0.10, 0.20) * ramp(features["flat_share"], 0.2, 0.5)
    palm = max(float(broad), 0.8 if SUPPORT in affordances else 0.0)
    return {"pinch": pinch, "clench": clench, "poke": poke, "palm": palm}
