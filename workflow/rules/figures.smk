# Figure panels: one local rule per panel (PNG + PDF, both in the report),
# drawn by umbrella.plots from the tables, meshes and final states.  The panel
# table, the files each panel reads and its parameters live in umbrella.plots
# (PANELS, panel_inputs, panel_params); which panels `all` asks for follows the
# config's `figures:` section (figure_targets() in common.smk).

from umbrella import plots as P


for _panel, (_fig_key, _category, _subcategory) in P.PANELS.items():

    rule:
        name:
            _panel
        input:
            **P.panel_inputs(config, _panel),
        output:
            png=report(
                f"results/figures/{_panel}.png",
                caption=f"../report/{_panel}.rst",
                category=_category,
                subcategory=_subcategory,
                labels={"panel": _panel, "format": "PNG"},
            ),
            pdf=report(
                f"results/figures/{_panel}.pdf",
                caption=f"../report/{_panel}.rst",
                category=_category,
                subcategory=_subcategory,
                labels={"panel": _panel, "format": "PDF"},
            ),
        params:
            **P.panel_params(config, _panel),
        log:
            f"results/logs/figures/{_panel}.log",
        localrule: True
        conda:
            "../envs/umbrella.yaml"
        script:
            "../scripts/figures.py"
