"""Scene figures (questions the paper only raises in its Discussion).

Which figures a config asks for, and the files each reads, are pure
functions of the config (:func:`scene_figures`, :func:`figure_inputs`,
:func:`figure_params`; used by ``workflow/rules/scenes.smk`` at DAG time,
importing nothing heavy).  A sweep gets

``uncut``
    when it has ``cut: none`` runs: side and top views of the uncut umbrella,
    initial vs final, and the height / radius ratios (first run, mesh 0).
``compare``
    when its scene differs from ``baseline`` in physics (strain, stiffness,
    contact or pin; ``trajectory`` alone changes nothing): the same run keys
    under the ``baseline`` scene are relaxed too and drawn beside it --
    alpha-ratio heatmaps (scene | baseline | difference) for a lambda grid,
    else final states (top and side views) and the ratios of scene, baseline
    and the baseline at ``figures.example``.
``trajectory``
    when its scene has the ``trajectory`` effect: an animated GIF of the
    relaxation path (first cut run) and a PNG strip of four frames with the
    alpha ratio along the path.
``gap``
    when its scene has the ``contact`` effect: where the wound stays open -- the
    gap profile (:func:`umbrella.study.metrics.gap_profile`: opening against the position
    along the cut, each surface) of the sweep's grid points nearest to the three
    ``figures.marked`` points (under-, properly and over-closing in the paper's
    model) at the p nearest ``figures.example``'s, mesh 0, with and without contact.

Drawing helpers (state wireframes, heatmaps, view windows, colour maps) come
from :mod:`umbrella.figures.draw` and the loading / alignment of states from
:mod:`umbrella.figures.data`, so scene figures look like the paper's.
"""

from __future__ import annotations

import numpy as np

from umbrella.figures.data import mesh_xyz

OUT_DIR = "results/figures/scenes"
KINDS = ("uncut", "compare", "trajectory", "gap")
PHYSICS_KEYS = ("lambda_thetatheta", "lambda_zz", "stiffness")


# ============================================================================ selection (DAG time)

def run_path(k, what):
    """results/runs/... file of run key ``k`` (what: row, positions, frames)."""
    from umbrella.study.config import run_stem

    return f"results/runs/{run_stem(k)}.{what}.parquet"


def _is_default(scene, key, default):
    return scene.get(key, default) in (default, None)


def changes_physics(scene):
    """True when a scene's equilibrium can differ from the baseline scene's."""
    eff = set(scene.get("effects", []))
    if eff & {"contact", "pin"}:
        return True
    if not _is_default(scene, "lambda_thetatheta", 1.0) or not _is_default(scene, "lambda_zz", 1.0):
        return True
    st = scene.get("stiffness") or {}
    return any(float(st.get(k, 1.0)) != 1.0 for k in ("outer", "inner", "cross"))


def trajectory_scenes(cfg):
    """Names of scenes with the ``trajectory`` effect (their runs also write frames)."""
    return sorted(n for n, s in cfg["scenes"].items() if "trajectory" in s.get("effects", []))


def _sweep_keys(cfg, sweep):
    from umbrella.study.config import runs_of_sweep

    return runs_of_sweep(cfg["sweeps"][sweep])


def scene_figures(cfg):
    """[{name, sweep, kind}] of every scene figure the config can draw."""
    out = []
    for sweep, sw in cfg["sweeps"].items():
        scene = cfg["scenes"][sw["scene"]]
        keys = _sweep_keys(cfg, sweep)
        cuts = {k["cut"] for k in keys}
        kinds = []
        if "none" in cuts:
            kinds.append("uncut")
        if sw["scene"] != "baseline" and changes_physics(scene) and cuts - {"none"}:
            kinds.append("compare")
        if "trajectory" in scene.get("effects", []) and keys:
            kinds.append("trajectory")
        if "contact" in scene.get("effects", []) and cuts - {"none"}:
            kinds.append("gap")
        out += [dict(name=f"{sweep}_{kind}", sweep=sweep, kind=kind) for kind in kinds]
    return out


def figure_files(fig):
    """``{ext: path}`` of a scene figure: its PNG, and the GIF of a trajectory."""
    exts = ("png", "gif") if fig["kind"] == "trajectory" else ("png",)
    return {ext: f"{OUT_DIR}/{fig['name']}.{ext}" for ext in exts}


def _baseline(k):
    return {**k, "scene": "baseline"}


def _example_key(cfg, k):
    from umbrella.study.config import fmt

    l0, lR, p = cfg["figures"]["example"]
    return {**k, "scene": "baseline", "lambda0": fmt(l0), "lambdaR": fmt(lR), "p": fmt(p)}


def _is_grid(keys):
    return len({k["lambda0"] for k in keys}) >= 2 and len({k["lambdaR"] for k in keys}) >= 2


def gap_keys(cfg, keys):
    """The cut runs (mesh 0) nearest in (lambda0, lambdaR) to each ``figures.marked`` point, at
    the swept p nearest ``figures.example``'s, in the marked order, repeats dropped."""
    cut = [k for k in keys if k["cut"] != "none" and k["mesh"] == "0"]
    c0 = (cut[0]["cut"], cut[0]["angle"])
    cut = [k for k in cut if (k["cut"], k["angle"]) == c0]
    p_ex = float(cfg["figures"]["example"][2])
    p = min({k["p"] for k in cut}, key=lambda v: abs(float(v) - p_ex))
    cut = [k for k in cut if k["p"] == p]
    out = []
    for l0, lR in cfg["figures"]["marked"]:
        k = min(cut, key=lambda k: (float(k["lambda0"]) - l0) ** 2 + (float(k["lambdaR"]) - lR) ** 2)
        if k not in out:
            out.append(k)
    return out


def _selection(cfg, fig):
    """Run keys a figure draws: dict(scene=[...], baseline=[...], states=[...], frames=[...])
    (and gaps=[...]: the runs whose gap profiles a ``gap`` figure reads)."""
    keys = _sweep_keys(cfg, fig["sweep"])
    kind = fig["kind"]
    if kind == "gap":
        sel = gap_keys(cfg, keys)
        base = [_baseline(k) for k in sel]
        return dict(scene=sel, baseline=base, states=[], frames=[], gaps=sel + base)
    if kind == "uncut":
        k = next(k for k in keys if k["cut"] == "none")
        return dict(scene=[k], baseline=[], states=[k], frames=[])
    if kind == "trajectory":
        cut = [k for k in keys if k["cut"] != "none"] or keys
        return dict(scene=[cut[0]], baseline=[], states=[cut[0]], frames=[cut[0]])
    cut = [k for k in keys if k["cut"] != "none"]
    base = [_baseline(k) for k in cut]
    if _is_grid(cut):
        return dict(scene=cut, baseline=base, states=[], frames=[])
    k = cut[0]
    states = [k, _baseline(k)]
    ex = _example_key(cfg, k)
    if all(ex != s for s in states):
        states.append(ex)
    return dict(scene=cut, baseline=base, states=states, frames=[])


def figure_inputs(cfg, fig):
    """Named input file lists of a scene figure rule."""
    sel = _selection(cfg, fig)
    rows = [run_path(k, "row") for k in sel["scene"] + sel["baseline"] + sel["states"]]
    rows = list(dict.fromkeys(rows))
    inp = dict(rows=rows, positions=[run_path(k, "positions") for k in sel["states"]])
    if sel["states"]:
        from umbrella.figures.data import MESH_PARTS, mesh_stem

        stem = mesh_stem(sel["states"][0])
        inp.update({part: f"{stem}.{part}.parquet" for part in MESH_PARTS})
    if sel["frames"]:
        inp["frames"] = [run_path(k, "frames") for k in sel["frames"]]
    if sel.get("gaps"):
        inp["gaps"] = [run_path(k, "gap") for k in sel["gaps"]]
    return inp


def figure_params(cfg, fig):
    sel = _selection(cfg, fig)
    extra = dict(gap_keys=sel["gaps"]) if sel.get("gaps") else {}
    sw = cfg["sweeps"][fig["sweep"]]
    return dict(name=fig["name"], sweep=fig["sweep"], kind=fig["kind"], scene_name=sw["scene"],
                scene=cfg["scenes"][sw["scene"]], scene_keys=sel["scene"],
                baseline_keys=sel["baseline"], state_keys=sel["states"],
                frame_keys=sel["frames"], proper_band=list(cfg["metrics"]["proper_band"]),
                metrics={k: (list(v) if isinstance(v, (list, tuple)) else v)
                         for k, v in cfg["metrics"].items()},
                describe=describe_scene(sw["scene"], cfg["scenes"][sw["scene"]]), **extra)


def _component_text(v):
    if isinstance(v, dict):
        p = v.get("p", 1.0)
        return f"{v['lambda0']:g} at the apex to {v['lambdaR']:g} at R (p={p:g})"
    return f"{float(v):g}"


def describe_scene(name, scene):
    """One line saying what a scene changes relative to the paper's model."""
    parts = []
    for key, sym in (("lambda_thetatheta", "lambda_tt"), ("lambda_zz", "lambda_zz")):
        if not _is_default(scene, key, 1.0):
            parts.append(f"{sym} = {_component_text(scene[key])}")
    st = scene.get("stiffness") or {}
    ks = [f"{k} {float(st[k]):g}" for k in ("outer", "inner", "cross") if float(st.get(k, 1.0)) != 1.0]
    if ks:
        parts.append("stiffness " + ", ".join(ks))
    eff = scene.get("effects", [])
    if "contact" in eff:
        c = scene.get("contact", {})
        parts.append(f"contact (range {c.get('distance', 0.25):g} spring lengths, "
                     f"stiffness {c.get('stiffness', 10.0):g})")
    if "pin" in eff:
        parts.append(f"apex pinned (r < {scene.get('pin', {}).get('apex_fraction', 0.05):g} R)")
    if "trajectory" in eff:
        parts.append("trajectory recorded")
    return f"scene '{name}': " + ("; ".join(parts) if parts else "the paper's model")


# ============================================================================ data

def _rows(paths):
    import pandas as pd

    return pd.concat([pd.read_parquet(p) for p in paths], ignore_index=True) if paths else None


def _match(rows, keys):
    from umbrella.figures.data import select_runs

    return select_runs(rows, keys)


def _load_mesh(inputs):
    """The mesh whose points, springs and triangles files are the figure's inputs."""
    from umbrella.pipeline.jobs import mesh_prefix
    from umbrella.study.meshio import load_mesh

    return load_mesh(mesh_prefix(inputs["points"]))


def _aligned(mesh, x):
    from umbrella.figures.data import align, mesh_xyz

    return align(x, mesh_xyz(mesh))


def frame_states(frames, n):
    """Frames table -> (list of (n,3) states, per-frame DataFrame of step/time/energy)."""
    frames = frames.sort_values(["frame", "id"])
    info = frames.groupby("frame", sort=True)[["step", "time", "energy"]].first().reset_index()
    states = []
    for _, g in frames.groupby("frame", sort=True):
        x = np.full((n, 3), np.nan)
        x[g["id"].to_numpy(int)] = g[["x", "y", "z"]].to_numpy(float)
        states.append(x)
    return states, info


def path_metrics(mesh, states, metrics_cfg):
    """alpha ratio, height ratio and rim radius ratio of every state of a path."""
    from umbrella.study.metrics import compute

    meta = mesh["meta"]
    cut = meta.get("cut", "none")
    cols = ("alpha_ratio", "height_ratio", "radius_rim_ratio")
    out = []
    for x in states:
        try:
            row = compute(mesh["points"], x, cut=cut, alpha0_deg=float(meta.get("alpha0_deg", 0.0)),
                          pitch_deg=float(meta.get("pitch_deg", 45.0)),
                          core=float(meta.get("core", 0.1)), R=meta.get("R"),
                          tip_z=tuple(metrics_cfg.get("tip_z", (0.02, 0.2))),
                          widest_dz=metrics_cfg.get("widest_dz", 0.03),
                          proper_band=tuple(metrics_cfg.get("proper_band", (-0.1, 0.1))))
        except ValueError:  # metrics undefined on this mesh (as in the run's row)
            row = {k: float("nan") for k in cols}
        out.append({k: row[k] for k in cols})
    import pandas as pd

    return pd.DataFrame(out)


# ============================================================================ drawing helpers

SURF_COLORS = {"outer": "#1f4e79", "inner": "#b5651d"}
INITIAL = "0.6"


def _theme():
    from umbrella.figures.draw import theme

    theme()


def _limits(states, view):
    from umbrella.figures.draw import view_limits

    return view_limits(states, view, pad=0.05, margin="span")


def _frame(ax, xlim, ylim, title=None):
    from umbrella.figures.draw import frame

    frame(ax, xlim, ylim, facecolor=None, title=title, spine_width=None)


def _state(ax, mesh, x, view, color, surfaces=("outer",), fill=True, edges=True, lw=0.25):
    from umbrella.figures.draw import draw_state

    return draw_state(ax, mesh, x, view=view, color=color, surfaces=surfaces, fill=fill, lw=lw,
                      cut_edges=edges)


def _outline(ax, mesh, x, view, color=INITIAL, surfaces=("outer",)):
    """Initial state as a faint wireframe underlay."""
    _state(ax, mesh, x, view, color, surfaces=surfaces, fill=False, edges=False, lw=0.2)


def _pinned_mark(ax, mesh, x, view, mask):
    from umbrella.figures.data import project

    uv = project(x[mask], view)
    ax.plot(uv[:, 0], uv[:, 1], "o", ms=3.5, mfc="#d62728", mec="k", mew=0.4, zorder=6,
            linestyle="none", label="pinned points")


def _key_text(k):
    return f"$\\lambda_0={k['lambda0']}$, $\\lambda_R={k['lambdaR']}$, $p={k['p']}$"


def _ratio_bars(ax, rows, labels, cols, colors):
    """Grouped bars: one group per metric column, one bar per row."""
    w = 0.8 / max(len(rows), 1)
    for i, (r, lab, c) in enumerate(zip(rows, labels, colors)):
        vals = [float(r.get(col, np.nan)) if r is not None else np.nan for col in cols]
        pos = np.arange(len(cols)) + (i - (len(rows) - 1) / 2) * w
        bars = ax.bar(pos, np.nan_to_num(vals), width=w, color=c, label=lab, edgecolor="k", lw=0.4)
        for b, v in zip(bars, vals):
            ax.text(b.get_x() + b.get_width() / 2, (v if np.isfinite(v) else 0.0),
                    f"{v:.3f}" if np.isfinite(v) else "n/a", ha="center",
                    va="bottom" if (not np.isfinite(v) or v >= 0) else "top", fontsize=5.5,
                    rotation=90)
    ax.axhline(0, color="k", lw=0.5)
    ax.axhline(1, color="0.5", lw=0.5, ls=":")
    ax.set_xticks(np.arange(len(cols)), [c.replace("_ratio", "").replace("_", " ") for c in cols],
                  fontsize=6)
    ax.legend(fontsize=5.5, frameon=True, framealpha=0.9, loc="upper right")


# ============================================================================ figures

def fig_uncut(mesh, x_final, row, title=""):
    """Uncut umbrella: side (xz) and top views, initial vs final, and the ratios."""
    import matplotlib.pyplot as plt

    from umbrella.figures.draw import wrap

    _theme()
    x0 = mesh_xyz(mesh)
    x1 = _aligned(mesh, x_final)
    fig = plt.figure(figsize=(9.0, 4.2), layout="constrained")
    gs = fig.add_gridspec(1, 3, width_ratios=[1.5, 1.0, 0.9])
    ax = fig.add_subplot(gs[0])
    xl, yl = _limits([x0, x1], "profile")
    for s in ("outer", "inner"):
        _outline(ax, mesh, x0, "profile", surfaces=(s,))
        _state(ax, mesh, x1, "profile", SURF_COLORS[s], surfaces=(s,), edges=False)
    _frame(ax, xl, yl, "side view (xz): initial (grey) and final (exumbrella blue, subumbrella brown)")
    ax = fig.add_subplot(gs[1])
    xl, yl = _limits([x0, x1], "top")
    _outline(ax, mesh, x0, "top")
    _state(ax, mesh, x1, "top", SURF_COLORS["outer"], edges=False)
    _frame(ax, xl, yl, "top view (xy), exumbrella: initial (grey), final")
    ax = fig.add_subplot(gs[2])
    cols = ["height_ratio", "radius_rim_ratio", "radius_widest_ratio"]
    per = [{c: row.get(f"{c}_{s}", np.nan) for c in cols} for s in ("outer", "inner")]
    _ratio_bars(ax, per, ["exumbrella", "subumbrella"], cols, [SURF_COLORS["outer"], SURF_COLORS["inner"]])
    lo = np.nanmin([v for p in per for v in p.values()] + [1.0])
    hi = np.nanmax([v for p in per for v in p.values()] + [1.0])
    ax.set_ylim(min(0.9, lo - 0.03), max(1.1, hi + 0.03) + 0.35 * (max(1.1, hi + 0.03) - min(0.9, lo - 0.03)))
    ax.set_title("final / initial", fontsize=7)
    fig.suptitle(wrap(title, 150), fontsize=8)
    return fig


def fig_compare_states(mesh, states, rows, labels, pinned=None, title=""):
    """Final states (top and side views) of scene, baseline (and reference) + ratio bars."""
    import matplotlib.pyplot as plt

    from umbrella.figures.draw import wrap

    _theme()
    x0 = mesh_xyz(mesh)
    xs = [_aligned(mesh, x) for x in states]
    n = len(xs)
    fig = plt.figure(figsize=(2.6 * n + 2.6, 5.4), layout="constrained")
    gs = fig.add_gridspec(2, n + 1, width_ratios=[1] * n + [1.1])
    colors = ["#1f4e79", "0.25", "#6a3d9a"]
    for view, r in (("top", 0), ("side", 1)):
        xl, yl = _limits([x0] + xs, view)
        for c, (x, lab) in enumerate(zip(xs, labels)):
            ax = fig.add_subplot(gs[r, c])
            _outline(ax, mesh, x0, view)
            _state(ax, mesh, x, view, colors[c % len(colors)])
            if pinned is not None and c == 0 and pinned.any():
                _pinned_mark(ax, mesh, x, view, pinned)
                ax.legend(fontsize=5.5, loc="lower right", frameon=False)
            _frame(ax, xl, yl, f"{lab}\n{'top view (xy)' if view == 'top' else 'side view (yz, into the cut)'}")
    ax = fig.add_subplot(gs[:, n])
    cols = ["alpha_ratio", "height_ratio", "radius_rim_ratio", "radius_widest_ratio"]
    _ratio_bars(ax, rows, labels, cols, colors[:len(rows)])
    vals = [float(r.get(c, np.nan)) for r in rows if r is not None for c in cols]
    lo = np.nanmin(vals + [0.0])
    hi = np.nanmax(vals + [1.0])
    ax.set_ylim(lo - 0.1 * (hi - lo) - 0.05, hi + 0.55 * (hi - lo))
    ax.set_title("final / initial", fontsize=7)
    fig.suptitle(wrap(title + "; grey wireframe: initial state", int(fig.get_figwidth() * 14)),
                 fontsize=8)
    return fig


def _grid_mean(rows, value="alpha_ratio"):
    """Mean over meshes of converged runs whose cut is resolved (umbrella.study.tables.usable) per
    (lambda0, lambdaR): DataFrame for plots.draw_heatmap."""
    import pandas as pd

    from umbrella.study.tables import usable

    if rows is None or not len(rows):
        return pd.DataFrame(columns=["lambda0", "lambdaR", value, "converged"])
    r = rows.copy()
    r[value] = np.where(usable(r), r[value].astype(float), np.nan)
    g = r.groupby(["lambda0", "lambdaR"], as_index=False)[value].mean()
    g["converged"] = np.isfinite(g[value])
    return g


def fig_compare_grid(scene_rows, base_rows, band, scene_label, title=""):
    """alpha-ratio heatmaps: scene | baseline (the paper's model) | scene - baseline."""
    import matplotlib
    import matplotlib.pyplot as plt

    from umbrella.figures.data import grid_table
    from umbrella.figures.draw import ALPHA, QUANTITIES, draw_heatmap, wrap

    _theme()
    fig, axes = plt.subplots(1, 3, figsize=(10.5, 4.2), layout="constrained")
    S, B = _grid_mean(scene_rows), _grid_mean(base_rows)
    draw_heatmap(axes[0], S, "alpha_ratio", "alpha_ratio", band=band)
    axes[0].set_title(wrap(scene_label, 45), fontsize=7)
    draw_heatmap(axes[1], B, "alpha_ratio", "alpha_ratio", band=band)
    axes[1].set_title("baseline: the paper's model (no contact)", fontsize=7)
    q = QUANTITIES["alpha_ratio"]
    sm = matplotlib.cm.ScalarMappable(norm=q.norm(), cmap=q.colormap())
    cb = fig.colorbar(sm, ax=list(axes[:2]), extend="both", fraction=0.03, pad=0.02)
    cb.set_label(q.label)
    l0, lR, Zs = grid_table(S, "alpha_ratio")
    l0b, lRb, Zb = grid_table(B, "alpha_ratio")
    ax = axes[2]
    if np.array_equal(l0, l0b) and np.array_equal(lR, lRb):
        D = Zs - Zb
        m = np.nanmax(np.abs(D)) if np.isfinite(D).any() else 1.0
        m = m if m > 0 else 1.0
        im = ax.pcolormesh(np.arange(len(lR) + 1) - 0.5, np.arange(len(l0) + 1) - 0.5,
                           np.ma.masked_invalid(D), cmap="RdBu_r", vmin=-m, vmax=m)
        for r in range(len(l0)):
            for c in range(len(lR)):
                if np.isfinite(D[r, c]):
                    ax.text(c, r, f"{D[r, c]:+.2f}", ha="center", va="center", fontsize=6,
                            color="k" if abs(D[r, c]) < 0.6 * m else "w")
        ax.set_xticks(np.arange(len(lR)), [f"{v:g}" for v in lR])
        ax.set_yticks(np.arange(len(l0)), [f"{v:g}" for v in l0])
        ax.set_xlabel(r"$\lambda_R$")
        ax.set_ylabel(r"$\lambda_0$")
        ax.set_aspect("equal")
        fig.colorbar(im, ax=ax, fraction=0.046, pad=0.02).set_label(f"$\\Delta\\, {ALPHA}$ (scene - baseline)")
    ax.set_title("difference", fontsize=7)
    if band is not None:
        title += f"; white lines: ${ALPHA}={band[0]:g}$ and ${band[1]:g}$ (proper-closure band)"
    fig.suptitle(wrap(title, 150), fontsize=8)
    return fig


class _LiveState:
    """A state view whose artists are updated in place (fast animation frames)."""

    def __init__(self, ax, mesh, x, view, color, surfaces=("outer",)):
        from matplotlib.collections import LineCollection, PolyCollection

        from umbrella.figures.data import cut_edge_lines, project, springs_of
        from umbrella.figures.draw import EDGE_SIDES

        self.view = view
        self._project = project
        tri = mesh["triangles"]
        self.tri = tri.loc[tri["surface"].isin(surfaces), ["a", "b", "c"]].to_numpy(int)
        self.i, self.j, _ = springs_of(mesh, surfaces)
        self.ei, self.ej, side = cut_edge_lines(mesh, surfaces)
        uv = project(x, view)
        self.fill = PolyCollection(uv[self.tri], facecolor=color, edgecolor="none", alpha=0.18, zorder=1)
        self.lines = LineCollection(np.stack([uv[self.i], uv[self.j]], 1), colors=color, linewidths=0.25,
                                    alpha=0.45, zorder=2)
        cols = [EDGE_SIDES[0] if sd > 0 else EDGE_SIDES[-1] for sd in side]
        self.edges = LineCollection(np.stack([uv[self.ei], uv[self.ej]], 1), colors=cols, linewidths=0.9,
                                    zorder=3)
        for art in (self.fill, self.lines, self.edges):
            ax.add_collection(art)

    def update(self, x):
        uv = self._project(x, self.view)
        self.fill.set_verts(uv[self.tri])
        self.lines.set_segments(np.stack([uv[self.i], uv[self.j]], 1))
        self.edges.set_segments(np.stack([uv[self.ei], uv[self.ej]], 1))


def _trajectory_setup(mesh, states):
    x0 = mesh_xyz(mesh)
    xs = [_aligned(mesh, x) for x in states]
    lims = {v: _limits([x0] + xs, v) for v in ("top", "side")}
    return x0, xs, lims


def write_gif(mesh, states, info, curve, path, title="", fps=6, dpi=100):
    """Animated GIF of a relaxation path (matplotlib's PillowWriter), one draw per frame."""
    import matplotlib.pyplot as plt
    from matplotlib.animation import PillowWriter

    from umbrella.study.meshio import atomic_path
    from umbrella.figures.draw import wrap

    _theme()
    x0, xs, lims = _trajectory_setup(mesh, states)
    fig = plt.figure(figsize=(9.0, 3.4), dpi=dpi)
    gs = fig.add_gridspec(1, 3, width_ratios=[1, 1.1, 1.1], left=0.02, right=0.98, bottom=0.16,
                          top=0.78, wspace=0.25)
    axes = [fig.add_subplot(gs[k]) for k in range(3)]
    fig.suptitle(wrap(title, 150), fontsize=7)
    live = []
    for ax, view in zip(axes[:2], ("top", "side")):
        _outline(ax, mesh, x0, view)
        live.append(_LiveState(ax, mesh, xs[0], view, SURF_COLORS["outer"]))
        _frame(ax, *lims[view], "top view (xy)" if view == "top" else "side view (yz, into the cut)")
    ax = axes[2]
    t = info["time"].to_numpy(float)
    a = curve["alpha_ratio"].to_numpy(float)
    ok = t > 0
    ax.plot(t[ok], a[ok], "-", color="0.7", lw=1)
    (done,) = ax.plot([], [], "-", color="#1f4e79", lw=1.5)
    (dot,) = ax.plot([], [], "o", color="#d62728", ms=4)
    if ok.any():
        ax.set_xscale("log")
    ax.axhline(0, color="k", lw=0.5)
    ax.set_xlabel("time (overdamped flow units)")
    ax.set_ylabel(r"$\alpha_\mathrm{final}/\alpha_\mathrm{initial}$")
    head = ax.set_title("", fontsize=7)
    writer = PillowWriter(fps=fps)
    with atomic_path(path) as tmp:
        _animate(writer, fig, tmp, dpi, xs, live, done, dot, head, t, a, ok, info, fps)
    plt.close(fig)


def _animate(writer, fig, tmp, dpi, xs, live, done, dot, head, t, a, ok, info, fps):
    with writer.saving(fig, tmp, dpi):
        order = list(range(len(xs))) + [len(xs) - 1] * max(1, fps)  # hold the final state ~1 s
        for k in order:
            for lv in live:
                lv.update(xs[k])
            sel = ok & (np.arange(len(t)) <= k)
            done.set_data(t[sel], a[sel])
            dot.set_data(t[k:k + 1] if ok[k] else [], a[k:k + 1] if ok[k] else [])
            head.set_text(f"frame {int(info['frame'].iloc[k])}: step {int(info['step'].iloc[k])}, "
                          f"t = {t[k]:.3g}, alpha ratio {a[k]:.3f}")
            writer.grab_frame()


def fig_trajectory_strip(mesh, states, info, curve, title=""):
    """Four frames (initial, two intermediate, final) and the alpha ratio along the path."""
    import matplotlib.pyplot as plt

    from umbrella.figures.draw import wrap

    _theme()
    x0, xs, lims = _trajectory_setup(mesh, states)
    pick = sorted(set(np.round(np.linspace(0, len(xs) - 1, 4)).astype(int)))
    fig = plt.figure(figsize=(2.3 * len(pick) + 3.0, 4.8), layout="constrained")
    gs = fig.add_gridspec(2, len(pick) + 1, width_ratios=[1] * len(pick) + [1.4])
    for c, k in enumerate(pick):
        for r, view in enumerate(("top", "side")):
            ax = fig.add_subplot(gs[r, c])
            _outline(ax, mesh, x0, view)
            _state(ax, mesh, xs[k], view, SURF_COLORS["outer"])
            _frame(ax, *lims[view], (f"frame {int(info['frame'].iloc[k])}, t = {info['time'].iloc[k]:.3g}\n"
                                     f"alpha ratio {curve['alpha_ratio'].iloc[k]:.3f}") if r == 0 else None)
    ax = fig.add_subplot(gs[:, -1])
    t = info["time"].to_numpy(float)
    ok = t > 0
    for col, lab, c in (("alpha_ratio", "alpha ratio", "#1f4e79"), ("height_ratio", "height ratio", "#b5651d"),
                        ("radius_rim_ratio", "rim radius ratio", "0.4")):
        ax.plot(t[ok], curve[col].to_numpy(float)[ok], "o-", ms=2.5, lw=1, color=c, label=lab)
    if ok.any():
        ax.set_xscale("log")
    ax.axhline(0, color="k", lw=0.5)
    ax.set_xlabel("time (overdamped flow units)")
    ax.set_ylabel("final / initial")
    ax.legend(fontsize=6, frameon=False)
    ax.set_title("along the path (t = 0 not shown on the log axis)", fontsize=7)
    fig.suptitle(wrap(title, 160), fontsize=8)
    return fig


def fig_gap_profiles(profiles, rows, labels, title=""):
    """Where the wound stays open: for each point (a column), the signed opening between the
    cut faces against the position along the cut (initial distance from the apex), on the
    exumbrella (top) and the subumbrella (bottom).  ``profiles``: per point a pair (with the
    scene's contact, the baseline) of gap-profile tables; ``rows`` the matching run rows.
    Grey dashed: the initial opening; blue: with contact, its touching points in red;
    black: the paper's model (no contact; negative where the faces passed each other)."""
    import matplotlib.pyplot as plt

    from umbrella.figures.draw import wrap

    _theme()
    n = len(profiles)
    fig, axes = plt.subplots(2, n, figsize=(3.3 * n + 0.6, 5.4), layout="constrained", squeeze=False,
                             sharex=True)
    styles = (dict(color="#1f4e79", lw=1.2, label="with contact"),
              dict(color="k", lw=0.9, label="paper's model (no contact)"))
    for c, ((scene_p, base_p), (scene_r, base_r), lab) in enumerate(zip(profiles, rows, labels)):
        for r, surf in enumerate(("outer", "inner")):
            ax = axes[r, c]
            for prof, st in ((scene_p, styles[0]), (base_p, styles[1])):
                if prof is None:
                    continue
                for side, ls in (("left", "-"), ("right", ":")):
                    sub = prof[(prof["surface"] == surf) & (prof["side"] == side)].sort_values("s")
                    if st is styles[0]:
                        ax.plot(sub["s"], sub["opening_initial"], "--", color="0.6", lw=0.8,
                                label="initial" if side == "left" else None)
                        touch = sub[sub["in_contact"].fillna(False).astype(bool)]
                        ax.plot(touch["s"], touch["opening"], "o", ms=2.5, color="#d62728",
                                label="touching" if side == "left" else None, zorder=4)
                    ax.plot(sub["s"], sub["opening"], ls=ls, **{**st, "label": st["label"] if side == "left" else None})
            ax.axhline(0, color="k", lw=0.5)
            if r == 0:
                a = [rw["alpha_ratio"] if rw is not None else np.nan for rw in (scene_r, base_r)]
                f = scene_r["contact_fraction"] if scene_r is not None else np.nan
                ax.set_title(f"{lab}\nalpha ratio {a[0]:.3f} with contact ({a[1]:.3f} without);\n"
                             f"{100 * f:.0f} % of the cut touching", fontsize=7)
            ax.set_ylabel(f"{'exumbrella' if surf == 'outer' else 'subumbrella'}: opening", fontsize=7)
            if r == 1:
                ax.set_xlabel("distance from the apex along the cut (initial)", fontsize=7)
    axes[0, 0].legend(fontsize=5.5, frameon=False)
    fig.suptitle(wrap(title + "; solid: left face, dotted: right face (each to the opposite face's "
                      "point at the same distance)", 150), fontsize=8)
    return fig


# ============================================================================ job

def _row_dict(df):
    return None if df is None or not len(df) else df.iloc[0].to_dict()


def render(inputs, params, out_png, out_gif=None, log=print):
    """Draw one scene figure from its input files (dict of paths / lists) and params."""
    import pandas as pd

    from umbrella.study.meshio import read_positions

    kind = params["kind"]
    rows = _rows(list(inputs.get("rows", [])))
    what = params["describe"]
    sweep = params["sweep"]
    if kind == "uncut":
        mesh = _load_mesh(inputs)
        k = params["state_keys"][0]
        x = read_positions(inputs["positions"][0], len(mesh["points"]))
        row = _row_dict(_match(rows, [k]))
        title = (f"sweep '{sweep}', {what}: uncut umbrella, mesh {k['mesh']}, {_key_text(k)}; "
                 f"height ratio {row['height_ratio']:.3f}, rim radius ratio {row['radius_rim_ratio']:.3f}")
        fig = fig_uncut(mesh, x, row, title=title)
    elif kind == "compare" and not params["state_keys"]:
        S = _match(rows, params["scene_keys"])
        B = _match(rows, params["baseline_keys"])
        k = params["scene_keys"][0]
        title = (f"sweep '{sweep}' ({k['cut']} {k['angle']}°, p = {k['p']}, mean over meshes) vs the "
                 f"same points without the scene's changes")
        log(f"{params['name']}: {len(S)} scene rows, {len(B)} baseline rows")
        fig = fig_compare_grid(S, B, params["proper_band"], what, title=title)
    elif kind == "compare":
        mesh = _load_mesh(inputs)
        keys = params["state_keys"]
        xs = [read_positions(p, len(mesh["points"])) for p in inputs["positions"]]
        rs = [_row_dict(_match(rows, [k])) for k in keys]
        labels = [params["scene_name"], "baseline (paper's model)"] + \
            [f"baseline at figures.example\n{_key_text(k)}" for k in keys[2:]]
        pinned = None
        if "pin" in params["scene"].get("effects", []):
            from umbrella.model.effects import pin_mask
            from umbrella.study.run import widest_radius

            pinned = pin_mask(mesh, widest_radius(mesh), **params["scene"].get("pin", {}))
        k = keys[0]
        a = [r["alpha_ratio"] if r is not None else np.nan for r in rs]
        title = (f"sweep '{sweep}', {what}; {k['cut']} {k['angle']}°, mesh {k['mesh']}, {_key_text(k)}: "
                 f"alpha ratio {a[0]:.3f} (baseline {a[1]:.3f})")
        fig = fig_compare_states(mesh, xs, rs, labels, pinned=pinned, title=title)
    elif kind == "trajectory":
        mesh = _load_mesh(inputs)
        frames = pd.read_parquet(inputs["frames"][0])
        states, info = frame_states(frames, len(mesh["points"]))
        curve = path_metrics(mesh, states, params["metrics"])
        k = params["frame_keys"][0]
        row = _row_dict(_match(rows, [k]))
        solver = row.get("solver", "?") if row else "?"
        how = ("Newton iterates = implicit (backward-Euler) steps of the overdamped flow, "
               "t = sum of step sizes h" if solver == "newton" else "overdamped flow, t = steps x dt")
        title = (f"sweep '{sweep}', {what}; {k['cut']} {k['angle']}°, mesh {k['mesh']}, {_key_text(k)}; "
                 f"{len(states)} frames ({how}); grey: initial state")
        log(f"{params['name']}: {len(states)} frames, alpha ratio {curve['alpha_ratio'].iloc[0]:.3f} -> "
            f"{curve['alpha_ratio'].iloc[-1]:.3f}")
        if out_gif:
            write_gif(mesh, states, info, curve, out_gif, title=title)
            log(f"wrote {out_gif}")
        fig = fig_trajectory_strip(mesh, states, info, curve, title=title)
    elif kind == "gap":
        keys = params["gap_keys"]
        gaps = [pd.read_parquet(p) for p in inputs["gaps"]]
        k = len(keys) // 2
        profs = list(zip(gaps[:k], gaps[k:]))
        rs = [(_row_dict(_match(rows, [a])), _row_dict(_match(rows, [b])))
              for a, b in zip(keys[:k], keys[k:])]
        labels = [f"{k_['cut']} {k_['angle']}°, {_key_text(k_)}" for k_ in keys[:k]]
        title = f"sweep '{sweep}', {what}: where the wound stays open (mesh 0)"
        log(f"{params['name']}: gap profiles of {k} points")
        fig = fig_gap_profiles(profs, rs, labels, title=title)
    else:
        raise ValueError(f"unknown scene figure kind {kind!r}; accepted: {', '.join(KINDS)}")
    from umbrella.figures.draw import save_png

    save_png(fig, out_png)
    log(f"wrote {out_png}")


def draw_scene(out, inputs, params, log=print):
    """The registry's draw function of every scene figure (:func:`umbrella.figures.registry.draw`):
    :func:`render` into ``out['png']`` (and ``out['gif']`` for a trajectory)."""
    render(inputs, params, out["png"], out.get("gif"), log=log)
