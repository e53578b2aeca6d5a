"""Snakemake adapter: study 4a, per-job overhead of a relaxation job."""
from pathlib import Path

from umbrella.pipeline.jobs import open_log

with open_log(snakemake.log[0]) as log:  # noqa: F821
    import tempfile

    from umbrella.bench.timing import md_table
    from umbrella.bench.overhead import overhead_study
    from umbrella.study.meshio import atomic_write_parquet

    smk = snakemake  # noqa: F821
    with tempfile.TemporaryDirectory() as tmp:
        table, imports, calls = overhead_study(Path(smk.input.points).resolve(), tmp, smk.params.relax,
                                               smk.params.metrics, repeats=int(smk.params.overhead["repeats"]),
                                               snakefile=Path(smk.scriptdir).resolve().parents[1] / "Snakefile",
                                               dry_run_jobs=int(smk.params.overhead["dry_run_jobs"]),
                                               dry_run_repeats=int(smk.params.overhead["dry_run_repeats"]))
    log("\n" + md_table(table.drop(columns=["command"])))
    log("\n" + md_table(imports.head(12)))
    atomic_write_parquet(table, smk.output.table)
    atomic_write_parquet(imports, smk.output.imports)
    atomic_write_parquet(calls, smk.output.calls)
