"""Grasp refinement and judging that more than one stage uses: the object and hand a grasp is made
on (`scene`), the differentiable grasp energy and its Adam refinement (`energy`), and the checks a
grasp must pass on the exact geometry and in physics (`judge`)."""
