"""Snakemake adapter: a run's relaxation path as a ParaView time series (umbrella.study.export)."""

import json

from umbrella.pipeline.jobs import mesh_prefix, open_log

with open_log(snakemake.log[0]) as log:  # noqa: F821
    from umbrella.study.export import export_series, run_key

    smk = snakemake  # noqa: F821
    n = export_series(mesh_prefix(smk.input.points), smk.input.frames, json.loads(smk.params.job)["scene"],
                      run_key(smk.wildcards), smk.output.pvd, smk.output.frames)
    log(f"wrote {smk.output.pvd}: {n} frames in {smk.output.frames}")
