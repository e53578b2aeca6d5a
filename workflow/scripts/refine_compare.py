"""Snakemake adapter: Fig. 3d of the jagged study beside this (exact) study's; with a contact
scene, three rows: jagged | exact faces (this study's baseline runs) | exact faces + contact."""

from umbrella.pipeline.jobs import open_log

with open_log(snakemake.log[0]) as log:  # noqa: F821
    import pandas as pd

    from umbrella.figures import refinement as F
    from umbrella.study import refinement as R

    smk = snakemake  # noqa: F821
    a, b = pd.read_parquet(smk.input.jagged), pd.read_parquet(smk.input.exact)
    labels = (R.study_label(a, "jagged"),
              f"{smk.params.points} points/surface, {smk.params.mode} cut faces")
    title = f"Fig. 3d ({smk.params.sweep}): mean alpha ratio; white lines: proper band"
    if smk.params.contact_keys:
        fig = F.phase_diagram_rows(
            [(a, smk.params.run_keys, labels[0] + " (the paper's model)"),
             (b, smk.params.run_keys, labels[1]),
             (b, smk.params.contact_keys, labels[1] + f" + contact ({smk.params.scene})")],
            smk.params.ps, smk.params.band, title)
    else:
        fig = F.phase_diagrams_side_by_side(a, b, smk.params.run_keys, smk.params.ps, smk.params.band,
                                            labels, title=title)
    F.save_figure(fig, smk.output[0])
    log(f"{labels}")
