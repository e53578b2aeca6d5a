# Meshes: one uncut base mesh per replicate (the only step that needs open3d),
# then one cut mesh per (cut, angle, replicate), so replicate i has the same
# sampled, triangulated surfaces under every cut.
# Local rules on a cluster too: few (base + cuts per replicate), seconds each
# (<= 15 s, <= 340 MB at 2,000 points/surface), and every relaxation waits for
# them, so they run on the submit host at once instead of waiting in a queue.


localrules:
    base_mesh,
    cut_mesh,


rule base_mesh:
    output:
        points="results/meshes/base/mesh{mesh}.points.parquet",
        triangles="results/meshes/base/mesh{mesh}.triangles.parquet",
    params:
        geometry=config["geometry"],
        mesh=config["mesh"],
    log:
        "results/logs/meshes/base/mesh{mesh}.log",
    benchmark:
        "results/benchmarks/jobs/meshes/base/mesh{mesh}.tsv"
    conda:
        "../envs/umbrella.yaml"
    script:
        "../scripts/base_mesh.py"


rule cut_mesh:
    input:
        points="results/meshes/base/mesh{mesh}.points.parquet",
        triangles="results/meshes/base/mesh{mesh}.triangles.parquet",
    output:
        points="results/meshes/{cut}_{angle}/mesh{mesh}.points.parquet",
        springs="results/meshes/{cut}_{angle}/mesh{mesh}.springs.parquet",
        triangles="results/meshes/{cut}_{angle}/mesh{mesh}.triangles.parquet",
    params:
        mesh=config["mesh"],
    log:
        "results/logs/meshes/{cut}_{angle}/mesh{mesh}.log",
    benchmark:
        "results/benchmarks/jobs/meshes/{cut}_{angle}/mesh{mesh}.tsv"
    conda:
        "../envs/umbrella.yaml"
    script:
        "../scripts/cut_mesh.py"
