"""The admissible study (config/admissible.yaml): its config, Fig. 3d in three rows, where the
wound closes once alpha >= 0."""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from umbrella.study import config as C
from umbrella.figures import refinement as RFIG
from umbrella.study import refinement as RF

ROOT = Path(__file__).resolve().parents[1]


def test_admissible_config_is_valid_exact_with_contact_and_apart():
    cfg = C.load(ROOT / "config" / "admissible.yaml")
    assert cfg["workdir"] == "admissible" and cfg["mesh"]["cut_faces"] == "exact"
    assert cfg["refinement"]["compare_with"] == "../results/tables/runs.parquet"
    for role in ("contractile", "angles"):
        sw = cfg["sweeps"][cfg["figures"][role]]
        assert "contact" in cfg["scenes"][sw["scene"]]["effects"], role
    ps = sorted(cfg["sweeps"][cfg["figures"]["contractile"]]["p"])
    assert ps == [0.5, 1.0, 2.0, 3.0]
    contact = [sw for sw in cfg["sweeps"].values() if sw["scene"] == "contact"]
    assert {a for sw in contact for a in sw["angle"] if sw["cut"] == "linear"} >= {15, 30, 45}
    # every contact run has its twin without contact in the study's own runs table
    runs = {tuple(sorted({**k, "scene": "baseline"}.items())) for sw in contact for k in C.runs_of_sweep(sw)}
    base = {tuple(sorted(k.items())) for sw in cfg["sweeps"].values() if sw["scene"] == "baseline"
            for k in C.runs_of_sweep(sw)}
    assert runs <= base

def test_crossing_of_the_band_edge_interpolates_where_the_wound_closes():
    l0 = np.array([0.8, 0.85, 0.9])
    runs = pd.DataFrame(dict(scene="contact", cut="linear", angle=30.0, p=1.0, lambdaR=0.975,
                             lambda0=l0, alpha_ratio=4.0 * (l0 - 0.83), converged=True))
    z = RF.zero_crossings(runs, level=0.1, scene="contact")
    assert z["lambda0_proper"].iloc[0] == pytest.approx(0.855, abs=1e-12)
    assert RF.zero_crossings(runs).empty   # no baseline-scene runs


def test_three_row_fig3d_shows_each_rows_cell_means():
    """jagged | exact | exact + contact: each row prints its own runs' means at its own keys."""
    import matplotlib

    matplotlib.use("Agg")
    from umbrella.figures.data import sweep_keys
    from umbrella.study.tables import SUMMARY_STATS

    sw = dict(scene="contact", cut="linear", angle=[30.0], meshes=1, p=[1.0, 2.0],
              lambda0=[0.8, 0.9], lambdaR=[0.95, 1.0])
    ckeys = sweep_keys(sw)
    bkeys = [{**k, "scene": "baseline"} for k in ckeys]

    def runs(scene, shift):
        df = pd.DataFrame([dict(scene=scene, cut="linear", angle=30.0, mesh=0, lambda0=l0, lambdaR=lr, p=p,
                                solver="newton", converged=True, alpha_ratio=shift + l0 - lr + 0.1 * p)
                           for l0 in sw["lambda0"] for lr in sw["lambdaR"] for p in sw["p"]])
        for col in SUMMARY_STATS:
            df[col] = df.get(col, np.nan)
        return df

    study = pd.concat([runs("baseline", -0.5), runs("contact", 0.3)], ignore_index=True)
    fig = RFIG.phase_diagram_rows([(runs("baseline", 0.0), bkeys, "jagged"), (study, bkeys, "exact"),
                                 (study, ckeys, "contact")], ["1", "2"])
    axes = [ax for ax in fig.axes if ax.texts]
    assert len(axes) == 6
    for ax, shift, p in zip(axes, (0.0, 0.0, -0.5, -0.5, 0.3, 0.3), (1.0, 2.0) * 3):
        shown = sorted(float(t.get_text()) for t in ax.texts)
        want = sorted(round(shift + l0 - lr + 0.1 * p, 2) for l0 in sw["lambda0"] for lr in sw["lambdaR"])
        np.testing.assert_allclose(shown, want, atol=0.006)
