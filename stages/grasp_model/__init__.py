"""grasp_model: AffordGrasp's generator — a hand autoencoder, a latent DDPM conditioned on the object's
points with the instruction's affordance map and on the instruction's tokens, and the DAM trained with
physics losses — trained on the grasps of a known class, evaluated on unseen test objects."""
import os

from pipeline import Stage
from schemas import grasp_model as layout
from stages.grasp_model.params import GraspModelParams

STAGE = Stage(
    name="grasp_model",
    params=GraspModelParams,
    run="stages.grasp_model.run:run",
    upstream=("ingest", "pseudo_label", "instructions", "point_affordance"),
    threads=lambda params: params.threads or os.cpu_count() or 1,
    outputs=layout.OUTPUTS,
    doc=__doc__,
)
