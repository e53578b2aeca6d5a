"""Snakemake adapter: draw one scene figure (PNG; GIF too for a trajectory)."""

from umbrella.jobs import open_log

with open_log(snakemake.log[0]) as log:  # noqa: F821
    from umbrella.scene_plots import render_job

    render_job(snakemake, log)  # noqa: F821
