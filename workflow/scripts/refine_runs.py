"""Snakemake adapter: every resolution-study point on one base mesh in one cut-face mode."""

from umbrella.pipeline.jobs import open_log

with open_log(snakemake.log[0]) as log:  # noqa: F821
    from umbrella.study.meshio import atomic_write_parquet, load_base
    from umbrella.study.refinement import run_replicate

    base = load_base(snakemake.input.points[: -len(".points.parquet")])  # noqa: F821
    rows = run_replicate(base, snakemake.params.cfg, snakemake.wildcards.faces, log=log)  # noqa: F821
    atomic_write_parquet(rows, snakemake.output[0])  # noqa: F821
