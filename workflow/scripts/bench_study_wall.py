"""Snakemake adapter: study 5, the shipped study run from empty and timed against its solve floor."""
from pathlib import Path

from umbrella.pipeline.jobs import open_log

with open_log(snakemake.log[0]) as log:  # noqa: F821
    from umbrella.bench.overhead import study_wall_markdown, timed_study
    from umbrella.study.meshio import atomic_write_parquet

    smk = snakemake  # noqa: F821
    table = timed_study(Path(smk.scriptdir).resolve().parents[1] / "Snakefile", cores=int(smk.params.cores),
                        target_ratio=float(smk.params.target_ratio))
    log("\n" + study_wall_markdown(table))
    atomic_write_parquet(table, smk.output.table)
