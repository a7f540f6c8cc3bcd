"""Parametric hand-object world objects: the 13 AffordGrasp categories as watertight meshes with
named, affordance-labelled parts (categories.py documents the object frame and the part table).

Physics helpers (V-HACD, OBJ export) live in `hoi.objects.physics`, imported on demand because
pybullet prints to stdout when imported.
"""
from .categories import CATEGORIES, PARAMS, PART_AFFORDANCES, generate, sample_params
from .instance import ObjectInstance, Part
from .sampling import point_affordance, point_affordance_multihot, sample_surface
from .sdf import ExactSDF, ObjectSDF

__all__ = ["CATEGORIES", "PARAMS", "PART_AFFORDANCES", "generate", "sample_params", "ObjectInstance", "Part",
           "sample_surface", "point_affordance", "point_affordance_multihot", "ExactSDF", "ObjectSDF"]
