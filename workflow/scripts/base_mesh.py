"""Snakemake adapter: build the uncut base mesh of one replicate."""

from umbrella.pipeline.jobs import open_log

with open_log(snakemake.log[0]) as log:  # noqa: F821
    from umbrella.model.geometry import profiles
    from umbrella.model.mesh import build_base_mesh
    from umbrella.study.meshio import save_base

    mcfg = snakemake.params.mesh  # noqa: F821
    base = build_base_mesh(profiles(snakemake.params.geometry), mcfg["points_per_surface"],  # noqa: F821
                           mcfg["seed"], int(snakemake.wildcards.mesh),  # noqa: F821
                           method=mcfg["triangulation"])
    log(f"base mesh {snakemake.wildcards.mesh}: {len(base['points'])} points, "  # noqa: F821
        f"{len(base['triangles'])} triangles, meta {base.get('meta', {})}")
    save_base(base, snakemake.output.points[: -len(".points.parquet")])  # noqa: F821
