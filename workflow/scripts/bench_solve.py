"""Snakemake adapter: one timed Newton solve (studies 2 and 3), in its own process for peak RSS."""
import os

# Every solve is timed on one BLAS thread, also the scaling-only sizes, which
# reserve both cores (threads: 2) so that nothing runs beside them; numpy is
# not loaded yet, so this is what its BLAS will use.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"


from umbrella.pipeline.jobs import open_log

with open_log(snakemake.log[0], echo=True) as say:  # noqa: F821
    import pandas as pd

    from umbrella.bench.solve import solve_benchmark
    from umbrella.pipeline.jobs import mesh_prefix
    from umbrella.study.meshio import atomic_write_parquet, load_mesh

    smk = snakemake  # noqa: F821
    scfg = smk.params.solve
    n = int(smk.wildcards.npts)
    mesh = load_mesh(mesh_prefix(smk.input.points))
    say(f"solve {n} points per surface, replicate {smk.wildcards.mesh}: {len(mesh['points'])} points")
    repeats = int(scfg["repeats"]) if n < int(scfg["repeat_below"]) else int(scfg.get("repeats_large", 1))
    row = solve_benchmark(mesh, smk.params.problem, smk.params.relax, force_tol=float(scfg["force_tol"]),
                          repeats=repeats, metrics_cfg=smk.params.metrics, log=say,
                          cpu_cap_s=scfg.get("cpu_cap_s"), compare_linear_solvers=int(smk.wildcards.mesh) == 0)
    row.update(points_per_surface=n, replicate=int(smk.wildcards.mesh), problem=smk.params.name)
    atomic_write_parquet(pd.DataFrame([row]), smk.output[0])
