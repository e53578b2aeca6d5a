"""Figure functions: DataFrames and arrays in, a matplotlib Figure out.

No files, no config, no snakemake object (tests draw them from tiny synthetic
data); which runs a panel shows and how its files are read live in
:mod:`.data`, which function draws which panel in :mod:`.panels`.  The scene
figures (:mod:`umbrella.figures.scenes`) draw with the same helpers.

Conventions, the same in every panel:

* one colour map and range per quantity (:data:`QUANTITIES`); all maps
  (viridis, magma, cividis, plasma) are perceptually uniform and read in
  greyscale; values outside the range are clipped and the colour bar shows
  an arrow;
* a missing value (no converged run, or a std from fewer than two runs) is a
  grey hatched cell / subplot (:data:`MISSING`), never a colour;
* 3D states are 2D projections: ``top`` = xy seen from above, ``side`` = yz
  seen from +x, i.e. looking straight into the cut (whose bisector meets
  the rim on the +x axis for both cut types); final states are first
  brought to the initial frame (rigid part of the best similarity fit, as
  the metrics do), so every view is comparable with the initial one;
* mesh artists are rasterised in the PDF so the files stay small.
"""

from __future__ import annotations

from dataclasses import dataclass

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib import colors as mcolors  # noqa: E402
from matplotlib import patheffects  # noqa: E402
from matplotlib.collections import LineCollection, PolyCollection  # noqa: E402
from matplotlib.patches import Patch, Rectangle  # noqa: E402

from umbrella.study.config import fmt  # noqa: E402
from umbrella.figures.data import (  # noqa: E402
    align, bisector_side, closure_points, cut_edge_lines, grid_table, missing_reason, n_unresolved,
    mesh_xyz, project, spring_strains, springs_of, valid
)

# ============================================================================ quantities


class PiecewiseNorm(mcolors.Normalize):
    """Piecewise-linear norm through (values[k], positions[k]); clipped outside.

    Colour bars of a Normalize subclass with ``inverse`` get a matching
    'function' scale, so their ticks sit where the colours are.
    """

    def __init__(self, values, positions):
        super().__init__(vmin=values[0], vmax=values[-1], clip=False)
        self._v = np.asarray(values, float)
        self._p = np.asarray(positions, float)

    def __call__(self, value, clip=None):
        result, is_scalar = self.process_value(value)
        out = np.ma.masked_array(np.interp(np.ma.getdata(result), self._v, self._p,
                                           left=-1e-9, right=1 + 1e-9), mask=np.ma.getmask(result))
        return out[0] if is_scalar else out

    def inverse(self, value):
        return np.interp(value, self._p, self._v)


@dataclass(frozen=True)
class Quantity:
    """Colour map, range and axis label of one plotted quantity.

    ``breaks``/``positions`` make the map piecewise linear (e.g. more colour
    for the closing than the opening range of an opening ratio).
    """

    label: str
    cmap: str
    vmin: float
    vmax: float
    breaks: tuple = ()
    positions: tuple = ()
    digits: int = 2

    def norm(self):
        if self.breaks:
            return PiecewiseNorm((self.vmin, *self.breaks, self.vmax), (0.0, *self.positions, 1.0))
        return mcolors.Normalize(vmin=self.vmin, vmax=self.vmax)

    def colormap(self):
        return matplotlib.colormaps[self.cmap].with_extremes(bad=MISSING["facecolor"])

    def rgba(self, v):
        return self.colormap()(self.norm()(v))

    def text(self, v):
        return f"{v:.{self.digits}f}"


ALPHA = r"\alpha_\mathrm{final}/\alpha_\mathrm{initial}"
# Relative opening (angle or tip distance), one map for every figure so a
# colour means the same number in Fig. 2c (closing) and Fig. 2f (opening):
# the closing range [-0.8, 1] (over-, proper, under-closure) gets 80 % of
# the map, the opening range [1, 2] of the extensile runs the top 20 %.
_OPENING = dict(cmap="viridis", vmin=-0.8, vmax=2.0, breaks=(1.0,), positions=(0.8,))
QUANTITIES = {
    "alpha_ratio": Quantity(rf"${ALPHA}$", **_OPENING),
    "alpha_ratio_wide_tips": Quantity(rf"${ALPHA}$ (tips $z\in[0.02, 0.5]\,z_\max$)", **_OPENING),
    "d3d_ratio": Quantity(r"$d_\mathrm{3D,final}/d_\mathrm{3D,initial}$", **_OPENING),
    "d2d_ratio": Quantity(r"$d_\mathrm{2D,final}/d_\mathrm{2D,initial}$", **_OPENING),
    "alpha_ratio_std": Quantity(rf"std of ${ALPHA}$ over meshes", "cividis", 0.0, 0.1, digits=3),
    "height_ratio": Quantity(r"$h_\mathrm{final}/h_\mathrm{initial}$", "magma", 0.98, 1.22,
                             breaks=(1.06,), positions=(0.6,), digits=3),
    "strain": Quantity("spring strain: applied $L/\\ell_0-1$ (initial), residual $\\ell/L-1$ (final)",
                       "plasma", -0.2, 0.2),
}
# the value column of each quantity in a summary (mean over meshes) table
SUMMARY_VALUE = {"alpha_ratio_std": "alpha_ratio_std"}

MISSING = dict(facecolor="0.82", hatch="////", edgecolor="0.45")
MISSING_LABEL = "no value (run not converged)"
UNRESOLVED_MARK = "\u2020"   # dagger: a heatmap cell whose mean leaves out runs of an unresolved cut
HIGHLIGHT = "#ff7f0e"      # cut edges in state views: left of the bisector ...
EDGE_SIDES = (HIGHLIGHT, "#e7298a")  # ... and right of it (magenta)
CROSS_COLOR = "#7b2d8e"    # Supp. S2a cross-connections (purple)
EDGE_COLOR = "#f2d40c"     # Supp. S2a cut edges (yellow)
RADIUS = {"rim": dict(cmap="Reds", marker="o", label="rim"),
          "widest": dict(cmap="Blues", marker="s", label="widest part")}
MARKERS = ("o", "s", "^", "D", "v", "P")
L0, LR = r"$\lambda_0$", r"$\lambda_R$"
P_NAMES = {"1": "linear", "2": "quadratic", "3": "cubic", "0.5": "sqrt"}
# The paper's fitted constants (Results, last section), for comparison in Fig. 5d.
PAPER_FIT = {"linear": (18.191, 181.809), "spiral": (15.561, 184.438)}
DPI = 200


def p_title(p):
    s = fmt(p)
    return f"$p={s}$" + (f" ({P_NAMES[s]})" if s in P_NAMES else "")


def theme():
    """seaborn's 'ticks' + 'paper' look (matplotlib's bundled copies: importing
    seaborn itself costs ~1.7 s of scipy.stats per job and is not needed)."""
    plt.style.use(["default", "seaborn-v0_8-ticks", "seaborn-v0_8-paper"])
    plt.rcParams.update({"savefig.dpi": DPI, "figure.dpi": 100, "axes.titlesize": 8,
                         "axes.labelsize": 9, "xtick.labelsize": 7, "ytick.labelsize": 7,
                         "legend.fontsize": 7, "hatch.linewidth": 0.6, "font.size": 8})


def wrap(text, width=90):
    """Wrap a title to lines of about ``width`` characters (never inside $math$)."""
    import textwrap

    out = []
    for line in str(text).split("\n"):
        parts = line.split("$")
        line = "$".join(p.replace(" ", "\x00") if k % 2 else p for k, p in enumerate(parts))
        out += [w.replace("\x00", " ") for w in
                (textwrap.wrap(line, width=width, break_long_words=False) or [""])]
    return "\n".join(out)


def _suptitle(fig, text, fontsize=8):
    """Figure title wrapped to the figure's width."""
    fig.suptitle(wrap(text, int(fig.get_figwidth() * 110 / fontsize)), fontsize=fontsize)


def _write(fig, path, fmt, dpi):
    from umbrella.study.atomic import atomic_path

    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, format=fmt)


def save(fig, png, pdf):
    """Write ``fig`` as PNG and PDF (each atomically) and close it."""
    for path, fmt in ((png, "png"), (pdf, "pdf")):
        _write(fig, path, fmt, DPI)
    plt.close(fig)


def save_png(fig, path, dpi=DPI):
    """Write ``fig`` as a PNG (atomically) and close it: the scene, refinement and benchmark
    figures."""
    _write(fig, path, "png", dpi)
    plt.close(fig)


def _contrast(rgba):
    """Black or white, whichever reads on the background colour ``rgba``."""
    r, g, b = mcolors.to_rgb(rgba)
    return "k" if 0.2126 * r + 0.7152 * g + 0.0722 * b > 0.45 else "w"


def _ink(backgrounds):
    """One mesh colour (black or white) for all of a figure's backgrounds: the one that
    reads on their median luminance (so it does not flip between neighbouring cells)."""
    if not len(backgrounds):
        return "k"
    lum = [0.2126 * r + 0.7152 * g + 0.0722 * b for r, g, b in
           (mcolors.to_rgb(c) for c in backgrounds)]
    return "k" if np.median(lum) > 0.45 else "w"


def _colorbar(fig, ax_or_cax, name, cax=True, **kw):
    q = QUANTITIES[name]
    sm = matplotlib.cm.ScalarMappable(norm=q.norm(), cmap=q.colormap())
    if cax:
        cb = fig.colorbar(sm, cax=ax_or_cax, extend="both", **kw)
    else:
        cb = fig.colorbar(sm, ax=ax_or_cax, extend="both", **kw)
    cb.set_label(q.label)
    return cb


def _missing_patch(label=MISSING_LABEL):
    return Patch(facecolor=MISSING["facecolor"], hatch=MISSING["hatch"],
                 edgecolor=MISSING["edgecolor"], label=label)


def draw_state(ax, mesh, xyz, view="top", color="k", surfaces=("outer",), fill=True,
               lw=0.25, line_alpha=0.45, cut_edges=True, edge_colors=EDGE_SIDES, edge_lw=0.8,
               values=None, quantity=None):
    """Wireframe (+ translucent fill) of ``surfaces`` of one state, in a 2D view.

    The cut lines of those surfaces are drawn in ``edge_colors`` (left, right
    of the bisector).  ``values`` (one per spring of those surfaces) colours
    the springs with the quantity's map instead of ``color``.
    """
    uv = project(xyz, view)
    if fill and "triangles" in mesh and len(mesh["triangles"]):
        tri = mesh["triangles"]
        t = tri.loc[tri["surface"].isin(surfaces), ["a", "b", "c"]].to_numpy(int)
        if len(t):
            ax.add_collection(PolyCollection(uv[t], facecolor=color, edgecolor="none", alpha=0.18,
                                             rasterized=True, zorder=1))
    i, j, _ = springs_of(mesh, surfaces)
    segs = np.stack([uv[i], uv[j]], axis=1)
    if values is not None:
        q = QUANTITIES[quantity]
        lc = LineCollection(segs, array=np.asarray(values, float), cmap=q.colormap(), norm=q.norm(),
                            linewidths=lw, rasterized=True, zorder=2)
    else:
        lc = LineCollection(segs, colors=color, linewidths=lw, alpha=line_alpha, rasterized=True,
                            zorder=2)
    ax.add_collection(lc)
    if cut_edges:
        ei, ej, side = cut_edge_lines(mesh, surfaces)
        cols = np.where(side[:, None] > 0, mcolors.to_rgba_array(edge_colors[0]),
                        mcolors.to_rgba_array(edge_colors[-1]))
        ax.add_collection(LineCollection(np.stack([uv[ei], uv[ej]], axis=1), colors=cols,
                                         linewidths=edge_lw, rasterized=True, zorder=3))
    return lc


def view_limits(states, view, pad=0.04, margin="scaled"):
    """Common (xlim, ylim) of all states in a view.

    ``top`` is square and centred on the axis.  Other views: y tight with
    ``pad`` x the larger extent on each side; x the states' width x (1 + pad)
    (``profile``: the larger extent) with ``margin="scaled"`` (the panels), or
    the width + ``pad`` x the larger extent on each side with ``margin="span"``
    (the scene figures).
    """
    uv = np.concatenate([project(x, view) for x in states])
    uv = uv[np.all(np.isfinite(uv), axis=1)]
    lo, hi = uv.min(0), uv.max(0)
    if view == "top":  # centred on the axis
        h = np.abs(uv).max() * (1 + pad)
        return (-h, h), (-h, h)
    span = (hi - lo).max()
    c = (hi + lo) / 2
    ylim = (lo[1] - pad * span, hi[1] + pad * span)
    half = (hi - lo)[0] / 2
    if margin == "span":
        return (c[0] - half - pad * span, c[0] + half + pad * span), ylim
    if view != "side":  # side: same horizontal scale, tight vertical
        half = span / 2
    return (c[0] - half * (1 + pad), c[0] + half * (1 + pad)), ylim


def frame(ax, xlim, ylim, facecolor="white", title=None, spine_width=0.5):
    """Equal-aspect view window without ticks (``None``: keep the style's facecolor / spines)."""
    ax.set_xlim(*xlim)
    ax.set_ylim(*ylim)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    if facecolor is not None:
        ax.set_facecolor(facecolor)
    if spine_width is not None:
        for s in ax.spines.values():
            s.set_linewidth(spine_width)
    if title:
        ax.set_title(title, fontsize=7)


def _mark_missing(ax, text="n.c."):
    ax.add_patch(Rectangle((0, 0), 1, 1, transform=ax.transAxes, zorder=0, **MISSING))
    if text:
        ax.text(0.03, 0.97, text, transform=ax.transAxes, ha="left", va="top", fontsize=6,
                color="k", zorder=5)


def _view_label(view):
    return {"top": "top view (xy)", "side": "side view (yz, seen from +x)",
            "profile": "side view (xz)"}[view]


# ============================================================================ figures: states


def _grid_figure(nr, nc, cell_w, cell_h, top=0.8, bottom=0.55, left=0.75, right=1.15,
                 wspace=0.05, hspace=0.05, cbar=True):
    """Figure + GridSpec of nr x nc cells of cell_w x cell_h inches (+ colour-bar column);
    margins in inches."""
    W = left + nc * cell_w * (1 + wspace) + right
    H = top + nr * cell_h * (1 + hspace) + bottom
    fig = plt.figure(figsize=(W, H))
    ncol = nc + 1 if cbar else nc
    ratios = [1] * nc + ([0.12] if cbar else [])
    gs = fig.add_gridspec(nr, ncol, width_ratios=ratios, wspace=wspace, hspace=hspace,
                          left=left / W, right=1 - 0.95 / W if cbar else 1 - right / W,
                          bottom=bottom / H, top=1 - top / H)
    return fig, gs


def _edge_legend(fig, colors=EDGE_SIDES, loc="lower center", extra=(), **kw):
    h = [Patch(color=colors[0], label="cut edge (left)"),
         Patch(color=colors[-1], label="cut edge (right of bisector)"), *extra]
    if fig.get_layout_engine() is not None and not loc.startswith("outside"):
        loc = "outside " + loc
    fig.legend(handles=h, loc=loc, ncol=len(h), frameon=False, fontsize=6, columnspacing=1.0,
               handlelength=1.5, borderaxespad=0.2, **kw)


def fig_meshes(meshes, labels):
    """Fig. 2a: initial meshes (rows), side and top views (columns)."""
    theme()
    n = len(meshes)
    fig, axes = plt.subplots(n, 2, layout="constrained", figsize=(6.6, 2.75 * n + 0.4), squeeze=False,
                             gridspec_kw=dict(width_ratios=[1.45, 1]))
    xs = [mesh_xyz(m) for m in meshes]
    lims = {v: view_limits(xs, v) for v in ("side", "top")}
    for r, (m, x, lab) in enumerate(zip(meshes, xs, labels)):
        for c, view in enumerate(("side", "top")):
            ax = axes[r, c]
            draw_state(ax, m, x, view, color="0.15", surfaces=("outer",), lw=0.25)
            draw_state(ax, m, x, view, color="tab:green", surfaces=("inner",), fill=False, lw=0.2,
                       line_alpha=0.35, cut_edges=False)
            frame(ax, *lims[view])
            ax.set_title(f"{lab}: {_view_label(view)}")
    _edge_legend(fig, extra=(Patch(color="0.15", label="exumbrella (outer)"),
                             Patch(color="tab:green", label="subumbrella (inner)")))
    return fig


def fig_example(mesh, x_final, rest, title=""):
    """Fig. 2b: initial (top row) and final (bottom row), top and side views; springs
    of the exumbrella coloured by applied (initial) and residual (final) strain, one
    colour bar."""
    theme()
    applied, residual = spring_strains(mesh, x_final, rest)
    sel = mesh["springs"]["kind"].isin(["outer"]).to_numpy()
    x0 = mesh_xyz(mesh)
    x1 = align(x_final, x0)
    lims = {v: view_limits([x0, x1], v) for v in ("top", "side")}
    fig = plt.figure(figsize=(7.4, 6.0))
    gs = fig.add_gridspec(2, 3, width_ratios=[1, 1.35, 0.05], wspace=0.12, hspace=0.3,
                          left=0.02, right=0.86, top=0.86, bottom=0.03)
    for r, (x, vals, name) in enumerate(((x0, applied, "initial: applied strain $L/\\ell_0-1$"),
                                         (x1, residual, "final: residual strain $\\ell/L-1$"))):
        for c, view in enumerate(("top", "side")):
            ax = fig.add_subplot(gs[r, c])
            draw_state(ax, mesh, x, view, surfaces=("outer",), fill=False, lw=0.5,
                       values=vals[sel], quantity="strain", cut_edges=False)
            frame(ax, *lims[view])
            ax.set_title(f"{name}\n{_view_label(view)}", fontsize=8)
        lo, hi = np.nanpercentile(vals[sel], [1, 99])
        ax.text(0.5, -0.04, f"1–99 % range: [{lo:+.3f}, {hi:+.3f}]", transform=ax.transAxes,
                ha="center", va="top", fontsize=6, color="0.3")
    _colorbar(fig, fig.add_subplot(gs[:, 2]), "strain")
    _suptitle(fig, title, 9)
    return fig


def fig_state_grid(rows, states, quantity, view, title=""):
    """Figs. 2c/d, 4a/c, 5a/b: grid x = lambdaR, y = lambda0 (up) of final states.

    ``rows``: run rows (lambda0, lambdaR, converged, the quantity column);
    ``states``: {(lambda0, lambdaR): (mesh, x_final)}.  Each subplot's
    background is the run's value of ``quantity`` (printed bottom right);
    hatched grey if missing or not converged.
    """
    theme()
    q = QUANTITIES[quantity]
    l0, lR, Z = grid_table(rows, quantity)
    nr, nc = len(l0), len(lR)
    aligned = {k: align(x, mesh_xyz(m)) for k, (m, x) in states.items()}
    xlim, ylim = view_limits(list(aligned.values()) or [np.zeros((1, 3))], view)
    aspect = (ylim[1] - ylim[0]) / (xlim[1] - xlim[0])
    w = 1.3
    fig, gs = _grid_figure(nr, nc, w, w * aspect, top=0.85, bottom=0.75)
    ink = _ink([q.rgba(v) for v in Z[np.isfinite(Z)]])
    why = {(round(float(r["lambda0"]), 9), round(float(r["lambdaR"]), 9)): missing_reason(r)
           for r in rows.to_dict("records")} if "converged" in rows else {}
    for r in range(nr):
        for c in range(nc):
            ax = fig.add_subplot(gs[nr - 1 - r, c])  # lambda0 increases upwards
            v = Z[r, c]
            bg = q.rgba(v) if np.isfinite(v) else MISSING["facecolor"]
            frame(ax, xlim, ylim, facecolor=bg)
            key = (round(float(l0[r]), 9), round(float(lR[c]), 9))
            if not np.isfinite(v):
                _mark_missing(ax, why.get(key, "no value"))
            if key in aligned:
                draw_state(ax, states[key][0], aligned[key], view, color=ink, lw=0.2,
                           line_alpha=0.5, edge_lw=0.6)
            if np.isfinite(v):
                ax.text(0.97, 0.03, q.text(v), transform=ax.transAxes, ha="right", va="bottom",
                        fontsize=6, color=ink, zorder=6)
            if r == 0:
                ax.set_xlabel(fmt(lR[c]), fontsize=7)
            if c == 0:
                ax.set_ylabel(fmt(l0[r]), fontsize=7)
    fig.supxlabel(LR, y=0.32 / fig.get_figheight(), fontsize=9)
    fig.supylabel(L0, x=0.3 / fig.get_figwidth(), fontsize=9)
    _colorbar(fig, fig.add_subplot(gs[:, nc]), quantity)
    _edge_legend(fig, extra=(_missing_patch("no value"),), loc="lower center")
    _suptitle(fig, title + f"; foreground: final state, {_view_label(view)}; "
              f"background: {q.label}", 8)
    return fig


def _zoom_limits(uvs, pad=0.12):
    """Square window around all points ``uvs`` (list of (n, 2))."""
    uv = np.concatenate(uvs)
    lo, hi = uv.min(0), uv.max(0)
    c, h = (lo + hi) / 2, (hi - lo).max() / 2 * (1 + pad) + 1e-9
    return (c[0] - h, c[0] + h), (c[1] - h, c[1] + h)


def fig_marked_states(states, rows, markers=MARKERS, view="top", title=""):
    """Fig. 3c: final states of the marked runs (top row) and a zoom on their cut
    (bottom row); cut-edge points and lines highlighted by side of the bisector.

    ``states``: list of (mesh, x_final); ``rows``: their run rows (same order).
    """
    theme()
    n = len(states)
    fig, axes = plt.subplots(2, n, layout="constrained", figsize=(2.5 * n, 5.6), squeeze=False)
    xs = [align(x, mesh_xyz(m)) for m, x in states]
    lims = view_limits(xs, view)
    outer_ce = [(m["points"]["cut_edge"].to_numpy(bool) & (m["points"]["surface"] == "outer").to_numpy())
                for m, _ in states]
    zoom = _zoom_limits([project(x, view)[ce] for x, ce in zip(xs, outer_ce)])
    for k, ((m, _), x, ce) in enumerate(zip(states, xs, outer_ce)):
        side = bisector_side(m)
        uv = project(x, view)
        for r, lim in enumerate((lims, zoom)):
            ax = axes[r, k]
            draw_state(ax, m, x, view, color="0.35", lw=0.25 if r else 0.2, edge_lw=1.4 if r else 1.0)
            for sgn, col in ((1, EDGE_SIDES[0]), (-1, EDGE_SIDES[-1])):
                s = ce & (side == sgn)
                ax.scatter(uv[s, 0], uv[s, 1], s=10 if r else 4, color=col, edgecolor="k",
                           linewidths=0.25, zorder=4, rasterized=True)
            frame(ax, *lim)
        axes[0, k].add_patch(Rectangle((zoom[0][0], zoom[1][0]), zoom[0][1] - zoom[0][0],
                                           zoom[1][1] - zoom[1][0], fill=False, lw=0.8, ls="--",
                                           color="k", zorder=6))
        row = rows.iloc[k] if k < len(rows) else None
        if row is not None:
            v = row["alpha_ratio"] if bool(row.get("converged", True)) else np.nan
            cls = row.get("closure_class", "")
            unres = missing_reason(row) == "cut unresolved"
            txt = (f"$\\lambda_0={fmt(row['lambda0'])}$, $\\lambda_R={fmt(row['lambdaR'])}$\n"
                   + ("cut unresolved" if unres else f"${ALPHA}={v:.2f}$ ({cls})" if np.isfinite(v)
                      else "not converged"))
            axes[0, k].set_title(txt, fontsize=8)
        axes[0, k].plot([0.09], [0.91], marker=markers[k % len(markers)], transform=axes[0, k].transAxes,
                        ms=10, color="w", markeredgecolor="k", zorder=7)
    axes[1, 0].set_ylabel("zoom on the cut (dashed box)", fontsize=7)
    _edge_legend(fig)
    _suptitle(fig, title + f"; final states, {_view_label(view)} (exumbrella)", 8)
    return fig


def fig_initial(mesh, title=""):
    """Fig. 4b: an initial mesh in top view."""
    theme()
    fig, ax = plt.subplots(layout="constrained", figsize=(4.0, 4.5))
    x = mesh_xyz(mesh)
    draw_state(ax, mesh, x, "top", color="0.15", lw=0.3, edge_lw=1.2)
    frame(ax, *view_limits([x], "top"))
    ax.set_title(wrap(title + "; initial state, top view (xy), exumbrella", 60), fontsize=8)
    _edge_legend(fig)
    return fig


def fig_angle_series(rows, states, title=""):
    """Fig. 5c: initial and final top views across cut angles, one row pair per cut type.

    ``rows``: run rows; ``states``: {(cut, angle): (mesh, x_final)}.  Final
    views have the alpha-ratio background.
    """
    theme()
    q = QUANTITIES["alpha_ratio"]
    cuts = [c for c in ("linear", "spiral") if c in set(rows["cut"])] or sorted({k[0] for k in states})
    angles = sorted({float(a) for a in rows["angle"]} | {k[1] for k in states})
    nr, nc = 2 * len(cuts), len(angles)
    xs = {k: (m, align(x, mesh_xyz(m))) for k, (m, x) in states.items()}
    allx = [mesh_xyz(m) for m, _ in xs.values()] + [x for _, x in xs.values()]
    lims = view_limits(allx or [np.zeros((1, 3))], "top")
    fig, gs = _grid_figure(nr, nc, 1.2, 1.2, top=0.75, bottom=0.55, left=0.7, hspace=0.18)
    ink = _ink([q.rgba(v) for v in valid(rows, "alpha_ratio") if np.isfinite(v)])
    for ci, cut in enumerate(cuts):
        for a_i, a in enumerate(angles):
            key = (cut, round(a, 9))
            sub = rows[(rows["cut"] == cut) & np.isclose(rows["angle"].astype(float), a)]
            v = valid(sub, "alpha_ratio")[0] if len(sub) else np.nan
            reason = missing_reason(sub.iloc[0].to_dict()) if len(sub) else "no value"
            for stage in (0, 1):
                ax = fig.add_subplot(gs[2 * ci + stage, a_i])
                bg = "white" if stage == 0 else (q.rgba(v) if np.isfinite(v) else MISSING["facecolor"])
                frame(ax, *lims, facecolor=bg)
                if stage == 1:
                    if not np.isfinite(v):
                        _mark_missing(ax, reason)
                    else:
                        ax.text(0.97, 0.03, q.text(v), transform=ax.transAxes, ha="right",
                                va="bottom", fontsize=6, color=ink, zorder=6)
                if key in xs:
                    m, x1 = xs[key]
                    x = mesh_xyz(m) if stage == 0 else x1
                    draw_state(ax, m, x, "top", color="0.15" if stage == 0 else ink,
                               lw=0.2, line_alpha=0.5, edge_lw=0.6)
                if a_i == 0:
                    ax.set_ylabel(f"{cut}\n{'initial' if stage == 0 else 'final'}", fontsize=7)
                if stage == 1:
                    ax.set_xlabel(f"$\\alpha_0={fmt(a)}°$", fontsize=7)
    _colorbar(fig, fig.add_subplot(gs[:, nc]), "alpha_ratio")
    _edge_legend(fig)
    _suptitle(fig, title + "; top views (xy); background of the final states: " + q.label, 8)
    return fig


def fig_cross_section(mesh, x_final, title="", front_only=True):
    """Supp. S2a: cross-connections (purple) and cut edges (yellow), side view into the
    cut, initial and final.  ``front_only`` keeps springs with both ends initially at
    x > 0 (the cut's half; the far half would overlay it)."""
    theme()
    x0 = mesh_xyz(mesh)
    x1 = align(x_final, x0)
    sp = mesh["springs"]
    i, j = sp["i"].to_numpy(int), sp["j"].to_numpy(int)
    front = (x0[i, 0] > 0) & (x0[j, 0] > 0) if front_only else np.ones(len(i), bool)
    cross = (sp["kind"] == "cross").to_numpy() & front
    ei, ej, _ = cut_edge_lines(mesh)
    ce = mesh["points"]["cut_edge"].to_numpy(bool)
    keep = x0[:, 0] > 0 if front_only else np.ones(len(x0), bool)
    lims = view_limits([x0[keep], x1[keep]], "side")
    fig, axes = plt.subplots(1, 2, layout="constrained", figsize=(7.4, 2.9))
    for ax, x, name in ((axes[0], x0, "initial"), (axes[1], x1, "final")):
        uv = project(x, "side")
        ax.add_collection(LineCollection(np.stack([uv[i[cross]], uv[j[cross]]], 1), colors=CROSS_COLOR,
                                         linewidths=0.4, alpha=0.8, rasterized=True))
        ax.add_collection(LineCollection(np.stack([uv[ei], uv[ej]], 1), colors=EDGE_COLOR,
                                         linewidths=1.2, rasterized=True, zorder=3))
        ax.scatter(uv[ce, 0], uv[ce, 1], s=3, color=EDGE_COLOR, zorder=4, rasterized=True)
        frame(ax, *lims, facecolor="0.12")
        ax.set_title(f"{name}: {_view_label('side')}", fontsize=8)
    fig.legend(handles=[Patch(color=CROSS_COLOR, label="cross-connections (half x > 0)"),
                        Patch(color=EDGE_COLOR, label="cut edges (both surfaces)")],
               loc="outside lower center", ncol=2, frameon=False)
    _suptitle(fig, title, 8)
    return fig


# ============================================================================ figures: tables


def draw_heatmap(ax, df, value, quantity, band=None, marked=None, markers=MARKERS,
                 annotate=True, missing_text=None):
    """Heatmap x = lambdaR, y = lambda0 of ``df[value]`` in the quantity's map.

    Missing cells are grey and hatched.  ``band`` draws white lines at its
    two levels (the phase boundaries: contour through the cell centres).
    ``marked`` puts white symbols at (lambda0, lambdaR).  Cells with fewer
    converged than requested runs get a '*'.  Returns the value grid.
    """
    q = QUANTITIES[quantity]
    l0, lR, Z = grid_table(df, value)
    nr, nc = Z.shape
    ax.add_patch(Rectangle((-0.5, -0.5), nc, nr, zorder=0, **MISSING))
    ax.pcolormesh(np.arange(nc + 1) - 0.5, np.arange(nr + 1) - 0.5, np.ma.masked_invalid(Z),
                  cmap=q.colormap(), norm=q.norm(), zorder=1, edgecolors="none")
    N = NC = U = None
    if "n" in df and "n_converged" in df:
        _, _, N = grid_table(df.assign(converged=True), "n")
        _, _, NC = grid_table(df.assign(converged=True), "n_converged")
    if "n_unresolved" in df:
        _, _, U = grid_table(df.assign(converged=True), "n_unresolved")
    cells = set()
    if marked:
        for k, (a, b) in enumerate(marked):
            ri = np.flatnonzero(np.isclose(l0, a))
            ci = np.flatnonzero(np.isclose(lR, b))
            if len(ri) and len(ci):
                cells.add((ri[0], ci[0]))
                ax.plot(ci[0], ri[0] + 0.12, marker=markers[k % len(markers)], ms=10, color="white",
                        markeredgecolor="k", markeredgewidth=0.8, zorder=5, linestyle="none")
    if annotate:
        for r in range(nr):
            for c in range(nc):
                v = Z[r, c]
                star = "*" if N is not None and NC[r, c] < N[r, c] else ""
                unres = U is not None and U[r, c] > 0       # runs left out: cut not resolved
                star += UNRESOLVED_MARK if unres else ""
                txt = f"{q.text(v)}{star}" if np.isfinite(v) else \
                    ("unres." if unres else (missing_text or ""))
                col = _contrast(q.rgba(v)) if np.isfinite(v) else "k"
                y = r - 0.3 if (r, c) in cells else r
                ax.text(c, y, txt, ha="center", va="center", fontsize=6, color=col, zorder=6)
    if band is not None and nr >= 2 and nc >= 2 and np.isfinite(Z).sum() >= 3:
        cs = ax.contour(np.arange(nc), np.arange(nr), np.ma.masked_invalid(Z), levels=sorted(band),
                        colors="white", linewidths=1.6, linestyles="solid", zorder=4)
        cs.set(path_effects=[patheffects.withStroke(linewidth=2.6, foreground="0.2")])
    ax.set_xticks(np.arange(nc), [fmt(v) for v in lR])
    ax.set_yticks(np.arange(nr), [fmt(v) for v in l0])
    ax.set_xlim(-0.5, nc - 0.5)
    ax.set_ylim(-0.5, nr - 0.5)
    ax.set_xlabel(LR)
    ax.set_ylabel(L0)
    ax.set_aspect("equal")
    return Z


def _summary_value(quantity):
    return SUMMARY_VALUE.get(quantity, f"{quantity}_mean")


def _notes(fig, summary, grids, missing_label):
    """Legend entries for hatched cells and '*' cells, only when there are any."""
    h = []
    unres = "n_unresolved" in summary and (summary["n_unresolved"] > 0).any()
    if any(np.isnan(Z).any() for Z in grids):
        h.append(_missing_patch(missing_label + (" or cut unresolved" if unres else "")))
    if "n_converged" in summary and (summary["n_converged"] < summary["n"]).any():
        h.append(Patch(color="none", label="*: fewer converged runs than meshes"))
    if unres:
        h.append(Patch(color="none", label=f"{UNRESOLVED_MARK}, unres.: runs left out, the mesh does not "
                                           "resolve the cut"))
    if h:
        fig.legend(handles=h, loc="outside lower left", frameon=False, fontsize=6, ncol=len(h))


def fig_heatmap(summary, quantity="alpha_ratio", band=None, marked=None, title="", std=False):
    """Figs. 3a (mean, phase lines, marked points) and 3b (``std=True``)."""
    theme()
    value = "alpha_ratio_std" if std else _summary_value(quantity)
    fig, ax = plt.subplots(layout="constrained", figsize=(5.0, 4.7))
    Z = draw_heatmap(ax, summary.assign(converged=True), value, quantity, band=band, marked=marked,
                     missing_text="n<2" if std else "n.c.")
    _colorbar(fig, ax, quantity, cax=False, fraction=0.05, pad=0.04)
    if band is not None:
        title += (f"; white lines at ${ALPHA}={band[0]:g}$ and ${band[1]:g}$: "
                  "over- (below) | proper | under-closure (above)")
    ax.set_title(wrap(title, 78), fontsize=7)
    _notes(fig, summary, [Z], "no value (n<2)" if std else "no converged run")
    return fig


def fig_heatmaps(summary, quantity, ps, band=None, title=""):
    """Figs. 3d, 4d, S1a-c: one heatmap per p, side by side, one colour bar."""
    theme()
    value = _summary_value(quantity)
    n = len(ps)
    fig, axes = plt.subplots(1, n, layout="constrained", figsize=(2.3 * n + 1.2, 3.6), squeeze=False)
    grids = []
    for ax, p in zip(axes[0], ps):
        sub = summary[np.isclose(summary["p"].astype(float), float(p))]
        grids.append(draw_heatmap(ax, sub.assign(converged=True), value, quantity, band=band,
                                  missing_text="n.c."))
        ax.set_title(p_title(p))
    for ax in axes[0][1:]:
        ax.set_ylabel("")
    _colorbar(fig, list(axes[0]), quantity, cax=False, fraction=0.025, pad=0.02)
    if band is not None:
        title += f"; white lines at ${ALPHA}={band[0]:g}$ and ${band[1]:g}$"
    _suptitle(fig, title, 8)
    _notes(fig, summary, grids, "no converged run")
    return fig


def _shades(cmap, n):
    """n colours dark to light (increasing lambdaR = lighter)."""
    return [matplotlib.colormaps[cmap](v) for v in np.linspace(0.9, 0.4, n)]


def draw_radius(ax, df, fits="ends", err=False):
    """Relative radii vs lambda0, rim (red circles) and widest part (blue squares),
    darker to lighter with increasing lambdaR.  ``fits``: 'ends' = linear fits for the
    smallest and largest lambdaR; 'split' = two fits per lambdaR (first three and last
    three points).  Missing values (not converged) are grey crosses on the x axis."""
    lRs = np.sort(df["lambdaR"].astype(float).unique())
    summary = "radius_rim_ratio_mean" in df
    suffix = "_mean" if summary else ""
    missing_x = []
    for where, st in RADIUS.items():
        col = f"radius_{where}_ratio{suffix}"
        cols = _shades(st["cmap"], len(lRs))
        for k, lr in enumerate(lRs):
            sub = df[np.isclose(df["lambdaR"].astype(float), lr)].sort_values("lambda0")
            x = sub["lambda0"].astype(float).to_numpy()
            y = sub[col].astype(float).to_numpy() if summary else valid(sub, col)
            yerr = sub[f"radius_{where}_ratio_std"].to_numpy(float) if (summary and err) else None
            ok = np.isfinite(y)
            missing_x += list(x[~ok])
            ax.errorbar(x[ok], y[ok], yerr=None if yerr is None else np.nan_to_num(yerr[ok]),
                        fmt=st["marker"], ms=4.5, color=cols[k], mec="k", mew=0.3, elinewidth=0.6,
                        capsize=1.5, label=f"{st['label']}, $\\lambda_R={fmt(lr)}$", zorder=3)
            xs, ys = x[ok], y[ok]
            segs = []
            if fits == "ends" and k in (0, len(lRs) - 1):
                segs = [(xs, ys, "-")]
            elif fits == "split":
                segs = [(xs[:3], ys[:3], "-"), (xs[-3:], ys[-3:], "--")]
            for fx, fy, ls in segs:
                if len(fx) >= 2:
                    c1 = np.polyfit(fx, fy, 1)
                    xx = np.linspace(fx.min(), fx.max(), 10)
                    ax.plot(xx, np.polyval(c1, xx), ls, color=cols[k], lw=1.0, zorder=2)
    if missing_x:
        ax.plot(missing_x, np.zeros(len(missing_x)), "x", color="0.45", ms=6, mew=1.2,
                transform=ax.get_xaxis_transform(), clip_on=False,
                label=("not converged or cut unresolved" if n_unresolved(df) else "not converged")
                + " (x only)")
    ax.set_xlabel(L0)
    ax.set_ylabel(r"$r_\mathrm{final}/r_\mathrm{initial}$")


def fig_radius(df, fits="ends", title=""):
    """Figs. 2e, 2h: relative radius change vs lambda0 (one mesh)."""
    theme()
    fig, ax = plt.subplots(layout="constrained", figsize=(5.8, 3.9))
    draw_radius(ax, df, fits=fits)
    ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), frameon=False, fontsize=6)
    note = {"ends": "lines: linear fits for the smallest and largest $\\lambda_R$",
            "split": "lines: linear fits through the first three (solid) and last three (dashed) "
                     "points of each $\\lambda_R$"}
    ax.set_title(wrap(title + "; " + note[fits], 80), fontsize=7)
    return fig


def fig_radius_panels(summary, ps, title=""):
    """Fig. 3e: relative radii (mean ± std over meshes) vs lambda0 for each p."""
    theme()
    n = len(ps)
    fig, axes = plt.subplots(1, n, layout="constrained", figsize=(2.3 * n + 1.7, 3.5), squeeze=False,
                             sharey=True)
    for ax, p in zip(axes[0], ps):
        draw_radius(ax, summary[np.isclose(summary["p"].astype(float), float(p))], fits="ends",
                    err=True)
        ax.set_title(p_title(p))
    for ax in axes[0][1:]:
        ax.set_ylabel("")
    h, lab = axes[0][0].get_legend_handles_labels()
    fig.legend(h, lab, loc="outside right center", frameon=False, fontsize=6)
    _suptitle(fig, title + "; error bars: std over meshes; lines: linear fits for the smallest "
              "and largest $\\lambda_R$", 8)
    return fig


def fig_closure_law(rows, fit, title=""):
    """Fig. 5d: closure vs remaining angle beta with the fitted law, one panel per cut."""
    from umbrella.study.fit import closure_law

    theme()
    cuts = [c for c in ("linear", "spiral") if c in set(rows["cut"])] or sorted(set(rows["cut"]))
    fig, axes = plt.subplots(1, len(cuts), layout="constrained", figsize=(3.8 * len(cuts), 3.9),
                             squeeze=False, sharey=True)
    ymax = 0.0
    for ax, cut in zip(axes[0], cuts):
        sub = rows[rows["cut"] == cut]
        beta, y, ok = closure_points(sub)
        ymax = max(ymax, float(np.max(y)) if len(y) else 0.0)
        ax.plot(beta, y, "o", color="k", ms=5, label="simulations", zorder=4)
        nunres = n_unresolved(sub)
        nbad = int((~ok).sum()) - nunres
        why = ([f"{nbad} run(s) not converged"] if nbad else []) + \
            ([f"{nunres} run(s) with the cut unresolved"] if nunres else [])
        if why:
            ax.text(0.97, 0.03, ", ".join(why) + ": not shown", transform=ax.transAxes,
                    ha="right", fontsize=6, color="0.3")
        bb = np.linspace(0.0, max(beta.max() if len(beta) else 6.0, 1.0) * 1.02, 300)
        f = fit[fit["cut"] == cut] if fit is not None and len(fit) else None
        if f is not None and len(f):
            f = f.iloc[0]
            ax.plot(bb, closure_law(bb, f["ratio"], 1.0), "-", color="tab:blue", lw=1.6,
                    label=f"fit: $c_1/c_2={f['ratio']:.4f}\\pm{f['ratio_se']:.4f}$")
            ax.plot(bb, closure_law(bb, f["c1"], f["c2"]), ":", color="tab:orange", lw=2.0,
                    label=f"paper procedure: $c_1={f['c1']:.2f}$, $c_2={f['c2']:.2f}$")
            if np.isfinite(f.get("ratio_measured", np.nan)):
                ax.plot(bb, closure_law(bb, f["ratio_measured"], 1.0), "-.", color="tab:green",
                        lw=1.2, label=(f"measured $(kR-\\rho)/\\rho={f['ratio_measured']:.4f}$"))
        if cut in PAPER_FIT:
            c1, c2 = PAPER_FIT[cut]
            ax.plot(bb, closure_law(bb, c1, c2), "--", color="0.6", lw=1.0,
                    label=f"paper's values: $c_1={c1}$, $c_2={c2}$")
        ax.set_xlabel(r"$\beta = 2\pi - \alpha_\mathrm{initial}$ [rad]")
        ax.set_title(f"{cut} cuts")
        ax.set_xlim(0, bb.max())
        ax.legend(loc="upper left", fontsize=6, frameon=False)
        ax.axhline(0, color="0.8", lw=0.6, zorder=0)
    axes[0][0].set_ylabel(rf"closure $1-{ALPHA}$")
    axes[0][0].set_ylim(min(-0.05, axes[0][0].get_ylim()[0]), max(0.3, 1.6 * ymax))
    _suptitle(fig, title, 8)
    return fig


def fig_tip_intervals(rows, tip_z=(0.02, 0.2), tip_z_wide=(0.02, 0.5), title=""):
    """Supp. S2b: alpha ratio with the two tip intervals vs cut angle (left axis) and
    100 x their difference, in percent of alpha_initial (right axis)."""
    theme()
    sub = rows.sort_values("angle")
    a = sub["angle"].astype(float).to_numpy()
    old = valid(sub, "alpha_ratio")
    new = valid(sub, "alpha_ratio_wide_tips")
    fig, ax = plt.subplots(layout="constrained", figsize=(5.4, 4.2))
    ax.plot(a, old, "o", color="tab:blue", label=f"old tips $z\\in[{tip_z[0]:g}, {tip_z[1]:g}]\\,z_\\max$")
    ax.plot(a, new, "s", color="tab:orange", mfc="none", mew=1.4,
            label=f"new tips $z\\in[{tip_z_wide[0]:g}, {tip_z_wide[1]:g}]\\,z_\\max$")
    bad = ~np.isfinite(old) | ~np.isfinite(new)
    if bad.any():
        ax.plot(a[bad], np.zeros(bad.sum()), "x", color="0.5", transform=ax.get_xaxis_transform(),
                clip_on=False, label="not converged or cut unresolved" if n_unresolved(sub) else "not converged")
    ax.set_xlabel(r"cut angle $\alpha_0$ [deg]")
    ax.set_ylabel(rf"${ALPHA}$")
    ax2 = ax.twinx()
    ax2.plot(a, 100 * (old - new), "x", color="tab:green", ms=7, mew=1.5,
             label=r"$100\,(\alpha_\mathrm{final,old}-\alpha_\mathrm{final,new})/\alpha_\mathrm{initial}$")
    ax2.set_ylabel("relative change [%]", color="tab:green")
    ax2.tick_params(axis="y", colors="tab:green")
    ax2.axhline(0, color="tab:green", lw=0.5, alpha=0.5)
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    fig.legend(h1 + h2, l1 + l2, fontsize=6, frameon=False, loc="outside lower center", ncol=2)
    ax.set_title(wrap(title, 80), fontsize=8)
    return fig
