"""ingest: objects and hand–object samples, from the synthetic world or a dataset."""
from pipeline import Stage
from schemas import ingest as layout
from stages.ingest import sources
from stages.ingest.params import IngestParams

STAGE = Stage(
    name="ingest",
    params=IngestParams,
    run="stages.ingest.run:run",
    inputs=sources.inputs,
    key_params=sources.key_params,
    sharded=True,
    outputs=layout.OUTPUTS,
    doc=__doc__,
)
