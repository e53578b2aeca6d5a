"""Snakemake adapter: say which deleted files of the study were rebuilt (rule rebuild)."""

from pathlib import Path

from umbrella.jobs import open_log

with open_log(snakemake.log[0]) as log:  # noqa: F821
    for f in snakemake.input:  # noqa: F821
        log(f"rebuilt {f}")
    Path(snakemake.output[0]).write_text(f"{len(snakemake.input)} files rebuilt\n")  # noqa: F821
