"""pseudo_label: affordance class of every grasp — a Point-BERT-style classifier trained on the labelled
pool, 3σ-filtered pseudo-labels on the unlabelled pool, self-training rounds, 100-item validation sheets
whose verdicts (reviews/pseudo_label/round-<k>.csv) flow back on the next run."""
from pipeline import Stage
from schemas import pseudo_label as layout
from stages.pseudo_label.params import PseudoLabelParams

STAGE = Stage(
    name="pseudo_label",
    params=PseudoLabelParams,
    run="stages.pseudo_label.run:run",
    upstream=("ingest",),
    inputs=lambda p: {"reviews": p.reviews},
    threads=lambda params: params.threads,
    outputs=layout.OUTPUTS,
    doc=__doc__,
)
