"""Snakemake adapter: write a scene's provenance stamp (umbrella.pipeline.jobs.write_provenance)."""

from umbrella.pipeline.jobs import open_log

with open_log(snakemake.log[0]) as log:  # noqa: F821
    from umbrella.pipeline.jobs import write_provenance

    write_provenance(snakemake.output[0], snakemake.wildcards.scene, snakemake.params.config_hash,  # noqa: F821
                     snakemake.params.code_hash, log)  # noqa: F821
