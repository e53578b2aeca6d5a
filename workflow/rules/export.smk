# Export (config `export: {vtu: true}`; targets: export_targets() in common.smk): each
# run's initial and final state as VTU with the data attached, and the relaxation path
# of a `trajectory` scene's run as a PVD time series, next to the run's row
# (umbrella.study.paths, umbrella.study.export; arrays in docs/outputs.md).  The residual force is
# recomputed from the run's own model (its scene and strain: the relax job's params).


rule export_vtu:
    input:
        **MESH_INPUT,
        positions=PATHS.run_output("positions"),
    output:
        initial=PATHS.export_output("initial"),
        final=PATHS.export_output("final"),
    log:
        PATHS.run_log("export"),
    conda:
        "../envs/umbrella.yaml"
    # grouped with the relaxations on SLURM (profiles/slurm): the same plain resources
    resources:
        disk_mb=1000,
        tmpdir=SYSTEM_TMPDIR,
    params:
        job=relax_params,
    script:
        "../scripts/export_vtu.py"


rule export_trajectory:
    input:
        **MESH_INPUT,
        frames=PATHS.run_output("frames"),
    output:
        pvd=PATHS.export_series(),
        frames=directory(PATHS.export_series_dir()),
    log:
        PATHS.run_log("export_trajectory"),
    conda:
        "../envs/umbrella.yaml"
    resources:
        disk_mb=1000,
        tmpdir=SYSTEM_TMPDIR,
    params:
        job=relax_params,
    script:
        "../scripts/export_trajectory.py"
