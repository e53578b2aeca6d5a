"""Snakemake adapter: draw one figure panel (``params.panel``) as PNG and PDF."""

from umbrella.pipeline.jobs import open_log

with open_log(snakemake.log[0]) as log:  # noqa: F821
    from umbrella.figures import registry as FIG

    smk = snakemake  # noqa: F821
    inputs = {k: v for k, v in smk.input.items()}
    FIG.draw(smk.params.panel, smk.output, inputs, dict(smk.params.items()), log=log)
