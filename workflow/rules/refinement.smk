# Resolution study (part of `benchmarks`; docs/refinement.md): closure, height and rim
# radius vs points per surface, jagged vs exact cut faces.  Base meshes (one per
# resolution and replicate) are built by the same script as the study's; each
# (resolution, mode, replicate) job cuts and relaxes every study point.

from umbrella import figures as P
from umbrella.figures import registry as FIG
from umbrella.study import refinement as R

REFINE = R.study(config)
REFINE_JOBS = R.jobs(config)
# the figure's file: the figure registry (umbrella.figures.registry)
REFINEMENT_TARGETS = [
    "results/benchmarks/refinement.parquet",
    "results/benchmarks/refinement.md",
    *FIG.files(config, kind="refinement", target="benchmarks"),
]


rule refine_base:
    output:
        points="results/refinement/meshes/n{n}/mesh{mesh}.points.parquet",
        triangles="results/refinement/meshes/n{n}/mesh{mesh}.triangles.parquet",
    log:
        "results/logs/refinement/meshes/n{n}/mesh{mesh}.log",
    benchmark:
        "results/benchmarks/jobs/refinement/meshes/n{n}/mesh{mesh}.tsv"
    wildcard_constraints:
        n=r"[0-9]+",
    conda:
        "../envs/umbrella.yaml"
    params:
        geometry=config["geometry"],
        mesh=lambda wc: {**config["mesh"], "points_per_surface": int(wc.n)},
    script:
        "../scripts/base_mesh.py"


rule refine_runs:
    input:
        points="results/refinement/meshes/n{n}/mesh{mesh}.points.parquet",
        triangles="results/refinement/meshes/n{n}/mesh{mesh}.triangles.parquet",
    output:
        "results/refinement/runs/n{n}/{faces}/mesh{mesh}.parquet",
    log:
        "results/logs/refinement/runs/n{n}/{faces}/mesh{mesh}.log",
    benchmark:
        "results/benchmarks/jobs/refinement/runs/n{n}/{faces}/mesh{mesh}.tsv"
    wildcard_constraints:
        n=r"[0-9]+",
        faces=r"jagged|exact",
    conda:
        "../envs/umbrella.yaml"
    params:
        cfg={
            k: config[k]
            for k in ("geometry", "mesh", "relax", "metrics", "refinement")
        },
    script:
        "../scripts/refine_runs.py"


rule refine_table:
    input:
        [
            f"results/refinement/runs/n{n}/{m}/mesh{i}.parquet"
            for n, i in REFINE_JOBS
            for m in REFINE["modes"]
        ],
    output:
        **FIG.report_outputs("benchmarks/refinement", config, report),
        table=REFINEMENT_TARGETS[0],
        markdown=REFINEMENT_TARGETS[1],
    log:
        "results/logs/benchmarks/refinement.log",
    conda:
        "../envs/umbrella.yaml"
    params:
        tol=REFINE["tol"],
        points=REFINE["points"],
    script:
        "../scripts/refine_table.py"


# With a contact scene in the contractile sweep (config/admissible.yaml) the figure has a third
# row: the paper's model (jagged) | exact faces (the sweep's baseline-scene runs, relaxed for
# its compare figure) | exact faces + contact.
CONTRACTILE = config["figures"]["contractile"]
CONTACT_SWEEP = FIG.compare_with_contact(config)

if config["refinement"]["compare_with"]:

    rule refinement_compare:
        input:
            jagged=config["refinement"]["compare_with"],
            exact="results/tables/runs.parquet",
        output:
            **FIG.report_outputs("compare/fig3d", config, report),
        log:
            "results/logs/figures/compare/fig3d_jagged_vs_exact.log",
        conda:
            "../envs/umbrella.yaml"
        params:
            sweep=CONTRACTILE,
            run_keys=lambda wc: [
                {**k, "scene": "baseline"}
                for k in P.sweep_keys(config["sweeps"][CONTRACTILE])
            ],
            contact_keys=lambda wc: (
                P.sweep_keys(config["sweeps"][CONTRACTILE]) if CONTACT_SWEEP else []
            ),
            scene=config["sweeps"][CONTRACTILE]["scene"] if CONTRACTILE else None,
            ps=[P.fmt(p) for p in config["sweeps"][CONTRACTILE]["p"]],
            band=config["metrics"]["proper_band"],
            mode=config["mesh"]["cut_faces"],
            points=config["mesh"]["points_per_surface"],
        script:
            "../scripts/refine_compare.py"
