"""Snakemake adapter: build and cut one benchmark mesh (any resolution)."""

from umbrella.pipeline.jobs import open_log

with open_log(snakemake.log[0]) as log:  # noqa: F821
    from umbrella.bench.problems import make_mesh
    from umbrella.pipeline.jobs import mesh_prefix
    from umbrella.study.meshio import save_mesh

    wc = snakemake.wildcards  # noqa: F821
    mesh = make_mesh(int(wc.npts), int(wc.mesh), wc.cut, float(wc.angle),
                     snakemake.params.mesh, snakemake.params.geometry)  # noqa: F821
    log(f"{wc.npts} points per surface, replicate {wc.mesh}, {wc.cut} {wc.angle} deg: "
        f"{len(mesh['points'])} points, {len(mesh['springs'])} springs; base mesh "
        f"{mesh['meta']['base_mesh_s']:.2f} s, cut {mesh['meta']['cut_mesh_s']:.2f} s")
    save_mesh(mesh, mesh_prefix(snakemake.output.points))  # noqa: F821
