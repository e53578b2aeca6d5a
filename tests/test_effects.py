"""Tests of umbrella.model.effects (contact, pin, trajectory) and of their cost discipline."""

import pathlib
import subprocess
import sys
import textwrap

ROOT = pathlib.Path(__file__).resolve().parents[1]

import numpy as np
import pytest

from umbrella.model import effects as fx
from umbrella.model import mesh as M
from umbrella.model.energy import Model
from umbrella.model.geometry import profiles
from umbrella.study.run import RunSpec, build_model, positions, spring_term, strain_field
from umbrella.solve.solvers import relax

N = 600  # points per surface (Delaunay: no open3d, ~0.1 s)
RELAX = dict(solver="newton", force_tol=1e-6)
PIPELINE = dict(solver="newton", force_tol=1e-6, path_rtol=0.1)   # the shipped relax: settings
OVER = dict(lambda0=0.75, lambdaR=0.9, p=1.0)     # strongly over-closing without contact
UNDER = dict(lambda0=0.9, lambdaR=1.0, p=1.0)     # under-closing: the faces never meet
PROPER = dict(lambda0=0.825, lambdaR=0.975, p=1.0)
# the penalty contact (the barrier's tests: tests/test_contact.py)
CONTACT = {"effects": ["contact"], "contact": {"distance": 0.25, "stiffness": 10.0, "method": "penalty"}}


@pytest.fixture(scope="module")
def base():
    return M.build_base_mesh(profiles(None), N, seed=7, index=0, method="delaunay")


@pytest.fixture(scope="module")
def mesh(base):
    return M.apply_cut(base, "linear", 30.0)


@pytest.fixture(scope="module")
def contact(mesh):
    R = mesh["meta"]["R"]
    return fx.contact_term(mesh, spring_term(mesh, strain_field({}, **OVER), R), distance=0.25, method="penalty")


@pytest.fixture(scope="module")
def over_runs(mesh):
    """The over-closing point without and with contact (shared by two tests)."""
    return {name: RunSpec(OVER, sc, PIPELINE, {}).run(mesh) for name, sc in
            (("free", {}), ("contact", CONTACT))}


def _closed_state(mesh, angle_deg, noise=0.0, seed=0):
    """Initial state with the left half rotated clockwise by angle_deg (closing the cut)."""
    x = positions(mesh).copy()
    th, r = np.arctan2(x[:, 1], x[:, 0]), np.hypot(x[:, 0], x[:, 1])
    th = np.where(th > 0, th - np.radians(angle_deg), th)
    x[:, 0], x[:, 1] = r * np.cos(th), r * np.sin(th)
    if noise:
        x += np.random.default_rng(seed).normal(scale=noise, size=x.shape)
    return x


# ----------------------------------------------------------------------------- contact term

def test_contact_pairs_are_opposite_faces_of_one_surface(mesh, contact):
    faces = fx.cut_faces(mesh)
    surf = mesh["points"]["surface"].to_numpy()
    side = {i: sd for s in faces for sd in (1, -1) for i in faces[s][sd]}
    assert contact.n_pairs > 50
    i, j, star = contact.idx[:, 0], contact.idx[:, 1], contact.idx[:, 4]
    assert all(side[a] == -side[b] for a, b in zip(i, j))
    assert np.all(surf[i] == surf[j]) and np.all(surf[star] != surf[j])
    # initially nothing touches: every pair starts outside its range
    s0 = contact.separation(positions(mesh))
    assert np.all(s0 > contact.reach) and contact.energy(positions(mesh)) == 0.0


def test_contact_derivatives_match_finite_differences(mesh, contact):
    x = _closed_state(mesh, 29.0, noise=0.5)
    s = contact.separation(x)
    assert (s < contact.reach).sum() > 10                       # many active pairs
    g, H = contact.gradient(x), contact.hessian(x)
    assert abs(H - H.T).max() < 1e-10
    pts = np.unique(contact.idx[s < contact.reach])[:12]
    eps = 1e-6
    for p in pts:
        for c in range(3):
            xp, xm = x.copy(), x.copy()
            xp[p, c] += eps
            xm[p, c] -= eps
            fd = (contact.energy(xp) - contact.energy(xm)) / (2 * eps)
            assert fd == pytest.approx(g[p, c], rel=1e-5, abs=1e-6)
            col = (contact.gradient(xp) - contact.gradient(xm)).ravel() / (2 * eps)
            np.testing.assert_allclose(H[:, 3 * p + c].toarray().ravel(), col, rtol=1e-5,
                                       atol=1e-6 * np.abs(col).max())
    # projected Hessian is positive semi-definite
    dof = np.ravel(3 * np.unique(contact.idx)[:, None] + np.arange(3))   # rows outside are 0
    ev = np.linalg.eigvalsh(contact.hessian(x, projected=True)[dof][:, dof].toarray())
    assert ev.min() > -1e-9 * ev.max()
    # energy_change is consistent with energy
    x1 = x + np.random.default_rng(1).normal(scale=1e-2, size=x.shape)
    assert contact.energy_change(x, x1) == pytest.approx(contact.energy(x1) - contact.energy(x),
                                                         rel=1e-9, abs=1e-12)


def test_contact_is_rigid_invariant(mesh, contact):
    x = _closed_state(mesh, 29.0, noise=0.5)
    g = contact.gradient(x)
    assert np.abs(g.sum(0)).max() < 1e-9 * np.abs(g).max()                # no net force
    assert np.abs(np.cross(x, g).sum(0)).max() < 1e-9 * np.abs(g).max() * 300  # no net torque
    Q, _ = np.linalg.qr(np.random.default_rng(2).normal(size=(3, 3)))
    Q *= np.sign(np.linalg.det(Q))
    y = x @ Q.T + np.array([5.0, -3.0, 7.0])
    assert contact.energy(y) == pytest.approx(contact.energy(x), rel=1e-10)


def test_passing_through_costs_more_the_farther_it_goes(mesh, contact):
    """A pure distance penalty drops back to 0 once a face is through; this one grows."""
    E = [contact.energy(_closed_state(mesh, a)) for a in np.arange(0, 61, 2.5)]
    assert E[0] == 0.0 and E[-1] > 0
    assert np.all(np.diff(E) >= -1e-12)                  # never cheaper to go deeper
    assert E[-1] > 1e3 * E[int(np.argmax(np.asarray(E) > 0))]


def test_contact_prevents_over_closure(mesh, over_runs):
    (free, res_free), (row, res) = over_runs["free"], over_runs["contact"]
    model = build_model(mesh, CONTACT, strain_field(CONTACT, **OVER), mesh["meta"]["R"])
    term = model.terms[1]
    # without contact the faces pass through each other
    assert free["alpha_ratio"] < -0.1
    assert term.separation(res_free.x).min() < 0
    # with contact: converged, faces apart everywhere, closure instead of over-closure
    assert row["converged"], row["message"]
    assert term.separation(res.x).min() > 0
    gap = fx.opposite_face_gap(mesh, res.x)
    assert min(gap.values()) > 0.1 * term.delta
    assert row["alpha_ratio"] >= -0.02
    assert row["alpha_ratio_outer"] >= -0.02 and row["alpha_ratio_inner"] >= -0.02


def test_contact_on_uncut_and_spiral_meshes(base):
    none = M.apply_cut(base, "none", 30.0)
    sp = spring_term(none, strain_field({}, **PROPER), none["meta"]["R"])
    t = fx.contact_term(none, sp, method="penalty")
    x = positions(none)
    assert t.n_pairs == 0 and t.energy(x) == 0.0 and not t.gradient(x).any()
    assert t.hessian(x).nnz == 0
    spiral = M.apply_cut(base, "spiral", 30.0)
    t = fx.contact_term(spiral, spring_term(spiral, strain_field({}, **PROPER), spiral["meta"]["R"]),
                        method="penalty")
    assert t.n_pairs > 30 and np.all(t.separation(positions(spiral)) > t.reach)


# ----------------------------------------------------------------------------- cost discipline

def test_contact_off_is_bit_identical_to_the_baseline_engine(mesh):
    R = mesh["meta"]["R"]
    field = strain_field({}, **PROPER)
    plain = relax(Model([spring_term(mesh, field, R)], len(mesh["points"])), positions(mesh), **RELAX)
    row, res = RunSpec(PROPER, {"lambda_thetatheta": 1.0, "effects": []}, RELAX, {}).run(mesh)
    assert np.array_equal(res.x, plain.x) and res.nit == plain.nit
    # a contact term that never engages changes nothing either, to the bit
    base_row, base_res = RunSpec(UNDER, {}, RELAX, {}).run(mesh)
    c_row, c_res = RunSpec(UNDER, CONTACT, RELAX, {}).run(mesh)
    assert np.array_equal(c_res.x, base_res.x)
    assert c_row["alpha_ratio"] == base_row["alpha_ratio"]


def test_inactive_effects_cost_nothing(mesh, monkeypatch):
    import scipy.spatial

    R = mesh["meta"]["R"]
    field = strain_field({}, **UNDER)
    for sc, names, pinned in (({}, ["Springs"], False), (CONTACT, ["Springs", "Contact"], False),
                              ({"effects": ["pin"]}, ["Springs"], True)):
        m = build_model(mesh, sc, field, R)
        assert m.term_names() == names
        assert (m.pinned is not None) == pinned

    def boom(*a, **k):
        raise AssertionError("a neighbour structure was built in a run without contact")

    monkeypatch.setattr(scipy.spatial, "cKDTree", boom)
    monkeypatch.setattr(fx, "contact_term", boom)
    for sc in ({}, {"effects": ["pin"]}, {"effects": ["trajectory"]}):
        model = build_model(mesh, sc, field, R)
        res = relax(model, positions(mesh), solver="newton", force_tol=1e-3)
        assert res.success
        assert set(model.calls) <= {"energy", "gradient", "hessian", "energy_change"}


def test_baseline_run_never_imports_effects(tmp_path):
    code = textwrap.dedent(f"""
        import sys
        from umbrella.model import mesh as M
        from umbrella.model.geometry import profiles
        from umbrella.study.run import RunSpec
        m = M.apply_cut(M.build_base_mesh(profiles(None), 150, seed=1, index=0, method="delaunay"),
                        "linear", 30.0)
        RunSpec(dict(lambda0=0.9, lambdaR=1.0, p=1.0), {{"lambda_thetatheta": 1.0}},
                dict(solver="newton", force_tol=1e-4), {{}}).run(m)
        assert "umbrella.model.effects" not in sys.modules, "effects imported"
        assert "matplotlib" not in sys.modules and "open3d" not in sys.modules
        print("ok")
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and "ok" in out.stdout, out.stderr


# ----------------------------------------------------------------------------- pin

def test_pin_mask(mesh):
    x = positions(mesh)
    R = mesh["meta"]["R"]
    m = fx.pin_mask(mesh, R, apex_fraction=0.1)
    assert m.any() and np.all(np.hypot(x[m, 0], x[m, 1]) < 0.1 * R)
    assert np.all(np.hypot(x[~m, 0], x[~m, 1]) >= 0.1 * R)
    assert set(mesh["points"]["surface"][m]) == {"outer", "inner"}
    with pytest.raises(ValueError, match="apex_fraction"):
        fx.pin_mask(mesh, R, apex_fraction=1e-9)


@pytest.mark.parametrize("solver", ["newton", "overdamped"])
def test_pinned_points_do_not_move(mesh, solver):
    scene = {"effects": ["pin"], "pin": {"apex_fraction": 0.1}}
    cfg = RELAX if solver == "newton" else dict(solver="overdamped", dt=0.05, max_steps=300)
    row, res = RunSpec(PROPER, scene, cfg, {}).run(mesh)
    x0 = positions(mesh)
    pinned = fx.pin_mask(mesh, mesh["meta"]["R"], apex_fraction=0.1)
    assert np.array_equal(res.x[pinned], x0[pinned])            # bit-exact
    assert np.abs(res.x[~pinned] - x0[~pinned]).max() > 1.0     # the rest moved
    if solver == "newton":
        assert row["converged"], row["message"]


# ----------------------------------------------------------------------------- trajectory

def test_trajectory_frames_and_gif(mesh, tmp_path):
    from PIL import Image

    from umbrella.figures import scenes as SP

    scene = {"effects": ["trajectory"], "trajectory": {"frames": 6, "grow": 2.0}}
    rec = fx.FrameRecorder()
    row, res = RunSpec(PROPER, scene, RELAX, {}).run(mesh, callback=rec)
    base_row, _ = RunSpec(PROPER, {}, RELAX, {}).run(mesh)
    assert row["converged"]
    assert row["alpha_ratio"] == pytest.approx(base_row["alpha_ratio"], abs=2e-3)  # same equilibrium
    ids = mesh["points"]["id"].to_numpy()
    tab = rec.table(ids, positions(mesh), res, frames=6)
    states, info = SP.frame_states(tab, len(ids))
    assert 3 <= len(states) <= 6
    assert np.array_equal(states[0], positions(mesh)) and np.array_equal(states[-1], res.x)
    assert np.all(np.diff(info["time"]) > 0) and info["time"].iloc[0] == 0
    e = info["energy"].to_numpy()
    assert np.all(np.diff(e) <= 1e-9 * e[0])                     # energy decreases along the path
    curve = SP.path_metrics(mesh, states, {})
    assert curve["alpha_ratio"].iloc[0] == pytest.approx(1.0)
    assert curve["alpha_ratio"].iloc[-1] == pytest.approx(row["alpha_ratio"])
    gif = tmp_path / "t.gif"
    SP.write_gif(mesh, states, info, curve, str(gif), title="test", fps=2)
    with Image.open(gif) as im:
        assert im.format == "GIF" and im.n_frames >= 2   # identical frames are merged
