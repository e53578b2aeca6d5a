"""Figures of the benchmarks (docs/benchmarks.md): what accuracy costs, mesh resolution,
scaling, and the contact convergence study.  Tables in, a PNG out; the tables come from
:mod:`umbrella.bench` (which gathers them and calls these through
:func:`umbrella.figures.registry.draw`).  Each function's first argument ``out`` maps the
registry's output key ``figure`` to the PNG's path.
"""

from __future__ import annotations

import numpy as np

from umbrella.figures.draw import save_png
from umbrella.solve.options import default

FORCE_TOL = default("newton", "force_tol")
OVERDAMPED_TOL = default("overdamped", "tol")
DPI = 130  # the benchmark figures' resolution


SOLVER_STYLE = {
    "newton": dict(color="C0", marker="o", label="implicit flow / Newton (default solver)"),
    "newton_plain": dict(color="C9", marker=".", label="plain growing-step Newton (path_rtol null)"),
    "newton_path": dict(color="C9", marker=".", label="implicit flow with path control (path_rtol 0.1)"),
    "overdamped": dict(color="C3", marker=None, label="overdamped, dt 0.01 (paper)"),
    "euler": dict(color="C1", marker=None, label="explicit Euler, largest stable dt"),
    "fire": dict(color="C2", marker=None, label="FIRE (JAX-MD parameters)"),
    "lbfgs": dict(color="C4", marker=None, label="L-BFGS (scipy)"),
}


def _mpl():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_accuracy(out, summary, trace, alpha_tol=1e-4, force_tol=FORCE_TOL, paper_tol=OVERDAMPED_TOL):
    """Wall time against |alpha ratio - ref|, energy gap and max|F| (log-log), per problem, into
    ``out['figure']``."""
    plt = _mpl()
    probs = list(dict.fromkeys(trace["problem"]))
    quantities = (("alpha_err", r"$|\alpha$ ratio $-$ reference$|$", alpha_tol),
                  ("energy_gap", r"energy gap $E - E_{ref}$", None),
                  ("max_force", r"max$_i |F_i|$", force_tol))
    fig, axes = plt.subplots(len(quantities), len(probs), figsize=(4.6 * len(probs), 9.5),
                             squeeze=False, sharex="col")
    floor = 1e-16
    for j, prob in enumerate(probs):
        t = trace[trace["problem"] == prob]
        s = summary[summary["problem"] == prob]
        for i, (col, lab, thr) in enumerate(quantities):
            ax = axes[i, j]
            for solver, st in SOLVER_STYLE.items():
                d = t[t["solver"] == solver].sort_values("cpu_s")
                if d.empty:
                    continue
                x = np.maximum(d["cpu_s"].to_numpy(float), 1e-3)
                y = np.maximum(np.abs(d[col].to_numpy(float)), floor)
                ax.plot(x, y, color=st["color"], marker=st["marker"], ms=3, lw=1.4,
                        label=st["label"] if (i == 0 and j == 0) else None)
            # the paper's stopping rule on the overdamped curve
            od = s[s["solver"] == "overdamped"]
            for _, r in od.iterrows():
                tol = r["tol"]
                big = np.isclose(tol, paper_tol)
                if r["reached"]:
                    ax.plot(max(r["cpu_s"], 1e-3), max(abs(r[col]), floor), marker="*" if big else "s",
                            color="C3", ms=13 if big else 5, mec="k", zorder=5)
                elif big and np.isfinite(r.get("projected_cpu_s", np.nan)):
                    ax.axvline(r["projected_cpu_s"], color="C3", ls=":", lw=1)
                    ax.annotate(f"paper's tol {tol:g}\n(projected)", (r["projected_cpu_s"], 0.5),
                                xycoords=("data", "axes fraction"), fontsize=7, color="C3",
                                rotation=90, ha="right", va="center")
            nd = s[(s["solver"] == "newton") & np.isclose(s["tol"], force_tol)]
            for _, r in nd.iterrows():
                ax.plot(max(r["cpu_s"], 1e-3), max(abs(r[col]), floor), marker="D", color="C0",
                        ms=8, mec="k", zorder=6)
            if thr is not None:
                ax.axhline(thr, color="0.5", ls="--", lw=0.8)
            ax.set_xscale("log")
            ax.set_yscale("log")
            if i == 0:
                r0 = t.iloc[0]
                ax.set_title(f"{prob}: {r0['cut']} {r0['angle']:g} deg, p {r0['p']:g}, "
                             f"$\\lambda_0$ {r0['lambda0']:g}, $\\lambda_R$ {r0['lambdaR']:g}", fontsize=9)
            if j == 0:
                ax.set_ylabel(lab)
            if i == len(quantities) - 1:
                ax.set_xlabel("solver CPU time (s, one core)")
    axes[0, 0].plot([], [], "*", color="C3", mec="k", ms=11, label="paper's stopping rule (tol 1e-6)")
    axes[0, 0].plot([], [], "s", color="C3", mec="k", ms=5, label="overdamped stops at tol 1e-4..1e-7")
    axes[0, 0].plot([], [], "D", color="C0", mec="k", ms=7, label="Newton at default force_tol 1e-6")
    fig.legend(loc="lower center", ncol=4, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    save_png(fig, out["figure"], dpi=DPI)


def plot_resolution(out, tab, runs, rec=None, extra=None):
    """Alpha, height and radius ratios (mean +- std over meshes) and solve time vs resolution,
    into ``out['figure']``.

    ``extra``: single-mesh solves at further resolutions (the scaling-only
    sizes), drawn as open markers.
    """
    plt = _mpl()
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    x = tab["points_per_surface"].to_numpy(float)
    ax = axes[0]
    ax.errorbar(x, tab["alpha_ratio_mean"], tab["alpha_ratio_std"], marker="o", capsize=3,
                label="mean +- std over meshes")
    ax.scatter(runs["points_per_surface"], runs["alpha_ratio"], s=8, color="0.5", zorder=3, label="single meshes")
    if extra is not None and len(extra):
        ax.scatter(extra["points_per_surface"], extra["alpha_ratio"], s=30, facecolors="none",
                   edgecolors="C0", zorder=3, label="single mesh (scaling sizes)")
        axes[2].plot(extra["points_per_surface"], extra["cpu_s"], "o", mfc="none", color="C0")
    ax.axhspan(-0.1, 0.1, color="0.9", zorder=0, label="proper closure band")
    ax.legend(fontsize=7)
    ax.set_ylabel(r"$\alpha$ ratio")
    ax = axes[1]
    for c, lab in (("height_ratio", "height"), ("radius_rim_ratio", "rim radius"),
                   ("radius_widest_ratio", "widest radius")):
        ax.errorbar(x, tab[f"{c}_mean"], tab[f"{c}_std"], marker="o", capsize=3, label=lab)
    ax.set_ylabel("ratio (final / initial)")
    ax.legend(fontsize=8)
    ax = axes[2]
    ax.plot(x, tab["cpu_s_mean"], marker="o", label="default solve (mean)")
    ax.set_yscale("log")
    ax.set_ylabel("solve CPU time (s, one core)")
    ax2 = ax.twinx()
    err = np.maximum(tab["alpha_ratio_disc_err"].to_numpy(float), 1e-6)
    ax2.plot(x[:-1], err[:-1], marker="s", color="C3", label=r"$|\Delta\alpha$ ratio$|$ vs finest")
    ax2.set_yscale("log")
    ax2.set_ylabel(r"discretisation error of $\alpha$ ratio", color="C3")
    for a in axes:
        a.set_xscale("log")
        a.set_xlabel("points per surface")
        if rec is not None:
            a.axvline(rec, color="0.6", ls="--", lw=0.8)
    fig.tight_layout()
    save_png(fig, out["figure"], dpi=DPI)


def _loglog_vs_points(ax, ylabel, legend_size, loc="best", ncol=1):
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("points (both surfaces)")
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=legend_size, loc=loc, ncol=ncol)


def plot_scaling(out, df, fits, target=None):
    """Newton time by phase, one factorisation by each linear solver, and peak memory vs points,
    into ``out['figure']``."""
    plt = _mpl()
    fig, axes = plt.subplots(1, 3, figsize=(16, 4))
    x = df["n_points"].to_numpy(float)
    ax = axes[0]
    ax.plot(x, df["cpu_s"], "o-", color="k", label="total (CPU)")
    ax.plot(x, df["wall_s"], "x:", color="k", lw=0.8, label="total (wall)")
    for ph, c in (("factorisation_s", "C0"), ("analysis_s", "C6"), ("assembly_s", "C1"), ("cg_s", "C5"),
                  ("line_search_s", "C2"), ("triangular_solve_s", "C4"), ("other_s", "0.6")):
        if ph not in df:
            continue
        ax.plot(x, np.maximum(df[ph].to_numpy(float), 1e-4), ".--", color=c, label=ph[:-2].replace("_", " "))
    f = fits[fits["quantity"] == "cpu_s"]
    if len(f):
        b, a = float(f["exponent"].iloc[0]), float(f["prefactor"].iloc[0])
        xx = np.geomspace(x.min(), x.max(), 50)
        ax.plot(xx, a * xx ** b, color="k", lw=0.7, ls=":", label=f"fit: n$^{{{b:.2f}}}$")
    if target is not None:
        at = df[df["points_per_surface"] == target[0]]
        if len(at):
            ax.plot([float(at["n_points"].iloc[0])], [target[1]], marker="*", ms=12, color="C3", ls="none",
                    label=f"target: {target[0]} per surface in {target[1]:g} s")
    # eleven entries: two columns in two decades of headroom above the curves
    _loglog_vs_points(ax, "time (s, one core)", 7, loc="upper left", ncol=2)
    lo, hi = ax.get_ylim()
    ax.set_ylim(lo, hi * 100)
    ax = axes[1]
    if "chol_factor_s" in df:
        for col, c, lab in (("chol_factor_s", "C0", "Cholesky (default): factorisation"),
                            ("chol_solve_s", "C0", "Cholesky: solve"),
                            ("superlu_factor_s", "C3", "SuperLU: factorisation"),
                            ("superlu_solve_s", "C3", "SuperLU: solve")):
            ax.plot(x, df[col], "o-" if "factor" in col else "x:", color=c, label=lab)
        ax.set_title("one Newton matrix at the equilibrium", fontsize=9)
    _loglog_vs_points(ax, "time (s, one core)", 7)
    ax = axes[2]
    ax.plot(x, df["peak_rss_mb"], "o-", label="peak RSS of the job")
    ax.plot(x, df["rss_before_mb"], ".--", label="RSS before the solve")
    _loglog_vs_points(ax, "memory (MB)", 8)
    fig.tight_layout()
    save_png(fig, out["figure"], dpi=DPI)


def plot_contact(out, table):
    """Alpha ratio against the contact range, one panel per point, one line per resolution,
    with the extrapolated limit (dotted) of the finest resolution and its no-contact answer,
    into ``out['figure']`` (the contact convergence study, issue 28)."""
    plt = _mpl()
    pts = list(dict.fromkeys(table["point"]))
    fig, axes = plt.subplots(1, len(pts), figsize=(3.2 * len(pts), 3.0), squeeze=False)
    for ax, pt in zip(axes[0], pts):
        g = table[table["point"] == pt]
        for n, h in g.groupby("points_per_surface"):
            h = h.sort_values("distance")
            ax.plot(h["distance"], h["alpha_ratio"], "o-", ms=3, label=f"{n:,}")
        fin = g[g["points_per_surface"] == g["points_per_surface"].max()]
        ax.axhline(fin["limit"].iloc[0], ls=":", c="k", lw=0.8)
        ax.set_xscale("log", base=2)
        ax.set_xlabel("contact range d̂ (mean spring lengths)")
        ax.set_title(f"{pt} (no contact, finest: {fin['baseline_alpha_ratio'].iloc[0]:.2f})", fontsize=8)
    axes[0][0].set_ylabel("α ratio")
    axes[0][-1].legend(title="points/surface", fontsize=6, title_fontsize=6)
    fig.tight_layout()
    save_png(fig, out["figure"], dpi=DPI)
