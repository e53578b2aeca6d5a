"""Snakemake adapter: the contact convergence study (issue 28): one (resolution, point), or with
output ``table`` the gathering of them into a table and figure."""
import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):  # timed on one thread
    os.environ[_var] = "1"

from umbrella.pipeline.jobs import open_log

with open_log(snakemake.log[0], echo=True) as say:  # noqa: F821
    from umbrella.bench.solve import contact_study
    from umbrella.model.geometry import profiles
    from umbrella.model.mesh import apply_cut, build_base_mesh
    from umbrella.study.meshio import atomic_write_parquet

    smk = snakemake  # noqa: F821
    if "table" in smk.output.keys():
        import pandas as pd

        from umbrella.bench.solve import contact_limit_table
        from umbrella.figures import registry as FIG

        runs = pd.concat([pd.read_parquet(f) for f in smk.input], ignore_index=True)
        atomic_write_parquet(runs, smk.output.runs)
        table = contact_limit_table(runs)
        atomic_write_parquet(table, smk.output.table)
        FIG.draw("benchmarks/contact", smk.output, table)
        say(table.to_string())
        raise SystemExit(0)
    cfg, point, n = smk.params.contact, smk.params.point, int(smk.wildcards.npts)
    prof = profiles(None if not smk.params.geometry.get("outline") else smk.params.geometry)
    base = build_base_mesh(prof, n, int(smk.params.mesh["seed"]), 0)
    mesh = apply_cut(base, point["cut"], float(point["angle"]), cut_faces="exact", profiles=prof,
                     cross_neighbours=int(smk.params.mesh.get("cross_neighbours", 3)))
    say(f"{smk.wildcards.point} at {n} points per surface: {len(mesh['points'])} points, exact faces")
    df = contact_study(mesh, point, cfg["distances"], cfg["stiffness"], smk.params.relax, smk.params.metrics, log=say,
                       timed=cfg["timed_distances"], rounds=cfg["timing_rounds"])
    df["point"], df["points_per_surface"] = smk.wildcards.point, n
    atomic_write_parquet(df, smk.output[0])
