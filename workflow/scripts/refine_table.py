"""Snakemake adapter: the resolution study's table (parquet, Markdown) and figure."""

from umbrella.jobs import open_log

with open_log(snakemake.log[0]) as log:  # noqa: F821
    import pandas as pd

    from umbrella import refinement as R
    from umbrella.meshio import atomic_path, atomic_write_parquet

    out, tol = snakemake.output, snakemake.params.tol  # noqa: F821
    rows = pd.concat([pd.read_parquet(f) for f in snakemake.input], ignore_index=True)  # noqa: F821
    table = R.summarise(rows)
    atomic_write_parquet(table, out.table)
    with atomic_path(out.markdown) as tmp, open(tmp, "w") as fh:
        fh.write(R.markdown(table, tol))
    fig = R.figure(table, tol, snakemake.params.points)  # noqa: F821
    with atomic_path(out.figure) as tmp:
        fig.savefig(tmp, dpi=130, format="png")
    log(f"{len(rows)} runs; converged from: {R.converged_from(table, tol)}")
