"""Snakemake adapter: cut a base mesh and cross-connect its surfaces."""

from umbrella.pipeline.jobs import open_log

with open_log(snakemake.log[0]) as log:  # noqa: F821
    from umbrella.model.geometry import profiles
    from umbrella.model.mesh import apply_cut
    from umbrella.study.meshio import load_base, save_mesh

    wc, mcfg = snakemake.wildcards, snakemake.params.mesh  # noqa: F821
    base = load_base(snakemake.input.points[: -len(".points.parquet")])  # noqa: F821
    mesh = apply_cut(base, wc.cut, float(wc.angle), pitch_deg=mcfg["spiral_pitch_deg"],
                     core=mcfg["spiral_core"], cross_neighbours=mcfg["cross_neighbours"],
                     cut_faces=mcfg["cut_faces"],
                     profiles=profiles(snakemake.params.geometry))  # noqa: F821
    log(f"{wc.cut} {wc.angle} deg, mesh {wc.mesh}: {len(mesh['points'])} points, "
        f"{len(mesh['springs'])} springs, meta {mesh['meta']}")
    save_mesh(mesh, snakemake.output.points[: -len(".points.parquet")])  # noqa: F821
