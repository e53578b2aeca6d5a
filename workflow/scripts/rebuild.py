"""Snakemake adapter: say which deleted files of the study were rebuilt (rule rebuild)."""

from umbrella.pipeline.jobs import open_log

with open_log(snakemake.log[0]) as log:  # noqa: F821
    from umbrella.study.meshio import atomic_write_str

    for f in snakemake.input:  # noqa: F821
        log(f"rebuilt {f}")
    atomic_write_str(f"{len(snakemake.input)} files rebuilt\n", snakemake.output[0])  # noqa: F821
