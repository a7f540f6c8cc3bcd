"""ingest: objects and hand–object samples, from the synthetic world or a dataset."""
from pipeline import Stage
from stages.ingest.params import IngestParams

STAGE = Stage(
    name="ingest",
    params=IngestParams,
    run="stages.ingest.run:run",
    inputs=lambda p: {} if p.source == "synthetic" else {"dataset": p.source.partition(":")[2]},
    doc=__doc__,
)
