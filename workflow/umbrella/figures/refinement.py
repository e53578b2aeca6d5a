"""Figures of the resolution study (docs/refinement.md): the convergence figure and Fig. 3d of
several studies side by side.  The numbers come from :mod:`umbrella.study.refinement`."""

from __future__ import annotations

import numpy as np
import pandas as pd

from umbrella.study.refinement import QUANTITIES, TOL

DPI = 130  # the refinement figures' resolution


def figure(table: pd.DataFrame, tol: float = TOL, points: dict | None = None):
    """Mean +- std of each quantity vs points per surface (log axis), one column
    per study point (in the order of ``points``, the study's point settings, which
    also title the columns), jagged and exact; the last row shows |successive
    difference| of the alpha ratio with the tolerance as a dashed line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FixedLocator, NullLocator

    pts = [p for p in (points or {}) if p in set(table["point"])] or list(
        dict.fromkeys(table["point"]))
    rows = [*QUANTITIES, "d_alpha_ratio"]
    fig, axes = plt.subplots(len(rows), len(pts), figsize=(3.0 * len(pts), 2.2 * len(rows)),
                             layout="constrained", squeeze=False, sharex=True)
    style = {"jagged": dict(color="tab:red", marker="o"), "exact": dict(color="tab:blue", marker="s")}
    for j, pt in enumerate(pts):
        for mode, st in style.items():
            sub = table[(table["point"] == pt) & (table["cut_faces"] == mode)].sort_values(
                "points_per_surface")
            if sub.empty:
                continue
            n = sub["points_per_surface"].to_numpy(float)
            for i, q in enumerate(QUANTITIES):
                axes[i, j].errorbar(n, sub[f"{q}_mean"], yerr=np.nan_to_num(sub[f"{q}_std"]),
                                    capsize=2, ms=4, lw=1, label=mode, **st)
            axes[-1, j].plot(n, np.abs(sub["d_alpha_ratio"]), lw=1, ms=4, label=mode, **st)
        axes[-1, j].axhline(tol, color="k", ls="--", lw=0.8)
        axes[-1, j].set_yscale("log")
        st = (points or {}).get(pt)
        axes[0, j].set_title(pt if st is None else (
            f"{pt}: {st['cut']} {st['angle']:g}°\n$\\lambda_0$ {st['lambda0']:g}, "
            f"$\\lambda_R$ {st['lambdaR']:g}, p {st['p']:g}"), fontsize=8)
        axes[-1, j].set_xlabel("points per surface")
        axes[-1, j].set_xscale("log")
        ns = sorted(table["points_per_surface"].unique())
        axes[-1, j].xaxis.set_major_locator(FixedLocator(ns))
        axes[-1, j].xaxis.set_minor_locator(NullLocator())
        axes[-1, j].set_xticklabels([f"{n // 1000}k" if n >= 1000 else str(n) for n in ns],
                                    fontsize=7)
    for i, q in enumerate(QUANTITIES):
        axes[i, 0].set_ylabel(QUANTITIES[q], fontsize=8)
    axes[-1, 0].set_ylabel(r"|$\Delta$ alpha ratio| per doubling", fontsize=8)
    axes[0, 0].legend(fontsize=7)
    fig.suptitle("Resolution study: mean ± std over meshes; dashed: tolerance "
                 f"{tol}", fontsize=9)
    return fig


def phase_diagrams_side_by_side(runs_a, runs_b, keys, ps, band=(-0.1, 0.1), labels=("a", "b"),
                                title=""):
    """Fig. 3d of two studies, one above the other: the mean alpha ratio per
    (lambda0, lambdaR) for each p, from the runs tables ``runs_a`` and
    ``runs_b`` at the same sweep ``keys`` (same colour scale, phase lines at
    ``band``).  :func:`phase_diagram_rows` with two rows."""
    return phase_diagram_rows([(runs_a, keys, labels[0]), (runs_b, keys, labels[1])], ps, band, title)


def phase_diagram_rows(studies, ps, band=(-0.1, 0.1), title=""):
    """Fig. 3d of several studies, one row each: ``studies`` is a list of ``(runs, keys,
    label)``, the mean alpha ratio per (lambda0, lambdaR) of ``runs`` at the sweep ``keys``
    for each p (same colour scale, phase lines at ``band``).  Uses the figure code's own
    heatmap (:func:`umbrella.figures.draw.draw_heatmap`)."""
    from umbrella.figures import draw as D
    from umbrella.figures.data import sweep_summary

    D.theme()
    fig, axes = D.plt.subplots(len(studies), len(ps), layout="constrained", squeeze=False,
                               figsize=(2.3 * len(ps) + 1.2, 3.3 * len(studies)))
    for row, (runs, keys, label) in enumerate(studies):
        summ = sweep_summary(runs, keys)
        for ax, p in zip(axes[row], ps):
            sub = summ[np.isclose(summ["p"].astype(float), float(p))]
            D.draw_heatmap(ax, sub.assign(converged=True), "alpha_ratio_mean", "alpha_ratio",
                           band=band, missing_text="no run")
            ax.set_title(D.p_title(p), fontsize=8)
        for ax in axes[row][1:]:
            ax.set_ylabel("")
        axes[row][0].set_ylabel(f"{label}\n" + axes[row][0].get_ylabel(), fontsize=8)
    D._colorbar(fig, list(axes.ravel()), "alpha_ratio", cax=False, fraction=0.025, pad=0.02)
    fig.suptitle(title, fontsize=8)
    return fig


def draw_study(out, table, tol=TOL, points=None):
    """The registry's draw function of the resolution study's figure: :func:`figure` of the
    study table into ``out['figure']``."""
    from umbrella.figures.draw import save_png

    save_png(figure(table, tol, points), out["figure"], DPI)


def draw_compare(out, jagged, exact, params, log=print):
    """The registry's draw function of rule refinement_compare: Fig. 3d of the jagged study
    (runs table ``jagged``) beside this study's (``exact``) at ``params['run_keys']``; with
    ``params['contact_keys']`` three rows: jagged | exact faces | exact faces + contact."""
    from umbrella.figures.draw import save_png
    from umbrella.study.refinement import study_label

    labels = (study_label(jagged, "jagged"),
              f"{params['points']} points/surface, {params['mode']} cut faces")
    title = f"Fig. 3d ({params['sweep']}): mean alpha ratio; white lines: proper band"
    if params["contact_keys"]:
        fig = phase_diagram_rows(
            [(jagged, params["run_keys"], labels[0] + " (the paper's model)"),
             (exact, params["run_keys"], labels[1]),
             (exact, params["contact_keys"], labels[1] + f" + contact ({params['scene']})")],
            params["ps"], params["band"], title)
    else:
        fig = phase_diagrams_side_by_side(jagged, exact, params["run_keys"], params["ps"], params["band"],
                                          labels, title=title)
    save_png(fig, out["figure"], DPI)
    log(f"{labels}")

