"""Snakemake adapter: concatenate the one-row run tables into runs.parquet."""

from umbrella.pipeline.jobs import open_log

with open_log(snakemake.log[0]) as log:  # noqa: F821
    from umbrella.pipeline.jobs import gather_rows

    n = gather_rows(snakemake.input.rows, snakemake.output[0],  # noqa: F821
                    expect=dict(config_hash=dict(snakemake.params.config_hashes),  # noqa: F821
                                code_hash=snakemake.params.code_hash))  # noqa: F821
    log(f"gathered {n} runs")
