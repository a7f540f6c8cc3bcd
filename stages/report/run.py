"""The report stage: read every upstream artifact, write one page (index.html) with its figures beside it."""
from __future__ import annotations

from schemas.report import INDEX
from stages.report import UPSTREAM, data_engine, generator, image_branch, provenance
from stages.report.page import Html, Section, not_run_section, paragraph, render
from stages.report.plots import Figures
from stages.report.upstream import Upstream

IMAGE_STAGES = ("render_views", "crowd_scores", "action_affordance", "action_segmentation")


def run(ctx) -> None:
    ups = {name: Upstream(artifact) for name, artifact in ctx.upstream.items()}
    ctx.log(f"reads {len(ups)} upstream artifacts: {', '.join(ups) or 'none'}")
    figures = Figures(ctx.out, ctx.params.dpi)
    sections = build_sections(ups, figures, ctx)
    sections.insert(0, provenance.run_section(ups, UPSTREAM, ctx.profile))
    (ctx.out / INDEX).write_text(render("graspline: the run's report", _intro(ups), sections))
    ran = [s for s in sections if s.ran]
    ctx.log(f"wrote {INDEX}: {len(ran)} of {len(sections)} sections with results, "
            f"{figures.written} figures")
    ctx.metrics.update({"sections": len(sections), "sections_not_run": len(sections) - len(ran),
                        "stages_reported": len(ups), "stages_not_run": len(set(UPSTREAM) - set(ups)),
                        "figures": figures.written})


def build_sections(ups: dict[str, Upstream], figures: Figures, ctx) -> list[Section]:
    """One section per stage of the AffordGrasp branch and one for the image branch, in the DAG's order."""
    p = ctx.params
    builders = {
        "ingest": lambda up: data_engine.ingest(up, figures),
        "pseudo_label": lambda up: data_engine.pseudo_label(up, figures),
        "instructions": lambda up: data_engine.instructions(up, p),
        "point_affordance": lambda up: generator.point_affordance(up, figures, p),
        "grasp_model": lambda up: generator.grasp_model(up, figures, p),
        "execute": lambda up: generator.execute(up, figures, p),
    }
    sections = []
    for name, build in builders.items():
        if name in ups:
            ctx.log(f"section {name}")
            sections.append(build(ups[name]))
        else:
            sections.append(not_run_section(name, [name]))
    if any(name in ups for name in IMAGE_STAGES):
        ctx.log("section image branch")
        sections.append(image_branch.image_branch(ups, figures, ctx.inputs["ablation"]))
    else:
        sections.append(not_run_section("image_branch", list(IMAGE_STAGES)))
    return sections


def _intro(ups: dict[str, Upstream]) -> list[Html]:
    source = ups["ingest"].param("source") if "ingest" in ups else None
    world = "the synthetic world graspline builds" if source in (None, "", "synthetic") else f"the dataset {source}"
    return [paragraph(f"Every figure below was measured by the pipeline's stages on {world}; the papers' figures "
                      "beside them were measured on real data (OakInk, AffordPose; the image paper's 1000 photos) "
                      "and are anchors, not targets met by construction. “not measured”: the artifact holds no "
                      "such figure; “not run”: the stage is not in this run's DAG.")]
