# Scenes: questions the paper only raises in its Discussion (config `scenes:`).
# A scene's runs go through rule `relax` like every run, with exactly the
# scene's energy terms (umbrella.study.run.build_model).  Scenes with the
# `trajectory` effect are relaxed by `relax_trajectory` instead, which also
# writes the path (<run>.frames.parquet).  Which scene figures `all` asks for
# and what each reads come from umbrella.figures.scenes (scene_targets() in
# common.smk); each figure is in the report under "Scenes" (its files and report
# entry: the figure registry, umbrella.figures.registry).

from umbrella.figures import registry as FIG
from umbrella.figures import scenes as SP

SCENE_FIGURES = SP.scene_figures(config)
TRAJECTORY_SCENES = SP.trajectory_scenes(config)


if TRAJECTORY_SCENES:

    ruleorder: relax_trajectory > relax

    rule relax_trajectory:
        input:
            **RUN_INPUT,
        output:
            row=PATHS.run_output("row"),
            positions=PATHS.run_output("positions"),
            frames=PATHS.run_output("frames"),
        log:
            PATHS.run_log(),
        # no benchmark: as rule relax, the command writes the run's benchmark TSV
        wildcard_constraints:
            scene="|".join(TRAJECTORY_SCENES),
        conda:
            "../envs/umbrella.yaml"
        # as rule relax, plus writing the path
        threads: 1
        resources:
            **JOB_RESOURCES["relax_trajectory"],
            # as rule relax: members of one SLURM group must agree on string resources
            disk_mb=1000,
            tmpdir=SYSTEM_TMPDIR,
        params:
            job=relax_params,
        shell:
            RELAX_TRAJECTORY_CMD


for _sfig in SCENE_FIGURES:

    rule:
        name:
            f"scene_figure_{_sfig['name']}"
        input:
            **SP.figure_inputs(config, _sfig),
        output:
            **FIG.report_outputs(_sfig["name"], config, report),
        log:
            f"results/logs/figures/scenes/{_sfig['name']}.log",
        benchmark:
            f"results/benchmarks/jobs/figures/scenes/{_sfig['name']}.tsv"
        localrule: True
        conda:
            "../envs/umbrella.yaml"
        params:
            **SP.figure_params(config, _sfig),
        script:
            "../scripts/scene_figure.py"


# The gap profile of one run (umbrella.pipeline.jobs.gap_job): asked for by the `gap` scene figures,
# or by name for any run (docs/outputs.md).
rule gap_profile:
    input:
        **MESH_INPUT,
        positions=PATHS.run_output("positions"),
    output:
        gap=PATHS.gap_output(),
    log:
        PATHS.run_log("gap"),
    conda:
        "../envs/umbrella.yaml"
    params:
        scene=lambda wc: config["scenes"][wc.scene],
    script:
        "../scripts/gap_profile.py"
