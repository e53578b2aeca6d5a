"""Snakemake adapter: study 1 (tolerance vs time vs error) on one parameter point."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(snakemake.scriptdir).parent))  # noqa: F821
from umbrella.jobs import open_log  # noqa: E402

with open_log(snakemake.log[0], echo=True) as say:  # noqa: F821
    from umbrella.bench import accuracy_study
    from umbrella.jobs import mesh_prefix
    from umbrella.meshio import atomic_write_parquet, load_mesh

    smk = snakemake  # noqa: F821
    mesh = load_mesh(mesh_prefix(smk.input.points))
    summary, trace = accuracy_study(mesh, smk.params.problem, smk.params.accuracy, smk.params.relax,
                                    smk.params.metrics, log=say, name=smk.wildcards.problem)
    atomic_write_parquet(summary, smk.output.summary)
    atomic_write_parquet(trace, smk.output.trace)
