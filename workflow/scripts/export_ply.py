"""Snakemake adapter: write initial and final states of a run as PLY."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(snakemake.scriptdir).parent))  # noqa: F821
from umbrella.jobs import open_log  # noqa: E402

with open_log(snakemake.log[0]) as log:  # noqa: F821
    from umbrella.export import export_run_ply

    export_run_ply(snakemake.input.points[: -len(".points.parquet")], snakemake.input.positions,  # noqa: F821
                   snakemake.output.initial, snakemake.output.final)  # noqa: F821
    log("wrote PLY")
