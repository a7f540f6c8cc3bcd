"""ShadowHand grasp synthesis for one object: place, close, then refine on a grasp energy.

For each action a part affords, candidates start from different points of that part (farthest-point
spread). Each is built in three steps:

1. place (`placement`): the action's anchor (palm centre, fingertips, index tip, finger pads;
   `actions.ACTION_SHAPES`) at the surface point, the palm facing the surface, the fingers in the
   action's open shape;
2. close (`closing`): the open hand fitted where it clears the object, each closing finger moved
   from its open to its closed shape until first contact, the thumb chosen from a grid of postures;
3. refine (hoi.grasp.energy): Adam on

    E = w_c E_contact + w_p (E_pen_hand + E_pen_object + E_pen_self) + w_q E_prior

   with the action's closed shape as the prior and the target part's points as the contact targets.

Refinement uses small steps (it refines contacts; measured: larger Adam steps pushed index tips 1–2
cm off the part) and includes self-penetration (without it, 3 of 6 mug wraps ended with the thumb
through the index). Optimising from random poses alone ends in local minima with fingers short of
the part (measured on a mug: 0 of 36 candidates had 3 fingers on the target after 300 steps).

Then each grasp is judged (hoi.grasp.judge) on the exact geometry and in physics, at the latest of
its optimisation iterates that passes the geometry.
"""
from __future__ import annotations

import numpy as np
import torch

from hoi.grasp.energy import EnergyWeights, GraspEnergy, refine
from hoi.grasp.scene import GraspScene
from stages.ingest.closing import Closer
from stages.ingest.placement import Candidates, Placer

OBJECT_POINTS = 256        # object points tested against the hand primitives by E_pen_object


class GraspSynthesizer:
    """Grasps for one object instance (in its object frame)."""

    def __init__(self, scene: GraspScene, steps: int, weights: EnergyWeights):
        self.scene, self.steps = scene, steps
        self.placer, self.closer = Placer(scene), Closer(scene)
        self.energy = GraspEnergy(scene, weights)

    def candidates(self, requests: list[tuple[int, object, int]], rng: np.random.Generator) -> Candidates:
        """requests: (action, target part index or array of part indices, count) -> placed open hands."""
        return Candidates.stack(self.placer.place_all(requests, rng), self.scene.hand)

    def close(self, candidates: Candidates) -> Candidates:
        return self.closer.close(candidates)

    def optimise(self, candidates: Candidates, rng: np.random.Generator) -> list[dict[str, torch.Tensor]]:
        """Adam on the energy from the closed hands; the iterates every few steps, the last first."""
        points = self.scene.points
        object_points = torch.tensor(points[rng.choice(len(points), OBJECT_POINTS, replace=False)],
                                     dtype=torch.float32)                            # (O, 3)
        return refine(self.energy, candidates.pose(), candidates.goal(), object_points, self.steps)
