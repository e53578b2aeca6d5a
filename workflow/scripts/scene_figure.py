"""Snakemake adapter: draw one scene figure (PNG; GIF too for a trajectory)."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(snakemake.scriptdir).parent))  # noqa: F821
from umbrella.jobs import open_log  # noqa: E402

with open_log(snakemake.log[0]) as log:  # noqa: F821
    from umbrella.scene_plots import render_job

    render_job(snakemake, log)  # noqa: F821
