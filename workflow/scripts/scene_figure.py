"""Snakemake adapter: draw one scene figure (PNG; GIF too for a trajectory)."""

from umbrella.pipeline.jobs import open_log

with open_log(snakemake.log[0]) as log:  # noqa: F821
    from umbrella.figures.scenes import render_job

    render_job(snakemake, log)  # noqa: F821
