# Meshes: one uncut base mesh per replicate (the only step that needs open3d),
# then one cut mesh per (cut, angle, replicate).  The base mesh stores the
# replicate's sampled points and their triangles: with mesh.cut_faces: jagged
# (the paper) a cut removes the wedge's points and triangles, so replicate i
# has the same triangulated surfaces under every cut; with `exact` the cut job
# keeps the samples away from the cut, adds samples on the cut faces and
# triangulates them (no open3d), so replicate i has the same samples there.
# Local rules on a cluster too: few (base + cuts per replicate), seconds each
# (docs/performance.md), and every relaxation waits for
# them, so they run on the submit host at once instead of waiting in a queue.


localrules:
    base_mesh,
    cut_mesh,


rule base_mesh:
    output:
        points=PATHS.mesh_output("points", base=True),
        triangles=PATHS.mesh_output("triangles", base=True),
    log:
        "results/logs/meshes/base/mesh{mesh}.log",
    benchmark:
        "results/benchmarks/jobs/meshes/base/mesh{mesh}.tsv"
    conda:
        "../envs/umbrella.yaml"
    params:
        geometry=config["geometry"],
        mesh=config["mesh"],
    script:
        "../scripts/base_mesh.py"


rule cut_mesh:
    input:
        points=PATHS.mesh_output("points", base=True),
        triangles=PATHS.mesh_output("triangles", base=True),
    output:
        points=PATHS.mesh_output("points"),
        springs=PATHS.mesh_output("springs"),
        triangles=PATHS.mesh_output("triangles"),
    log:
        "results/logs/meshes/{cut}_{angle}/mesh{mesh}.log",
    benchmark:
        "results/benchmarks/jobs/meshes/{cut}_{angle}/mesh{mesh}.tsv"
    conda:
        "../envs/umbrella.yaml"
    params:
        mesh=config["mesh"],
        geometry=config["geometry"],
    script:
        "../scripts/cut_mesh.py"
