"""Snakemake adapter: study 1 (tolerance vs time vs error) on one parameter point."""

from umbrella.pipeline.jobs import open_log

with open_log(snakemake.log[0], echo=True) as say:  # noqa: F821
    from umbrella.bench.accuracy import accuracy_study
    from umbrella.pipeline.jobs import mesh_prefix
    from umbrella.study.meshio import atomic_write_parquet, load_mesh

    smk = snakemake  # noqa: F821
    mesh = load_mesh(mesh_prefix(smk.input.points))
    summary, trace = accuracy_study(mesh, smk.params.problem, smk.params.accuracy, smk.params.relax,
                                    smk.params.metrics, log=say, name=smk.wildcards.problem)
    atomic_write_parquet(summary, smk.output.summary)
    atomic_write_parquet(trace, smk.output.trace)
