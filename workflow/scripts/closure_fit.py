"""Snakemake adapter: fit the closure law to the cut-angle series."""

from umbrella.pipeline.jobs import open_log

with open_log(snakemake.log[0]) as log:  # noqa: F821
    import pandas as pd
    from umbrella.study.fit import fit_table
    from umbrella.study.meshio import atomic_write_parquet

    runs = pd.read_parquet(snakemake.input[0])  # noqa: F821
    out = fit_table(runs, snakemake.params.runs)  # noqa: F821
    atomic_write_parquet(out, snakemake.output[0])  # noqa: F821
    log(out.to_string())
