# Gather the one-row run tables, average over replicates, fit the closure law.


localrules:
    provenance,
    rebuild,
    gather_runs,
    summary,
    closure_fit,


# a scene's provenance stamp (common.smk): written when the scene's config hash or the
# code hash is new; every run of the scene depends on it
rule provenance:
    output:
        PATHS.provenance_output(),
    log:
        "results/logs/provenance/{scene}.{stamp}.log",
    wildcard_constraints:
        stamp=r"[0-9a-f]{12}-[0-9a-f]{12}",
    conda:
        "../envs/umbrella.yaml"
    params:
        config_hash=lambda wc: CONFIG_HASHES[wc.scene],
        code_hash=CODE_HASH,
    script:
        "../scripts/provenance.py"


# files of the study made once and deleted since (common.smk: missing_files): as the
# inputs of a target they are rebuilt, with runs.parquet and what was made from them
rule rebuild:
    input:
        missing_files(),
    output:
        temp(REBUILD_FLAG),
    log:
        "results/logs/tables/rebuild.log",
    conda:
        "../envs/umbrella.yaml"
    script:
        "../scripts/rebuild.py"


rule gather_runs:
    input:
        rows=run_files("row"),
    output:
        "results/tables/runs.parquet",
    log:
        "results/logs/tables/runs.log",
    benchmark:
        "results/benchmarks/jobs/tables/runs.tsv"
    conda:
        "../envs/umbrella.yaml"
    params:
        # what this invocation asks for: a row of another config or code is refused
        config_hashes=CONFIG_HASHES,
        code_hash=CODE_HASH,
    script:
        "../scripts/gather_runs.py"


rule summary:
    input:
        "results/tables/runs.parquet",
    output:
        "results/tables/summary.parquet",
    log:
        "results/logs/tables/summary.log",
    benchmark:
        "results/benchmarks/jobs/tables/summary.tsv"
    conda:
        "../envs/umbrella.yaml"
    script:
        "../scripts/summary.py"


rule closure_fit:
    input:
        "results/tables/runs.parquet",
    output:
        "results/tables/closure_fit.parquet",
    log:
        "results/logs/tables/closure_fit.log",
    benchmark:
        "results/benchmarks/jobs/tables/closure_fit.tsv"
    conda:
        "../envs/umbrella.yaml"
    params:
        sweep=config["figures"]["angles"],
        runs=lambda wc: (
            sweep_runs(config["figures"]["angles"])
            if config["figures"]["angles"]
            else []
        ),
    script:
        "../scripts/closure_fit.py"
