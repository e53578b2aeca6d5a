"""Snakemake adapter: the gap profile of one run (umbrella.pipeline.jobs.gap_job)."""

from umbrella.pipeline.jobs import gap_job, open_log

with open_log(snakemake.log[0]) as log:  # noqa: F821
    gap_job(snakemake, log)  # noqa: F821
