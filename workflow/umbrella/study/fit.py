"""The closure-vs-remaining-material law and its fit (Results, last section).

``1 - alpha'/alpha = beta (k R - rho) / (rho (2 pi - beta)) = (c1/c2) beta / (2 pi - beta)``

with beta = 2 pi - alpha the remaining material angle.  The law depends on
c1 and c2 only through ``c1/c2``: the pair is not identifiable, and the
paper's reported pairs (18.191 + 181.809 = 15.561 + 184.438 = 200) are where
a bounded least-squares fit started at the bounds' centres (50, 150) slides
to along its flat valley.  We therefore report ``c1/c2`` with its standard
error as the result, reproduce the paper's bounded two-parameter procedure
for comparison, and set both against c1 = k R - rho, c2 = rho measured
directly in the runs.
"""

from __future__ import annotations

import numpy as np

from umbrella.study.tables import FIT_COLUMNS, RUN_KEY, usable


def closure_law(beta, c1, c2):
    """``1 - alpha'/alpha`` predicted for remaining angle ``beta`` (radians)."""
    beta = np.asarray(beta, float)
    return beta * c1 / (c2 * (2 * np.pi - beta))


def fit_ratio(beta, closure):
    """Least-squares c1/c2 (the law is linear in it) and its standard error."""
    f = np.asarray(beta, float) / (2 * np.pi - np.asarray(beta, float))
    y = np.asarray(closure, float)
    r = float(np.dot(f, y) / np.dot(f, f))
    n = len(y)
    res = y - r * f
    se = float(np.sqrt(np.dot(res, res) / (n - 1) / np.dot(f, f))) if n > 1 else float("nan")
    return r, se, float(np.sqrt(np.mean(res ** 2)))


def fit_paper(beta, closure):
    """The paper's procedure: ``curve_fit`` with 0<=c1<=100, 100<=c2<=200 (start at centres)."""
    from scipy.optimize import curve_fit

    popt, _ = curve_fit(closure_law, np.asarray(beta, float), np.asarray(closure, float),
                        bounds=([0.0, 100.0], [100.0, 200.0]))
    return float(popt[0]), float(popt[1])


def series_points(runs, keys):
    """Rows of ``runs`` belonging to the run keys of a sweep (converged, the cut resolved:
    :func:`umbrella.study.tables.usable`)."""
    import pandas as pd

    if not keys:
        return runs.iloc[0:0]
    k = pd.DataFrame(keys)
    for c in ("angle", "lambda0", "lambdaR", "p"):
        k[c] = k[c].astype(float)
    k["mesh"] = k["mesh"].astype(int)
    merged = runs.merge(k, on=list(RUN_KEY), how="inner")
    return merged[usable(merged) & np.isfinite(merged["alpha_ratio"])]


def fit_table(runs, keys):
    """closure_fit.parquet: one row per (scene, cut) of the cut-angle series."""
    import pandas as pd

    pts = series_points(runs, keys)
    rows = []
    for (scene, cut), g in pts.groupby(["scene", "cut"], sort=True):
        beta = 2 * np.pi - np.radians(g["alpha_initial"].to_numpy())
        y = 1.0 - g["alpha_ratio"].to_numpy()
        if len(g) < 2:
            continue
        r, se, rmse = fit_ratio(beta, y)
        c1, c2 = fit_paper(beta, y)
        c1m = float(g["c1_measured"].mean())
        c2m = float(g["c2_measured"].mean())
        rows.append(dict(scene=scene, cut=cut, n=len(g), ratio=r, ratio_se=se, c1=c1, c2=c2,
                         c1_measured=c1m, c2_measured=c2m, ratio_measured=c1m / c2m, rmse=rmse))
    out = pd.DataFrame(rows, columns=list(FIT_COLUMNS))
    return out.astype({k: v[0] if v[0] != "string" else "object" for k, v in FIT_COLUMNS.items()})
