"""Snakemake adapter: relax one parameter point and write its row and final state."""

from umbrella.jobs import open_log

with open_log(snakemake.log[0]) as log:  # noqa: F821
    from umbrella.jobs import relax_job

    relax_job(snakemake, log)  # noqa: F821
