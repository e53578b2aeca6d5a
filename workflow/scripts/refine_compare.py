"""Snakemake adapter: Fig. 3d of the jagged study beside this (exact) study's; with a contact
scene, three rows: jagged | exact faces (this study's baseline runs) | exact faces + contact."""

from umbrella.pipeline.jobs import open_log

with open_log(snakemake.log[0]) as log:  # noqa: F821
    import pandas as pd

    from umbrella.figures import registry as FIG

    smk = snakemake  # noqa: F821
    a, b = pd.read_parquet(smk.input.jagged), pd.read_parquet(smk.input.exact)
    FIG.draw("compare/fig3d", smk.output, a, b, dict(smk.params.items()), log=log)
