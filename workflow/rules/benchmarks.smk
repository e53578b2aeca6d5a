# What accuracy costs in time (README "What accuracy costs"); not part of `all`:
#   snakemake --cores 2 benchmarks
# Study sizes: the schema's `benchmarks` defaults (one place), overridden by a config `benchmarks:` section.
# Every timed job runs on one thread (Snakemake sets the BLAS thread variables
# to `threads`); two run side by side on 2 cores, except the scaling-only sizes,
# which reserve both cores and run alone (still on one BLAS thread).

# not umbrella.bench.report: no numpy/pandas/scipy at parse time
from umbrella.bench import settings as BM

# the figures' files and report entries (cheap to import too)
from umbrella.figures import registry as FIG

BENCH = BM.bench_config(config)
BENCH_PROBLEMS = BENCH["problems"]
BENCH_ACC_N = BENCH["accuracy"]["points_per_surface"]
BENCH_ACC_REP = BENCH["accuracy"]["replicate"]
BENCH_RES_N = [int(n) for n in BENCH["resolution"]["points_per_surface"]]
BENCH_RES_MESHES = int(BENCH["resolution"]["meshes"])
BENCH_SCALE_N = [int(n) for n in BENCH["scaling"]["points_per_surface"]]
BENCH_LARGE_N = [n for n in BENCH_SCALE_N if n not in BENCH_RES_N]
BENCH_RES_PROBLEM = BENCH_PROBLEMS[BENCH["resolution"]["problem"]]
BENCH_SCALE_PROBLEM = BENCH_PROBLEMS[BENCH["scaling"]["problem"]]
BENCH_OVERHEAD_N = int(BENCH["overhead"]["points_per_surface"])
BENCH_RES_FILES = [
    f"results/benchmarks/solve/n{n}/mesh{i}.parquet"
    for n in BENCH_RES_N
    for i in range(BENCH_RES_MESHES)
]
BENCH_SCALE_FILES = [
    f"results/benchmarks/solve/n{n}/mesh0.parquet" for n in BENCH_SCALE_N
]
BENCH_ACC_MESH = {
    name: (
        f"results/benchmarks/meshes/n{BENCH_ACC_N}/{pr['cut']}_{BM.angle_str(pr['angle'])}/"
        f"mesh{BENCH_ACC_REP}.points.parquet"
    )
    for name, pr in BENCH_PROBLEMS.items()
}
BENCH_SOLVE_MESH = (
    f"results/benchmarks/meshes/n{{npts}}/{BENCH_RES_PROBLEM['cut']}_"
    f"{BM.angle_str(BENCH_RES_PROBLEM['angle'])}/mesh{{mesh}}.points.parquet"
)
BENCH_LARGE_MESH = (
    f"results/benchmarks/meshes/n{{npts}}/{BENCH_SCALE_PROBLEM['cut']}_"
    f"{BM.angle_str(BENCH_SCALE_PROBLEM['angle'])}/mesh{{mesh}}.points.parquet"
)
BENCH_RES_RE = "|".join(str(n) for n in BENCH_RES_N)
BENCH_LARGE_RE = "|".join(str(n) for n in BENCH_LARGE_N) or "NONE"


rule benchmarks:
    input:
        accuracy="results/benchmarks/accuracy.parquet",
        speedups="results/benchmarks/accuracy_speedups.parquet",
        same_error="results/benchmarks/accuracy_same_error.parquet",
        resolution="results/benchmarks/resolution.parquet",
        scaling="results/benchmarks/scaling.parquet",
        scaling_fit="results/benchmarks/scaling_fit.parquet",
        overhead="results/benchmarks/overhead.parquet",
        imports="results/benchmarks/overhead_imports.parquet",
        cost="results/benchmarks/study_cost.parquet",
        study_wall="results/benchmarks/study_wall.parquet",
        refinement=REFINEMENT_TARGETS,  # workflow/rules/refinement.smk
        figures=FIG.files(config, kind="benchmark", target="benchmarks"),
    output:
        "results/benchmarks/summary.md",
    log:
        "results/logs/benchmarks/summary.log",
    conda:
        "../envs/umbrella.yaml"
    params:
        targets=BENCH["targets"],
    script:
        "../scripts/bench_summary.py"


rule bench_mesh:
    output:
        points="results/benchmarks/meshes/n{npts}/{cut}_{angle}/mesh{mesh}.points.parquet",
        springs="results/benchmarks/meshes/n{npts}/{cut}_{angle}/mesh{mesh}.springs.parquet",
        triangles="results/benchmarks/meshes/n{npts}/{cut}_{angle}/mesh{mesh}.triangles.parquet",
    log:
        "results/logs/benchmarks/meshes/n{npts}/{cut}_{angle}/mesh{mesh}.log",
    wildcard_constraints:
        npts=r"[0-9]+",
    conda:
        "../envs/umbrella.yaml"
    params:
        mesh=config["mesh"],
        geometry=config["geometry"],
    script:
        "../scripts/bench_mesh.py"


# the meshes of the scaling-only sizes, so their long solves can start first
ruleorder: bench_mesh_large > bench_mesh


use rule bench_mesh as bench_mesh_large with:
    wildcard_constraints:
        npts=BENCH_LARGE_RE,
    priority: 10


# study 1: one job per parameter point
rule bench_accuracy:
    input:
        points=lambda wc: BENCH_ACC_MESH[wc.problem],
    output:
        summary="results/benchmarks/accuracy/{problem}.summary.parquet",
        trace="results/benchmarks/accuracy/{problem}.trace.parquet",
    log:
        "results/logs/benchmarks/accuracy/{problem}.log",
    wildcard_constraints:
        problem="|".join(BENCH_PROBLEMS),
    priority: 5
    conda:
        "../envs/umbrella.yaml"
    threads: 1
    params:
        problem=lambda wc: BENCH_PROBLEMS[wc.problem],
        accuracy=BENCH["accuracy"],
        relax=config["relax"],
        metrics=config["metrics"],
    script:
        "../scripts/bench_accuracy.py"


# studies 2 and 3: one Newton solve per (resolution, replicate), each its own process
rule bench_solve:
    input:
        points=BENCH_SOLVE_MESH,
    output:
        "results/benchmarks/solve/n{npts}/mesh{mesh}.parquet",
    log:
        "results/logs/benchmarks/solve/n{npts}/mesh{mesh}.log",
    wildcard_constraints:
        npts=BENCH_RES_RE,
    conda:
        "../envs/umbrella.yaml"
    threads: 1
    params:
        problem=BENCH_RES_PROBLEM,
        name=BENCH["resolution"]["problem"],
        solve=BENCH["solve"],
        relax=config["relax"],
        metrics=config["metrics"],
    script:
        "../scripts/bench_solve.py"


# the scaling-only sizes: the longest jobs, started first
rule bench_solve_large:
    input:
        points=BENCH_LARGE_MESH,
    output:
        "results/benchmarks/solve/n{npts}/mesh{mesh}.parquet",
    log:
        "results/logs/benchmarks/solve/n{npts}/mesh{mesh}.log",
    wildcard_constraints:
        npts=BENCH_LARGE_RE,
    priority: 10
    conda:
        "../envs/umbrella.yaml"
    # both cores reserved, so nothing runs beside these longest, memory-bound
    # solves (a neighbour slows them: docs/performance.md); still one BLAS thread
    # (bench_solve.py sets it before numpy loads)
    threads: 2
    params:
        problem=BENCH_SCALE_PROBLEM,
        name=BENCH["scaling"]["problem"],
        solve=BENCH["solve"],
        relax=config["relax"],
        metrics=config["metrics"],
    script:
        "../scripts/bench_solve.py"


rule bench_overhead:
    input:
        points=(
            f"results/benchmarks/meshes/n{BENCH_OVERHEAD_N}/linear_30/mesh0.points.parquet"
        ),
        springs=(
            f"results/benchmarks/meshes/n{BENCH_OVERHEAD_N}/linear_30/mesh0.springs.parquet"
        ),
    output:
        table="results/benchmarks/overhead.parquet",
        imports="results/benchmarks/overhead_imports.parquet",
        calls="results/benchmarks/overhead_calls.parquet",
    log:
        "results/logs/benchmarks/overhead.log",
    conda:
        "../envs/umbrella.yaml"
    # both cores reserved: its timings are of one process each (the dry runs against
    # Snakemake's floor, the job overheads); beside a long solve on the other core the
    # same dry runs take much longer (docs/performance.md)
    threads: 2
    params:
        relax=config["relax"],
        metrics=config["metrics"],
        overhead=BENCH["overhead"],
    script:
        "../scripts/bench_overhead.py"


rule bench_gather_accuracy:
    input:
        summaries=expand(
            "results/benchmarks/accuracy/{problem}.summary.parquet",
            problem=BENCH_PROBLEMS,
        ),
        traces=expand(
            "results/benchmarks/accuracy/{problem}.trace.parquet",
            problem=BENCH_PROBLEMS,
        ),
    output:
        **FIG.report_outputs("benchmarks/accuracy", config, report),
        summary="results/benchmarks/accuracy.parquet",
        trace="results/benchmarks/accuracy_trace.parquet",
        speedups="results/benchmarks/accuracy_speedups.parquet",
        same_error="results/benchmarks/accuracy_same_error.parquet",
    log:
        "results/logs/benchmarks/accuracy.log",
    conda:
        "../envs/umbrella.yaml"
    params:
        study="accuracy",
        alpha_tol=BENCH["accuracy"]["alpha_tol"],
        force_tol=BENCH["accuracy"]["force_tol"],
    script:
        "../scripts/bench_gather.py"


rule bench_resolution:
    input:
        rows=BENCH_RES_FILES,
        extra=[f"results/benchmarks/solve/n{n}/mesh0.parquet" for n in BENCH_LARGE_N],
    output:
        **FIG.report_outputs("benchmarks/resolution", config, report),
        table="results/benchmarks/resolution.parquet",
        runs="results/benchmarks/resolution_runs.parquet",
    log:
        "results/logs/benchmarks/resolution.log",
    conda:
        "../envs/umbrella.yaml"
    params:
        study="resolution",
        alpha_tol=BENCH["resolution"]["alpha_tol"],
    script:
        "../scripts/bench_gather.py"


rule bench_scaling:
    input:
        rows=BENCH_SCALE_FILES,
    output:
        **FIG.report_outputs("benchmarks/scaling", config, report),
        table="results/benchmarks/scaling.parquet",
        fits="results/benchmarks/scaling_fit.parquet",
    log:
        "results/logs/benchmarks/scaling.log",
    conda:
        "../envs/umbrella.yaml"
    params:
        study="scaling",
        fit_from=BENCH["scaling"]["fit_from"],
        target=(50000, BENCH["targets"]["solve_50k_s"]),
    script:
        "../scripts/bench_gather.py"


# study 4: projection from the per-job overhead and the measured solve times;
# uses results/benchmarks/jobs/**.tsv (the pipeline's benchmark: files) when
# they exist at the time this runs
rule bench_study_cost:
    input:
        overhead="results/benchmarks/overhead.parquet",
        accuracy="results/benchmarks/accuracy.parquet",
        mesh=BENCH_ACC_MESH[BENCH["resolution"]["problem"]],
    output:
        table="results/benchmarks/study_cost.parquet",
    log:
        "results/logs/benchmarks/study_cost.log",
    conda:
        "../envs/umbrella.yaml"
    params:
        study="cost",
        n_runs=len(RUNS),
        n_meshes=len(MESHES),
        n_base=N_REPLICATES,
        jobs=(
            [f"runs/{C.run_stem(r)}" for r in RUNS]
            + [f"meshes/{c}_{a}/mesh{i}" for c, a, i in MESHES]
            + [f"meshes/base/mesh{i}" for i in range(N_REPLICATES)]
        ),
        cores=BENCH["cost"]["cores"],
        force_tol=BENCH["accuracy"]["force_tol"],
        tsv_dir=BENCH["cost"]["tsv_dir"],
    script:
        "../scripts/bench_gather.py"


# study 5: the shipped study itself, run from empty in a temporary directory and
# timed against its solve floor (umbrella.bench.overhead.study_wall).  It
# reserves every core, so nothing else of `benchmarks` runs beside it.
rule bench_study_wall:
    output:
        table="results/benchmarks/study_wall.parquet",
    log:
        "results/logs/benchmarks/study_wall.log",
    conda:
        "../envs/umbrella.yaml"
    threads: BENCH["cost"]["cores"]
    params:
        cores=BENCH["cost"]["cores"],
        target_ratio=BENCH["targets"]["study_floor_ratio"],
    script:
        "../scripts/bench_study_wall.py"


# Contact convergence (issue 28): exact faces, barrier contact at every range x resolution x point,
# each job with its no-contact baseline (docs/benchmarks.md "Contact convergence"); not in `benchmarks`:
#   snakemake --cores 2 bench_contact
BENCH_CONTACT = BENCH["contact"]


rule bench_contact:
    input:
        expand(
            "results/benchmarks/contact/n{npts}/{point}.parquet",
            npts=BENCH_CONTACT["points_per_surface"],
            point=list(BENCH_CONTACT["points"]),
        ),
    output:
        **FIG.report_outputs("benchmarks/contact", config, report),
        runs="results/benchmarks/contact/runs.parquet",
        table="results/benchmarks/contact/limit.parquet",
    log:
        "results/logs/benchmarks/contact/gather.log",
    conda:
        "../envs/umbrella.yaml"
    script:
        "../scripts/bench_contact.py"


rule bench_contact_point:
    output:
        "results/benchmarks/contact/n{npts}/{point}.parquet",
    log:
        "results/logs/benchmarks/contact/n{npts}/{point}.log",
    wildcard_constraints:
        npts=r"[0-9]+",
        point="|".join(BENCH_CONTACT["points"]),
    conda:
        "../envs/umbrella.yaml"
    threads: 1
    params:
        contact=BENCH_CONTACT,
        point=lambda wc: BENCH_CONTACT["points"][wc.point],
        mesh=config["mesh"],
        geometry=config["geometry"],
        relax=config["relax"],
        metrics=config["metrics"],
    script:
        "../scripts/bench_contact.py"
