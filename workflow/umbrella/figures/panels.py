"""The panel registry: one :class:`Panel` entry per figure panel of the paper.

An entry says which sweep the panel draws (its ``role``: the key of the
config's ``figures:`` section naming the sweep), where it sits in the report,
which runs' final states and which meshes it reads, which tables, and the
function that draws it from a :class:`~.data.PanelData`.  Everything the
rules need follows from the entry: :func:`figure_files` (what ``all`` asks
for), :func:`panel_inputs` and :func:`panel_params` (one rule per panel in
``figures.smk``), :func:`render_panel` (what ``scripts/figures.py`` runs).
A new panel is one entry in :data:`PANELS` (plus its figure function in
:mod:`.draw` and its caption ``workflow/report/<name>.rst``); see
docs/extending.md.

Importing this module is cheap (no matplotlib, no pandas): it runs at DAG time.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from umbrella.study.config import fmt, runs_of_sweep, sweep_cuts
from umbrella.figures.data import (
    PanelData, grid_keys, main_p, mesh_files, mesh_xyz, positions_files, rows_for, run_key,
    select_runs, series_keys, sweep_keys, sweep_of, sweep_summary
)

TABLES = {"runs": "results/tables/runs.parquet", "fit": "results/tables/closure_fit.parquet"}
FORMATS = ("png", "pdf")


def panel_file(name, ext):
    """Output file of panel ``name`` in format ``ext`` (one of :data:`FORMATS`)."""
    return f"results/figures/{name}.{ext}"


@dataclass(frozen=True)
class Panel:
    """One figure panel: what it draws, from which files, with which function.

    ``states(cfg, sweep)`` -> the run keys whose final states it draws (their
    positions and meshes become inputs, in this order); ``meshes(cfg, sweep)``
    -> run keys of meshes it draws without a final state (default: those of
    ``states``).  ``tables``: keys of :data:`TABLES` it reads.
    ``whole_sweep``: ``params['sweep_keys']`` lists every run of the sweep
    (all cuts and angles), not only those of its first cut and angle.
    ``when(sweep)``: False if the sweep cannot give this panel (no rule
    output asked for).  ``draw(data)`` -> the matplotlib Figure.
    """

    name: str
    role: str
    category: str
    subcategory: str
    draw: Callable
    states: Callable | None = None
    meshes: Callable | None = None
    tables: tuple = ("runs",)
    whole_sweep: bool = False
    when: Callable | None = None

    @property
    def caption(self):
        """The report caption, relative to ``workflow/``."""
        return f"report/{self.name}.rst"


# ============================================================================ run keys of a panel


def _grid(cfg, sw):
    return grid_keys(sw)


def _example(cfg, sw):
    l0, lR, p = cfg["figures"]["example"]
    return [run_key(sw, l0, lR, p)]


def _marked(cfg, sw):
    return [run_key(sw, l0, lR, main_p(sw)) for l0, lR in cfg["figures"]["marked"]]


def _series(cfg, sw):
    return series_keys(sw)


def _smallest_linear(cfg, sw):
    return [min((k for k in series_keys(sw) if k["cut"] == "linear"), key=lambda k: float(k["angle"]))]


def _two_meshes(cfg, sw):
    return [run_key(sw, 1, 1, 1, mesh=i) for i in range(min(2, sw["meshes"]))]


def _first_mesh(cfg, sw):
    return [run_key(sw, 1, 1, 1)]


def _has_linear(sw):
    return "linear" in sweep_cuts(sw)


def _several_angles(sw):
    return len(sw["angle"]) >= 2


# ============================================================================ draw functions


def _title(params, extra=""):
    return f"sweep '{params['sweep']}' (scene {params['scene_name']})" + (f"; {extra}" if extra else "")


def _where(k, mesh=True):
    return f"{k['cut']} {k['angle']}°" + (f", mesh {k['mesh']}" if mesh else "")


def _n_meshes(summ):
    return int(summ["n"].max()) if len(summ) else 0


def draw_meshes(d):
    from umbrella.figures.draw import fig_meshes

    keys = d.params["mesh_keys"]
    meshes = d.meshes
    d.log(f"{d.params['panel']}: {len(meshes)} meshes of {keys[0]['cut']}_{keys[0]['angle']}")
    return fig_meshes(meshes, [f"mesh {k['mesh']} ({k['cut']} {k['angle']}°)" for k in keys])


def draw_example(d):
    from umbrella.study.run import strain_field, widest_radius
    from umbrella.model.strain import rest_lengths
    from umbrella.figures.draw import fig_example

    k, m, x = d.states[0]
    field = strain_field(d.params["scene"], k["lambda0"], k["lambdaR"], k["p"])
    sp = m["springs"]
    rest = rest_lengths(mesh_xyz(m), sp["i"].to_numpy(int), sp["j"].to_numpy(int), field,
                        widest_radius(m))
    return fig_example(m, x, rest, title=_title(
        d.params, f"{_where(k)}, $\\lambda_0={k['lambda0']}$, $\\lambda_R={k['lambdaR']}$, $p={k['p']}$"))


def state_grid(quantity, view):
    """Draw function of a grid of final states with ``quantity`` as background (Fig. 2c)."""

    def draw_state_grid(d):
        from umbrella.figures.draw import fig_state_grid, p_title

        rows = select_runs(d.runs, d.params["state_keys"])
        st = {(round(float(k["lambda0"]), 9), round(float(k["lambdaR"]), 9)): (m, x) for k, m, x in d.states}
        k0 = d.params["state_keys"][0]
        d.log(f"{d.params['panel']}: {len(rows)} run rows, {len(st)} states")
        return fig_state_grid(rows, st, quantity, view, title=_title(d.params, f"{_where(k0)}, {p_title(k0['p'])}"))

    return draw_state_grid


def radius(fits):
    """Draw function of the radii vs lambda0 of mesh 0 at the main p (Fig. 2e)."""

    def draw_radius(d):
        from umbrella.figures.draw import fig_radius, p_title

        keys = [k for k in d.params["sweep_keys"] if k["mesh"] == "0" and k["p"] == d.params["p"]]
        return fig_radius(select_runs(d.runs, keys), fits=fits,
                          title=_title(d.params, f"{_where(keys[0], False)}, mesh 0, {p_title(d.params['p'])}"))

    return draw_radius


def phase(std):
    """Draw function of the mean (phase diagram) or std over meshes at the main p (Fig. 3a, 3b)."""

    def draw_phase(d):
        from umbrella.figures.draw import fig_heatmap, p_title

        keys = [k for k in d.params["sweep_keys"] if k["p"] == d.params["p"]]
        summ = sweep_summary(d.runs, keys)
        title = _title(d.params, f"{_where(keys[0], False)}, {p_title(d.params['p'])}, "
                       f"{'std' if std else 'mean'} over {_n_meshes(summ)} meshes")
        if std:
            return fig_heatmap(summ, "alpha_ratio_std", title=title, std=True)
        return fig_heatmap(summ, "alpha_ratio", band=d.params["proper_band"], marked=d.params["marked"],
                           title=title)

    return draw_phase


def draw_marked(d):
    from umbrella.figures.draw import fig_marked_states, p_title

    rows = rows_for(d.runs, d.params["state_keys"])
    bad = ~rows["converged"].astype(bool)
    if bad.any():
        d.log(f"{d.params['panel']}: {int(bad.sum())} marked run(s) missing from runs.parquet or not converged")
    k0 = d.params["state_keys"][0]
    return fig_marked_states([(m, x) for _, m, x in d.states], rows.reset_index(drop=True),
                             title=_title(d.params, f"{_where(k0)}, {p_title(d.params['p'])}"))


def heatmaps(quantity):
    """Draw function of one ``quantity`` heatmap per p, mean over meshes (Fig. 3d)."""

    def draw_heatmaps(d):
        from umbrella.figures.draw import fig_heatmaps

        summ = sweep_summary(d.runs, d.params["sweep_keys"])
        k0 = d.params["sweep_keys"][0]
        return fig_heatmaps(summ, quantity, d.params["ps"],
                            band=d.params["proper_band"] if quantity == "alpha_ratio" else None,
                            title=_title(d.params, f"{_where(k0, False)}, mean over {_n_meshes(summ)} mesh(es)"))

    return draw_heatmaps


def draw_radius_panels(d):
    from umbrella.figures.draw import fig_radius_panels

    summ = sweep_summary(d.runs, d.params["sweep_keys"])
    k0 = d.params["sweep_keys"][0]
    return fig_radius_panels(summ, d.params["ps"], title=_title(
        d.params, f"{_where(k0, False)}, mean over {_n_meshes(summ)} meshes"))


def draw_initial(d):
    from umbrella.figures.draw import fig_initial

    k = d.params["mesh_keys"][0]
    return fig_initial(d.meshes[0], title=_title(d.params, _where(k)))


def draw_angle_series(d):
    from umbrella.figures.draw import fig_angle_series, p_title

    rows = select_runs(d.runs, d.params["state_keys"])
    st = {(k["cut"], round(float(k["angle"]), 9)): (m, x) for k, m, x in d.states}
    k0 = d.params["state_keys"][0]
    return fig_angle_series(rows, st, title=_title(
        d.params, f"mesh 0, $\\lambda_0={k0['lambda0']}$, $\\lambda_R={k0['lambdaR']}$, {p_title(k0['p'])}"))


def draw_closure_law(d):
    from umbrella.figures.draw import fig_closure_law

    rows = select_runs(d.runs, d.params["sweep_keys"])
    return fig_closure_law(rows, d.fit, title=_title(d.params, f"{len(rows)} runs"))


def draw_cross_section(d):
    from umbrella.figures.draw import fig_cross_section

    k, m, x = d.states[0]
    return fig_cross_section(m, x, title=_title(
        d.params, f"{_where(k)}, final $\\lambda_0={k['lambda0']}$, $\\lambda_R={k['lambdaR']}$, $p={k['p']}$"))


def draw_tip_intervals(d):
    from umbrella.figures.draw import fig_tip_intervals

    keys = [k for k in d.params["sweep_keys"] if k["cut"] == "linear" and k["mesh"] == "0"]
    return fig_tip_intervals(select_runs(d.runs, keys), d.params["tip_z"], d.params["tip_z_wide"],
                             title=_title(d.params, "linear cuts, mesh 0"))


# ============================================================================ the registry

_F2, _F3, _F4, _F5, _S1, _S2 = "Figure 2", "Figure 3", "Figure 4", "Figure 5", "Figure S1", "Figure S2"

PANELS = {p.name: p for p in (
    Panel("fig2a", "contractile", _F2, "2a meshes", draw_meshes, meshes=_two_meshes, tables=()),
    Panel("fig2b", "contractile", _F2, "2b example run", draw_example, states=_example),
    Panel("fig2c", "contractile", _F2, "2c contractile: opening angle", state_grid("alpha_ratio", "top"),
          states=_grid),
    Panel("fig2d", "contractile", _F2, "2d contractile: height", state_grid("height_ratio", "side"),
          states=_grid),
    Panel("fig2e", "contractile", _F2, "2e contractile: radii", radius("ends")),
    Panel("fig2f", "extensile", _F2, "2f extensile: opening angle", state_grid("alpha_ratio", "top"),
          states=_grid),
    Panel("fig2g", "extensile", _F2, "2g extensile: height", state_grid("height_ratio", "side"),
          states=_grid),
    Panel("fig2h", "extensile", _F2, "2h extensile: radii", radius("split")),
    Panel("fig3a", "contractile", _F3, "3a phase diagram", phase(std=False)),
    Panel("fig3b", "contractile", _F3, "3b standard deviation", phase(std=True)),
    Panel("fig3c", "contractile", _F3, "3c closure levels", draw_marked, states=_marked),
    Panel("fig3d", "contractile", _F3, "3d powers p", heatmaps("alpha_ratio")),
    Panel("fig3e", "contractile", _F3, "3e radii for each p", draw_radius_panels),
    Panel("fig4a", "spiral", _F4, "4a spiral: opening angle", state_grid("alpha_ratio", "top"),
          states=_grid),
    Panel("fig4b", "spiral", _F4, "4b spiral mesh", draw_initial, meshes=_first_mesh, tables=()),
    Panel("fig4c", "spiral", _F4, "4c spiral: height", state_grid("height_ratio", "side"), states=_grid),
    Panel("fig4d", "spiral", _F4, "4d spiral: powers p", heatmaps("alpha_ratio")),
    Panel("fig5a", "linear15", _F5, "5a 15 deg linear", state_grid("alpha_ratio", "top"), states=_grid),
    Panel("fig5b", "linear45", _F5, "5b 45 deg linear", state_grid("alpha_ratio", "top"), states=_grid),
    Panel("fig5c", "angles", _F5, "5c cut-angle series", draw_angle_series, states=_series,
          whole_sweep=True),
    Panel("fig5d", "angles", _F5, "5d closure law", draw_closure_law, tables=("runs", "fit"),
          whole_sweep=True, when=_several_angles),
    Panel("figS1a", "contractile", _S1, "S1a opening angle", heatmaps("alpha_ratio")),
    Panel("figS1b", "contractile", _S1, "S1b 3D distance", heatmaps("d3d_ratio")),
    Panel("figS1c", "contractile", _S1, "S1c 2D distance", heatmaps("d2d_ratio")),
    Panel("figS2a", "angles", _S2, "S2a residual opening", draw_cross_section, states=_smallest_linear,
          tables=(), when=_has_linear),
    Panel("figS2b", "angles", _S2, "S2b tip interval", draw_tip_intervals, whole_sweep=True,
          when=_has_linear),
)}


# ============================================================================ what the rules ask


def panel(name):
    """The registry entry of panel ``name``."""
    try:
        return PANELS[name]
    except KeyError:
        raise ValueError(f"unknown panel {name!r}; accepted: {', '.join(PANELS)}") from None


def _state_keys(cfg, p, sw):
    return p.states(cfg, sw) if p.states else []


def _mesh_keys(cfg, p, sw):
    return p.meshes(cfg, sw) if p.meshes else _state_keys(cfg, p, sw)


def is_drawable(cfg, p):
    """True when panel ``p``'s sweep is set (and can give it: ``Panel.when``)."""
    name, sw = sweep_of(cfg, p.role)
    return bool(name) and (p.when is None or p.when(sw))


def drawable_panels(cfg):
    """Panels whose sweep is set (and can give them: ``Panel.when``)."""
    return [p.name for p in PANELS.values() if is_drawable(cfg, p)]


def figure_files(cfg):
    """PNG and PDF of every drawable panel."""
    return [panel_file(p, ext) for p in drawable_panels(cfg) for ext in FORMATS]


def panel_inputs(cfg, name):
    """Named input file lists of a panel (for ``input: **...``)."""
    p = panel(name)
    sweep, sw = sweep_of(cfg, p.role)
    if not sweep:
        return {}
    out = {t: TABLES[t] for t in p.tables}
    meshes = mesh_files(_mesh_keys(cfg, p, sw))
    if meshes:
        out["meshes"] = meshes
    states = _state_keys(cfg, p, sw)
    if states:
        out["positions"] = positions_files(states)
    return out


def panel_params(cfg, name):
    """Everything but files a panel's drawing needs (JSON-able)."""
    p = panel(name)
    sweep, sw = sweep_of(cfg, p.role)
    if not sweep:
        return dict(panel=name, sweep=None)
    return dict(panel=name, sweep=sweep, scene_name=sw["scene"], scene=cfg["scenes"][sw["scene"]],
                state_keys=_state_keys(cfg, p, sw), mesh_keys=_mesh_keys(cfg, p, sw),
                sweep_keys=runs_of_sweep(sw) if p.whole_sweep else sweep_keys(sw),
                p=main_p(sw), ps=[fmt(v) for v in sw["p"]],
                marked=[list(m) for m in cfg["figures"]["marked"]],
                example=list(cfg["figures"]["example"]),
                proper_band=list(cfg["metrics"]["proper_band"]),
                tip_z=list(cfg["metrics"]["tip_z"]), tip_z_wide=list(cfg["metrics"]["tip_z_wide"]))


def render_panel(name, inputs, params, png, pdf, log=print):
    """Draw one panel from its input files (dict of paths) and params; write PNG and PDF."""
    from umbrella.figures.draw import save

    fig = panel(name).draw(PanelData(inputs, params, log))
    save(fig, png, pdf)
    log(f"{name}: wrote {png} and {pdf}")


def draw_panel(out, inputs, params, log=print):
    """The registry's draw function of every panel (:func:`umbrella.figures.registry.draw`):
    :func:`render_panel` of ``params['panel']`` into ``out['png']`` and ``out['pdf']``."""
    render_panel(params["panel"], inputs, params, out["png"], out["pdf"], log=log)
