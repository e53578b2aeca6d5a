# Gather the one-row run tables, average over replicates, fit the closure law.


localrules:
    gather_runs,
    summary,
    closure_fit,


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
    params:
        sweep=config["figures"]["angles"],
        runs=lambda wc: sweep_runs(config["figures"]["angles"]) if config["figures"]["angles"] else [],
    log:
        "results/logs/tables/closure_fit.log",
    benchmark:
        "results/benchmarks/jobs/tables/closure_fit.tsv"
    conda:
        "../envs/umbrella.yaml"
    script:
        "../scripts/closure_fit.py"
