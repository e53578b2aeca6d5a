"""Snakemake adapter: a run's initial and final state as VTU (umbrella.study.export)."""

import json

from umbrella.pipeline.jobs import mesh_prefix, open_log

with open_log(snakemake.log[0]) as log:  # noqa: F821
    from umbrella.study.export import export_states, run_key

    smk = snakemake  # noqa: F821
    fmax = export_states(mesh_prefix(smk.input.points), smk.input.positions, json.loads(smk.params.job)["scene"],
                         run_key(smk.wildcards), smk.output.initial, smk.output.final)
    log(f"wrote {smk.output.initial} and {smk.output.final}; final max|F| {fmax:.3e}")
