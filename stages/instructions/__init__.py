"""instructions: natural-language instructions for every classed grasp, and their text embeddings."""
from pipeline import Stage
from schemas import instructions as layout
from stages.instructions.params import InstructionsParams

STAGE = Stage(
    name="instructions",
    params=InstructionsParams,
    run="stages.instructions.run:run",
    upstream=("ingest", "pseudo_label"),
    outputs=layout.OUTPUTS,
    doc=__doc__,
)
