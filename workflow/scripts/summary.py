"""Snakemake adapter: mean, std and n over mesh replicates per parameter point."""

from umbrella.pipeline.jobs import open_log

with open_log(snakemake.log[0]) as log:  # noqa: F821
    import pandas as pd
    from umbrella.study.meshio import atomic_write_parquet
    from umbrella.study.tables import summarise

    out = summarise(pd.read_parquet(snakemake.input[0]))  # noqa: F821
    atomic_write_parquet(out, snakemake.output[0])  # noqa: F821
    log(f"{len(out)} parameter points")
