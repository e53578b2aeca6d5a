"""Snakemake adapter: the resolution study's table (parquet, Markdown) and figure."""

from umbrella.pipeline.jobs import open_log

with open_log(snakemake.log[0]) as log:  # noqa: F821
    import pandas as pd

    from umbrella.figures import registry as FIG
    from umbrella.study import refinement as R

    smk = snakemake  # noqa: F821
    rows = pd.concat([pd.read_parquet(f) for f in smk.input], ignore_index=True)
    table = R.write_study(rows, smk.output.table, smk.output.markdown, smk.params.tol)
    FIG.draw("benchmarks/refinement", smk.output, table, smk.params.tol, smk.params.points)
    log(f"{len(rows)} runs; alpha ratio within {smk.params.tol} per doubling from: "
        f"{R.converged_from(table, smk.params.tol)}")
