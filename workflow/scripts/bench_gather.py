"""Snakemake adapter: gather one benchmark study into its tables and figure.

``snakemake.params.study`` is 'accuracy', 'resolution', 'scaling' or 'cost'.
"""

from umbrella.pipeline.jobs import open_log

with open_log(snakemake.log[0]) as log:  # noqa: F821
    from umbrella.bench.report import gather

    gather(snakemake.params.study, snakemake.input, snakemake.output, snakemake.params, log=log)  # noqa: F821
