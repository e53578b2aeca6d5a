# Relaxation: one job per (scene, mesh, lambda0, lambdaR, p); sweeps that ask for
# the same point share it.  The job is a command (umbrella.pipeline.relax_cli), not a
# `script:`: it hands its work to the run's warm worker (started by the
# Snakefile's onstart hook), a process that has imported numpy/scipy/pyarrow
# once and forks one child per job (docs/performance.md, docs/robustness.md);
# one thread per job, so two cores run two jobs.


rule relax:
    input:
        **RUN_INPUT,
    output:
        row=PATHS.run_output("row"),
        positions=PATHS.run_output("positions"),
    log:
        PATHS.run_log(),
    # no benchmark: directive: the command writes the run's benchmark TSV (PATHS.run_benchmark(),
    # Snakemake's format) of the process that relaxed, which in warm mode is the worker's
    # child, not a descendant of the command Snakemake would measure
    conda:
        "../envs/umbrella.yaml"
    # one BLAS thread; what a relaxation takes: docs/performance.md (What the rules reserve)
    threads: 1
    resources:
        # plain values (umbrella.pipeline.rulefuncs.JOB_RESOURCES); a retry doubles them
        # through profiles/slurm's set-resources
        **JOB_RESOURCES["relax"],
        # Snakemake's defaults, as plain values: its default disk and tmpdir are
        # expressions (input.size_mb, system_tmpdir) evaluated per job, most of a large
        # dry run (docs/performance.md, Dry run of a large sweep)
        disk_mb=1000,
        tmpdir=SYSTEM_TMPDIR,
    params:
        job=relax_params,
    shell:
        RELAX_CMD


# Config `relax_batch` N >= 1 (profiles/slurm): batches of N relaxations, each one job that
# relaxes its runs one after another in one process (umbrella.pipeline.relax_cli.run_batch), so that
# a SLURM job spends its time relaxing, not starting Python and Snakemake per run
# (docs/cluster.md).  Explicit outputs: Snakemake prefers these rules to relax /
# relax_trajectory for every run file.  Same rows as the per-run jobs (same code).
for _batch in relax_batch_rules():

    rule:
        name:
            _batch["name"]
        input:
            _batch["input"],
        output:
            _batch["output"],
        log:
            _batch["log"],
        benchmark:
            _batch["benchmark"]
        conda:
            "../envs/umbrella.yaml"
        threads: 1
        resources:
            **_batch["resources"],
            disk_mb=1000,
            tmpdir=SYSTEM_TMPDIR,
        params:
            **_batch["params"],
        shell:
            RELAX_BATCH_CMD
