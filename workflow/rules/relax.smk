# Relaxation: one job per (scene, mesh, lambda0, lambdaR, p); sweeps that ask for
# the same point share it.


rule relax:
    input:
        unpack(mesh_files),
    output:
        row="results/runs/{scene}/{cut}_{angle}/mesh{mesh}/l0_{lambda0}_lR_{lambdaR}_p_{p}.row.parquet",
        positions="results/runs/{scene}/{cut}_{angle}/mesh{mesh}/l0_{lambda0}_lR_{lambdaR}_p_{p}.positions.parquet",
    params:
        scene=lambda wc: config["scenes"][wc.scene],
        relax=config["relax"],
        metrics=config["metrics"],
        config_hash=lambda wc: C.run_hash(config, wc.scene),
    # one BLAS thread; the paper study's 418 relaxations (2,000 points/surface)
    # took <= 46 s and <= 281 MB RSS on a loaded 2-core machine
    # (results/benchmarks/jobs/runs/**.tsv); a retry doubles both
    threads: 1
    resources:
        mem_mb=lambda wc, attempt: 1000 * attempt,
        runtime=lambda wc, attempt: 2 * attempt,
    log:
        "results/logs/runs/{scene}/{cut}_{angle}/mesh{mesh}/l0_{lambda0}_lR_{lambdaR}_p_{p}.log",
    benchmark:
        "results/benchmarks/jobs/runs/{scene}/{cut}_{angle}/mesh{mesh}/l0_{lambda0}_lR_{lambdaR}_p_{p}.tsv"
    conda:
        "../envs/umbrella.yaml"
    script:
        "../scripts/relax.py"


rule export_ply:
    input:
        unpack(mesh_files),
        positions="results/runs/{scene}/{cut}_{angle}/mesh{mesh}/l0_{lambda0}_lR_{lambdaR}_p_{p}.positions.parquet",
    output:
        initial="results/export/{scene}/{cut}_{angle}/mesh{mesh}/l0_{lambda0}_lR_{lambdaR}_p_{p}.initial.ply",
        final="results/export/{scene}/{cut}_{angle}/mesh{mesh}/l0_{lambda0}_lR_{lambdaR}_p_{p}.final.ply",
    log:
        "results/logs/export/{scene}/{cut}_{angle}/mesh{mesh}/l0_{lambda0}_lR_{lambdaR}_p_{p}.log",
    conda:
        "../envs/umbrella.yaml"
    script:
        "../scripts/export_ply.py"
