# Figure panels: one local rule per entry of the panel registry
# (umbrella.figures.panels.PANELS: the panel's sweep role, report place, the
# files it reads and its draw function; PNG + PDF, both in the report).  Its
# output files and report entries come from the figure registry
# (umbrella.figures.registry, one for every figure the workflow writes).
# Which panels `all` asks for follows the config's `figures:` section
# (figure_targets() in common.smk).  A new panel is a new registry entry:
# docs/extending.md, "Adding a figure".

from umbrella import figures as P
from umbrella.figures import registry as FIG

for _panel in P.PANELS.values():

    rule:
        name:
            _panel.name
        input:
            **P.panel_inputs(config, _panel.name),
        output:
            **FIG.report_outputs(_panel.name, config, report),
        log:
            f"results/logs/figures/{_panel.name}.log",
        # the panel's own time (umbrella.bench.overhead.study_wall)
        benchmark:
            f"results/benchmarks/jobs/figures/{_panel.name}.tsv"
        localrule: True
        conda:
            "../envs/umbrella.yaml"
        params:
            **P.panel_params(config, _panel.name),
        script:
            "../scripts/figures.py"
