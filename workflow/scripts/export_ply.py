"""Snakemake adapter: write initial and final states of a run as PLY."""

from umbrella.jobs import open_log

with open_log(snakemake.log[0]) as log:  # noqa: F821
    from umbrella.export import export_run_ply

    export_run_ply(snakemake.input.points[: -len(".points.parquet")], snakemake.input.positions,  # noqa: F821
                   snakemake.output.initial, snakemake.output.final)  # noqa: F821
    log("wrote PLY")
