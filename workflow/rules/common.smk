# Input functions and the run/mesh lists derived from the validated config.
# (Only definitions here: snakemake --lint wants defs and rules apart.)

RUNS = C.all_runs(config)
MESHES = C.all_meshes(config)
N_REPLICATES = C.max_replicates(config)


wildcard_constraints:
    scene=r"[A-Za-z0-9_]+",
    cut=r"linear|spiral|none",
    angle=C.NUMBER_RE,
    mesh=r"[0-9]+",
    lambda0=C.NUMBER_RE,
    lambdaR=C.NUMBER_RE,
    p=C.NUMBER_RE,


def run_files(kind, runs=None):
    """Output paths of the given runs ('row' or 'positions')."""
    return [f"results/runs/{C.run_stem(r)}.{kind}.parquet" for r in (RUNS if runs is None else runs)]


def sweep_runs(name):
    return C.runs_of_sweep(config["sweeps"][name])


def mesh_files(wc):
    stem = f"results/meshes/{wc.cut}_{wc.angle}/mesh{wc.mesh}"
    return {k: f"{stem}.{k}.parquet" for k in ("points", "springs", "triangles")}


def export_targets():
    if not config["export"]["ply"]:
        return []
    return [f"results/export/{C.run_stem(r)}.{s}.ply" for r in RUNS for s in ("initial", "final")]


def figure_targets():
    """Every figure panel (PNG and PDF) the config's `figures` section can draw
    (the panel registry, umbrella.plots.panels; imports no matplotlib)."""
    from umbrella.plots import figure_files

    return figure_files(config)


def scene_targets():
    """Scene figures under results/figures/scenes/ (umbrella.scene_plots; see scenes.smk)."""
    from umbrella import scene_plots as SP

    return [path for fig in SP.scene_figures(config) for path in SP.figure_outputs(fig)]
