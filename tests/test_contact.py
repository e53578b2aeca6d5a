"""Tests of the barrier contact (umbrella.model.contact): exact derivatives, invariance, CCD against an
exact time of impact, no crossing at any accepted iterate, and two cases with a known answer."""

import functools

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from umbrella.model import contact as C
from umbrella.model import mesh as M
from umbrella.model.energy import Model, Springs
from umbrella.model.geometry import profiles
from umbrella.study.run import RunSpec, build_model, positions, strain_field
from umbrella.solve.solvers import relax_newton

RELAX = dict(solver="newton", force_tol=1e-6)
UNDER = dict(lambda0=1.05, lambdaR=0.95, p=1.0)  # opens the cut: the faces never come within dhat


def _scene(distance=0.25, stiffness=1.0):
    return {"effects": ["contact"], "contact": {"distance": distance, "stiffness": stiffness}}


@pytest.fixture(scope="module")
def prof():
    return profiles(None)


@pytest.fixture(scope="module")
def exact_mesh(prof):
    base = M.build_base_mesh(prof, 300, 3, 0, method="delaunay")
    return M.apply_cut(base, "linear", 30.0, cut_faces="exact", profiles=prof)


# ----------------------------------------------------------------------------- helpers

def _strips(k=5, gap=2.0, width=1.0):
    """Two mirror-image walls, planes y = +gap/2 (side +1) and y = -gap/2 (side -1): each a strip
    of k x 2 points (z = 0 and z = width) zipped into triangles; mirror[i] is i's image."""
    xs = np.arange(k, dtype=float)
    pts, side, tri, tside = [], [], [], []
    for sd in (1, -1):
        o = len(pts)
        for z in (width, 0.0):
            for x in xs:
                pts.append((x, sd * gap / 2, z))
                side.append(sd)
        a, b = np.arange(o, o + k), np.arange(o + k, o + 2 * k)
        t = C._zip_strip(a, b, np.array(pts)[a], np.array(pts)[b])
        tri += t
        tside += [sd] * len(t)
    n = len(pts)
    mirror = np.concatenate([np.arange(2 * k, 4 * k), np.arange(0, 2 * k)])
    walls = C.Walls(np.arange(n), np.array(side), np.array(tri), np.array(tside), n)
    return np.array(pts), walls, mirror


def _cubic_roots(f, lo=0.0, hi=1.0):
    """Real roots in [lo, hi] of the cubic t -> f(t) (vectorised over its leading axis)."""
    ts = np.array([0.0, 1 / 3, 2 / 3, 1.0])
    vals = np.stack([f(t) for t in ts], axis=-1)               # (m, 4)
    coef = np.linalg.solve(np.vander(ts, 4), vals.T).T          # highest power first
    out = []
    for c in coef:
        c = np.trim_zeros(c, "f") if np.any(c) else c
        r = np.roots(c) if len(c) > 1 else np.array([])
        r = r.real[(np.abs(r.imag) < 1e-9) & (r.real >= lo - 1e-12) & (r.real <= hi + 1e-12)]
        out.append(np.sort(r))
    return out


def _det(a, b, c):
    return np.einsum("ij,ij->i", np.cross(a, b), c)


def exact_toi(x0, x1, P, T, E1=None, E2=None):
    """Earliest time in [0, 1] at which a point of P meets a triangle of T, or an edge of E1 one of
    E2, along x0 + t (x1 - x0) -- brute force: the roots of each pair's coplanarity cubic, kept where
    the point is inside the triangle (the segments cross).  inf when nothing meets."""
    d = x1 - x0
    at = lambda i, t: x0[i] + t * d[i]    # noqa: E731
    best = np.inf
    pi, ti = np.repeat(P, len(T)), np.tile(np.arange(len(T)), len(P))
    a, b, c = T[ti, 0], T[ti, 1], T[ti, 2]
    roots = _cubic_roots(lambda t: _det(at(b, t) - at(a, t), at(c, t) - at(a, t), at(pi, t) - at(a, t)))
    for k, rs in enumerate(roots):
        for t in rs:
            A, B, Cc, p = (x0[i] + t * d[i] for i in (a[k], b[k], c[k], pi[k]))
            n = np.cross(B - A, Cc - A)
            w = [np.dot(np.cross(V2 - V1, p - V1), n) for V1, V2 in ((A, B), (B, Cc), (Cc, A))]
            if min(w) >= -1e-12 * np.dot(n, n):
                best = min(best, t)
                break
    if E1 is not None:
        e, f = np.repeat(np.arange(len(E1)), len(E2)), np.tile(np.arange(len(E2)), len(E1))
        p0, p1, q0, q1 = E1[e, 0], E1[e, 1], E2[f, 0], E2[f, 1]
        roots = _cubic_roots(lambda t: _det(at(p1, t) - at(p0, t), at(q1, t) - at(q0, t), at(q0, t) - at(p0, t)))
        for k, rs in enumerate(roots):
            for t in rs:
                A, B, Q0, Q1 = (x0[i] + t * d[i] for i in (p0[k], p1[k], q0[k], q1[k]))
                u, v, w0 = B - A, Q1 - Q0, A - Q0
                den = np.dot(u, u) * np.dot(v, v) - np.dot(u, v) ** 2
                if den <= 1e-14 * np.dot(u, u) * np.dot(v, v):
                    continue
                s = (np.dot(u, v) * np.dot(v, w0) - np.dot(v, v) * np.dot(u, w0)) / den
                r = (np.dot(u, u) * np.dot(v, w0) - np.dot(u, v) * np.dot(u, w0)) / den
                if -1e-12 <= s <= 1 + 1e-12 and -1e-12 <= r <= 1 + 1e-12:
                    best = min(best, t)
                    break
    return best


def _edges(tri):
    e = np.sort(np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]]), axis=1)
    return np.unique(e, axis=0)


# ----------------------------------------------------------------------------- derivatives

def test_point_triangle_distance_against_sampling():
    rng = np.random.default_rng(1)
    p, a, b, c = (rng.normal(size=(300, 3)) for _ in range(4))
    d = C.point_triangle_distance(p, a, b, c)
    u, v = np.meshgrid(np.linspace(0, 1, 201), np.linspace(0, 1, 201))
    ok = (u + v) <= 1
    u, v = u[ok], v[ok]
    for k in range(0, 300, 30):
        q = a[k] + u[:, None] * (b[k] - a[k]) + v[:, None] * (c[k] - a[k])
        sampled = np.linalg.norm(q - p[k], axis=1).min()
        assert d[k] <= sampled + 1e-12 and d[k] >= sampled - 0.01 * np.linalg.norm(b[k] - a[k])


@pytest.fixture(scope="module")
def close_strips():
    """Strips built apart (no pair active), evaluated pushed together with noise: many active
    point-triangle and edge-edge pairs, none at zero distance."""
    x0, walls, mirror = _strips(gap=4.0)
    term = C.BarrierContact(walls, x0, dhat=1.0, kappa=3.0, ell=1.0)
    x = x0.copy()
    x[:, 1] *= 0.3 / 4.0 * 2
    x += np.random.default_rng(0).normal(scale=0.05, size=x.shape)
    return term, x0, x


def test_barrier_derivatives_match_finite_differences(close_strips):
    term, _, x = close_strips
    _, col = term._collisions(x)
    assert len(col) > 10 and term.energy(x) > 0
    g, H = term.gradient(x), term.exact_hessian(x).toarray()
    eps = 1e-6
    fd_g, fd_H = np.zeros(x.size), np.zeros((x.size, x.size))
    for k in range(x.size):
        xp, xm = x.copy().ravel(), x.copy().ravel()
        xp[k] += eps
        xm[k] -= eps
        xp, xm = xp.reshape(x.shape), xm.reshape(x.shape)
        fd_g[k] = (term.energy(xp) - term.energy(xm)) / (2 * eps)
        fd_H[:, k] = (term.gradient(xp) - term.gradient(xm)).ravel() / (2 * eps)
    assert np.allclose(g.ravel(), fd_g, rtol=1e-5, atol=1e-7 * np.abs(fd_g).max())
    assert np.allclose(H, fd_H, rtol=1e-4, atol=1e-6 * np.abs(fd_H).max())
    assert np.allclose(H, H.T, atol=1e-12 * np.abs(H).max())
    # what the solvers get: pair blocks clamped, positive semi-definite, the exact one where that
    # is (it is not everywhere here); energy_change is the difference of energies
    Hp = term.hessian(x).toarray()
    assert np.linalg.eigvalsh(Hp).min() > -1e-9 * np.abs(H).max()
    assert np.linalg.eigvalsh(H).min() < -1e-6 * np.abs(H).max()
    assert np.array_equal(Hp, term.hessian(x, projected=True).toarray())
    x1 = x + 1e-3
    assert term.energy_change(x, x1) == pytest.approx(term.energy(x1) - term.energy(x), rel=1e-12)


def test_barrier_is_rigid_invariant(close_strips):
    term, _, x = close_strips
    rng = np.random.default_rng(2)
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    y = x @ Q.T + rng.normal(size=3) * 10
    assert term.energy(y) == pytest.approx(term.energy(x), rel=1e-10)
    g = term.gradient(x)
    assert np.allclose(term.gradient(y), g @ Q.T, atol=1e-9 * np.abs(g).max())
    assert np.allclose(g.sum(axis=0), 0, atol=1e-9 * np.abs(g).max())                 # no net force
    assert np.allclose(np.cross(x, g).sum(axis=0), 0, atol=1e-8 * np.abs(g).max() * np.abs(x).max())


def test_contact_state_contract(close_strips):
    term, _, x = close_strips
    s = C.contact_state(term, x)
    assert s["force"].shape == x.shape and s["in_contact"].dtype == bool
    assert np.array_equal(s["force"], -term.gradient(x))
    d = s["distance"]
    assert np.all(np.isfinite(d)) and np.all(d > 0)
    # against the distances of an independent brute force over the opposite strip's triangles
    for i in (0, 3, 7, 12, 17):
        T = term.walls.tri[term.walls.tside == -term.walls.side[i]]
        ref = C.point_triangle_distance(np.repeat(x[i][None], len(T), 0), x[T[:, 0]], x[T[:, 1]], x[T[:, 2]]).min()
        assert d[i] == pytest.approx(ref, rel=1e-12)
    assert np.array_equal(s["in_contact"], d < term.dhat) and s["in_contact"].any()


# ----------------------------------------------------------------------------- CCD

def test_ccd_never_passes_the_exact_time_of_impact():
    """Two random triangles (one per wall) on random straight motions: the CCD step is never
    past the brute-force time of impact, and not far short of it; 1 when nothing meets."""
    rng = np.random.default_rng(3)
    walls = C.Walls(np.arange(6), np.array([1, 1, 1, -1, -1, -1]), np.array([[0, 1, 2], [3, 4, 5]]),
                    np.array([1, -1]), 6)
    E1, E2 = np.array([[0, 1], [1, 2], [0, 2]]), np.array([[3, 4], [4, 5], [3, 5]])
    hits = 0
    for _ in range(150):
        x0 = rng.normal(size=(6, 3))
        x0[:, 2] = rng.uniform(-0.3, 0.3, 6) + np.repeat([0.0, 2.0], 3)   # the second above the first
        term = C.BarrierContact(walls, x0, dhat=1e-3, kappa=1.0, ell=1.0)
        d = rng.normal(size=(6, 3))
        d[3:, 2] -= rng.uniform(0, 5)             # falling onto it, mostly
        t_ccd = term.max_step(x0, d)
        t_exact = exact_toi(x0, x0 + d, np.arange(3, 6), np.array([[0, 1, 2]]), E1, E2)
        t_exact = min(t_exact, exact_toi(x0, x0 + d, np.arange(3), np.array([[3, 4, 5]])))
        if np.isfinite(t_exact):
            hits += 1
            assert t_ccd <= t_exact and t_ccd >= 0.5 * t_exact
        else:
            assert t_ccd == 1.0
    assert 30 < hits < 140


def test_ccd_step_does_not_depend_on_the_units():
    """The CCD works in units of ell: the same mesh in units 1000x larger or smaller gives the same
    collision-free fraction (ipctk's own minimum separation, 1e-4 in the coordinates' units, would
    otherwise set how close a capped step may press a pair), and the pair it stops keeps a gap of
    about 1e-4 ell or more."""
    x0, walls, mirror = _strips(k=6, gap=4.0)
    rng = np.random.default_rng(5)
    d = np.zeros_like(x0)
    d[walls.side > 0, 1] = -rng.uniform(2.0, 6.0, (walls.side > 0).sum())   # the upper wall falls through
    ts = []
    for c in (1.0, 1e-3, 1e3):
        term = C.BarrierContact(walls, c * x0, dhat=0.5 * c, kappa=1.0, ell=c)
        ts.append(term.max_step(c * x0, c * d))
        gap = term.distances(c * (x0 + ts[-1] * d))
        assert gap[np.isfinite(gap)].min() >= 0.5e-4 * c
    assert 0 < ts[0] < 1 and ts[1] == pytest.approx(ts[0], rel=1e-9) and ts[2] == pytest.approx(ts[0], rel=1e-9)


def test_secant_curvature_against_its_formula(close_strips):
    """hessian(curvature='secant'): each pair's block is the barrier's with the second derivative at
    s replaced by the secant slope of its first derivative between s and s/4 (the gap halved),
    then clamped PSD; computed here pair by pair from ipctk's distance derivatives.  Along the
    distance gradient the secant block is at least the tangent one (the force is convex in s)."""
    term, _, x = close_strips
    V, col = term._collisions(x)
    E, F = term.mesh.edges, term.mesh.faces
    bar = term.potential.barrier
    shat, kap = term.dhat ** 2, term.kappa / term.ell ** 2
    H = np.zeros((x.size, x.size))
    for k in range(len(col)):
        c = col[k]
        xk = c.dof(V, E, F)
        s = c.compute_distance(xk)
        gs = np.asarray(c.compute_distance_gradient(xk)).ravel()
        Hs = np.asarray(c.compute_distance_hessian(xk))
        b1, b1t = bar.first_derivative(s, shat), bar.first_derivative(s / 4, shat)
        sec, tan = (b1 - b1t) / (s - s / 4), bar.second_derivative(s, shat)
        assert sec >= tan > 0
        m, rest = 1.0, 0.0
        if c.is_mollified():
            m, gm = c.mollifier(xk), np.asarray(c.mollifier_gradient(xk)).ravel()
            rest = bar(s, shat) * np.asarray(c.mollifier_hessian(xk)) + b1 * (np.outer(gm, gs) + np.outer(gs, gm))
        blk = kap * c.weight * (m * (sec * np.outer(gs, gs) + b1 * Hs) + rest)
        w, Q = np.linalg.eigh(blk)
        blk = (Q * np.maximum(w, 0)) @ Q.T
        vid = [v for v in c.vertex_ids(E, F) if v >= 0]
        dof = (3 * term.verts[np.asarray(vid)][:, None] + np.arange(3)).ravel()
        H[np.ix_(dof, dof)] += blk
    Hs_ = term.hessian(x, curvature="secant").toarray()
    assert len(col) > 10 and np.allclose(Hs_, H, rtol=1e-9, atol=1e-12 * np.abs(H).max())
    assert np.array_equal(term.hessian(x, curvature="exact").toarray(), term.exact_hessian(x).toarray())
    with pytest.raises(ValueError, match="curvature"):
        term.hessian(x, curvature="tangent")


# ----------------------------------------------------------------------------- solves

def _spring_model(x0, walls, mirror, contact):
    """Springs inside each strip (rest = initial length) and between mirror partners (rest 0,
    pulling the walls together), plus the contact."""
    tri = walls.tri
    e = _edges(tri)
    pairs = np.concatenate([e, np.stack([np.arange(len(x0)), mirror], 1)[np.arange(len(x0)) < mirror]])
    rest = np.concatenate([np.linalg.norm(x0[e[:, 0]] - x0[e[:, 1]], axis=1), np.zeros(len(pairs) - len(e))])
    k = np.concatenate([np.full(len(e), 10.0), np.full(len(pairs) - len(e), 0.1)])
    sp_ = Springs.create(pairs[:, 0], pairs[:, 1], rest, k, len(x0))
    return Model(terms=[sp_, contact], n=len(x0))


def test_symmetric_closing_stays_mirror_symmetric():
    x0, walls, mirror = _strips(k=6, gap=4.0)
    term = C.BarrierContact(walls, x0, dhat=0.5, kappa=1.0, ell=1.0)
    model = _spring_model(x0, walls, mirror, term)
    x_init = x0 + np.random.default_rng(4).normal(scale=0.02, size=x0.shape) * [1, 0, 1]
    up = np.flatnonzero(walls.side > 0)
    x_init[mirror[up]] = x_init[up] * [1, -1, 1]                   # a mirror-symmetric start
    res = relax_newton(model, x_init, force_tol=1e-8, max_iter=300)
    assert res.success, res.message
    x = res.x
    assert np.allclose(x[mirror], x * [1, -1, 1], atol=1e-7)
    gap = term.distances(x)
    assert gap.min() > 0 and gap.max() < term.dhat                 # pressed together, never through
    assert np.all(x[walls.side > 0, 1] > 0)


def test_faces_that_never_meet_give_exactly_the_baseline(exact_mesh):
    row_b, res_b = RunSpec(dict(UNDER, cut="linear", angle=30.0), {}, RELAX, {}).run(exact_mesh)
    row_c, res_c = RunSpec(dict(UNDER, cut="linear", angle=30.0), _scene(), RELAX, {}).run(exact_mesh)
    model = build_model(exact_mesh, _scene(), strain_field({}, **UNDER), exact_mesh["meta"]["R"])
    term = model.terms[1]
    assert term.n_pairs > 20 and term.energy(res_c.x) == 0.0
    assert np.array_equal(res_b.x, res_c.x) and res_b.nit == res_c.nit


@settings(max_examples=4, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 50), lambda0=st.floats(0.6, 0.85), lambdaR=st.floats(0.85, 1.0),
       p=st.sampled_from([0.5, 1.0, 2.0]), distance=st.sampled_from([0.25, 0.1]))
def test_no_face_point_crosses_at_any_accepted_iterate(prof, seed, lambda0, lambdaR, p, distance):
    """Random exact-faced meshes and over-closing strain fields: between consecutive accepted
    iterates (straight segments of the solver's path) no point of a wall meets a triangle of the
    opposite one (exact brute-force time of impact), and every iterate has all its point--wall
    distances > 0."""
    base = M.build_base_mesh(prof, 300, seed, 0, method="delaunay")
    mesh = M.apply_cut(base, "linear", 30.0, cut_faces="exact", profiles=prof)
    scene = _scene(distance)
    model = build_model(mesh, scene, strain_field(scene, lambda0, lambdaR, p), mesh["meta"]["R"])
    term = model.terms[1]
    tri = term.verts[term.faces]
    tside = term.side[term.faces[:, 0]]
    states = [positions(mesh)]
    res = relax_newton(model, states[0], force_tol=1e-6, max_iter=200,
                       callback=lambda it, x: states.append(np.array(x)))
    assert len(states) > 3
    for xa, xb in zip(states[:-1], states[1:]):
        for sd in (1, -1):
            P = np.unique(tri[tside == sd])
            assert exact_toi(xa, xb, P, tri[tside == -sd]) == np.inf
        d = term.distances(xb)
        assert d[np.isfinite(d)].min() > 0
    assert res.success, res.message


def test_barrier_on_jagged_and_spiral_cuts(prof):
    """The shipped (jagged) faces: the over-closing point closes instead (faces apart, alpha >= 0
    up to the measurement's noise) where the paper's model over-closes; uncut meshes have no wall."""
    base = M.build_base_mesh(prof, 600, 7, 0, method="delaunay")
    mesh = M.apply_cut(base, "linear", 30.0)
    over = dict(lambda0=0.75, lambdaR=0.9, p=1.0)
    free, _ = RunSpec(over, {}, RELAX, {}).run(mesh)
    row, res = RunSpec(over, _scene(), RELAX, {}).run(mesh)
    term = build_model(mesh, _scene(), strain_field({}, **over), mesh["meta"]["R"]).terms[1]
    assert free["alpha_ratio"] < -0.1
    assert row["converged"], row["message"]
    d = term.distances(res.x)
    assert term.n_pairs > 30 and d[np.isfinite(d)].min() > 0 and row["alpha_ratio"] >= -0.02
    none = M.apply_cut(base, "none", 30.0)
    t = build_model(none, _scene(), strain_field({}, **over), none["meta"]["R"]).terms[1]
    x = positions(none)
    assert t.n_pairs == 0 and t.energy(x) == 0.0 and not t.gradient(x).any() and t.hessian(x).nnz == 0
    assert t.max_step(x, x) == 1.0
    spiral = M.apply_cut(base, "spiral", 30.0)
    t = build_model(spiral, _scene(), strain_field({}, **over), spiral["meta"]["R"]).terms[1]
    assert t.n_pairs > 30 and t.energy(positions(spiral)) == 0.0


def test_bench_contact_rule_runs_the_study(tmp_path):
    """`snakemake bench_contact` on a tiny grid: a row per (resolution, point, range) plus its
    baseline, the limit is the Richardson value of the two smallest ranges, and a point whose faces
    never come within range has the baseline's answer exactly."""
    import subprocess
    import sys
    from pathlib import Path

    import pandas as pd

    root = Path(__file__).resolve().parents[1]
    cfg = tmp_path / "c.yaml"
    cfg.write_text("benchmarks:\n  contact:\n    points_per_surface: [300]\n    distances: [0.25, 0.125]\n"
                   "    timed_distances: [0.125]\n    timing_rounds: 2\n")
    snake = str(Path(sys.executable).with_name("snakemake"))
    p = subprocess.run([snake, "--cores", "2", "--configfile", "config/test.yaml", str(cfg), "--directory",
                        str(tmp_path / "w"), "bench_contact"], cwd=root, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    out = tmp_path / "w" / "results" / "benchmarks" / "contact"
    runs, table = pd.read_parquet(out / "runs.parquet"), pd.read_parquet(out / "limit.parquet")
    assert (out / "convergence.png").stat().st_size > 10_000
    assert len(runs) == 4 * 3 and runs["converged"].all()
    # the baseline and the timed range solved timing_rounds (2) times, the fastest kept; 0.25 once
    rounds = dict(zip(runs["distance"].fillna(0), runs["timing_rounds"]))
    assert rounds == {0: 2, 0.125: 2, 0.25: 1}
    for pt, g in runs.groupby("point"):
        a = dict(zip(g["distance"].fillna(0), g["alpha_ratio"]))
        t = table[table["point"] == pt]
        assert np.allclose(t["limit"], 2 * a[0.125] - a[0.25])
        assert np.allclose(t["error"], t["alpha_ratio"] - t["limit"])
    opened = runs[runs["point"] == "open"]
    assert opened["alpha_ratio"].nunique() == 1 and (opened["contact_points"] == 0).all()


def _rigid_misfit(a, b):
    """Largest distance between states ``a`` and ``b`` once ``b`` is rigidly aligned on ``a``
    (Kabsch; the energy has no preferred frame), relative to ``a``'s extent."""
    pa, pb = a - a.mean(0), b - b.mean(0)
    U, _, Vt = np.linalg.svd(pb.T @ pa)
    Q = U @ np.diag([1, 1, np.linalg.det(U @ Vt)]) @ Vt
    return float(np.abs(pb @ Q - pa).max() / np.abs(pa).max())


def test_wall_steps_and_wall_preconditioner_keep_the_minimum(exact_mesh):
    """The Newton solver's wall steps (the wall's points alone, after an accepted step) and its
    wall-corrected preconditioner change the path only: the same minimum as without them; every
    state the callback sees -- wall steps' included -- has a lower energy than the one before
    and its faces apart (positive distance to the opposite wall); the wall steps are counted."""
    scene = _scene(0.03125)
    model = build_model(exact_mesh, scene, strain_field(scene, 0.75, 0.975, 1.0), exact_mesh["meta"]["R"])
    term = model.terms[1]
    states = [positions(exact_mesh)]
    a = relax_newton(model, states[0], force_tol=1e-8, callback=lambda it, x: states.append(np.array(x)))
    b = relax_newton(model, states[0], force_tol=1e-8, wall_steps=0, wall_preconditioner=False)
    assert a.success and b.success, (a.message, b.message)
    assert "wall steps" in a.message and "wall steps" not in b.message
    assert a.energy == pytest.approx(b.energy, rel=1e-11)
    assert _rigid_misfit(a.x, b.x) < 1e-5
    E = np.array([model.energy(x) for x in states])
    assert np.all(np.diff(E) < 0)
    for x in states:
        d = term.distances(x)
        assert d[np.isfinite(d)].min() > 0


def test_hessian_on_points_is_the_hessian_restricted_to_them(exact_mesh):
    """``Model.hessian_on(x, points)`` (springs with an end there, contact sliced) is the full
    Hessian's block on the points' unknowns, true and projected, at a state with contact pairs."""
    import scipy.sparse as sp

    scene = _scene(0.5)
    model = build_model(exact_mesh, scene, strain_field(scene, 0.8, 0.975, 1.0), exact_mesh["meta"]["R"])
    x = relax_newton(model, positions(exact_mesh), force_tol=1e-4).x
    x = x + np.random.default_rng(2).normal(scale=1e-3, size=x.shape)
    W = model.wall_points
    assert model.wall_active(x) and model.terms[1].hessian(x).nnz
    dof = (3 * W[:, None] + np.arange(3)).ravel()
    for projected in (False, True):
        full = sp.csr_matrix(model.hessian(x, projected=projected))[dof][:, dof]
        part = model.hessian_on(x, W, projected=projected)
        assert abs(part - full).max() <= 1e-13 * abs(full).max()


def test_secant_and_late_exact_curvature_keep_the_minimum(exact_mesh):
    """The solver's contact curvatures (secant after a CCD-capped step, exact below
    exact_contact_below) change the path only: the same minimum as the plain clamped iteration,
    reached with quadratic instead of linear convergence at the end."""
    scene = _scene(0.03125)
    model = build_model(exact_mesh, scene, strain_field(scene, 0.75, 0.975, 1.0), exact_mesh["meta"]["R"])
    runs = {}
    alone = dict(wall_steps=0, wall_preconditioner=False)   # the curvatures' effect alone
    for name, kw in (("default", {}), ("plain", dict(contact_secant=False, exact_contact_below=0.0))):
        hist = []
        res = relax_newton(model, positions(exact_mesh), force_tol=1e-8, log=hist.append, **kw, **alone)
        assert res.success, res.message
        f = np.array([float(h.split("max|F| ")[1].split(",")[0]) for h in hist if h.startswith("newton it")])
        runs[name] = res, f[1:] / f[:-1]
    (a, ra), (b, rb) = runs["default"], runs["plain"]
    assert a.energy == pytest.approx(b.energy, rel=1e-11)
    assert _rigid_misfit(a.x, b.x) < 1e-5
    assert ra[-2:].max() < 0.01               # quadratic: the exact Hessian at the end
    assert rb[-4:].min() > 0.1                # linear: the clamped pair blocks
    assert model.hessian(a.x, curvature="secant").nnz > model.terms[0].hessian(a.x).nnz


def test_curvature_is_ignored_without_contact(exact_mesh):
    model = build_model(exact_mesh, {}, strain_field({}, 0.8, 0.975, 1.0), exact_mesh["meta"]["R"])
    x = positions(exact_mesh) * 0.97
    for cv in ("secant", "exact"):
        assert (model.hessian(x, curvature=cv) != model.hessian(x)).nnz == 0


def test_overdamped_steps_are_capped_too():
    """The explicit flow with a step that would jump a wall through the other: with the contact's
    CCD every recorded state keeps the walls apart; the same term without ``max_step`` (control)
    lets them pass through."""
    from umbrella.solve.solvers import relax_overdamped

    x0, walls, mirror = _strips(k=4, gap=2.0)
    term = C.BarrierContact(walls, x0, dhat=0.2, kappa=1.0, ell=1.0)

    class NoCCD:   # the same energy, no step cap
        def __init__(self, t):
            self.t = t

        def __getattr__(self, name):
            if name == "max_step":
                raise AttributeError(name)
            return getattr(self.t, name)

    up = walls.side > 0
    for contact, expect_apart in ((term, True), (NoCCD(term), False)):
        model = _spring_model(x0, walls, mirror, contact)
        model.terms[0].k[len(_edges(walls.tri)):] = 20.0         # a pull that jumps y -> -0.6 y in one step
        seen = []
        seen = [x0]
        relax_overdamped(model, x0, dt=0.04, tol=1e-9, max_steps=30, check_every=10_000, record_every=1,
                         callback=lambda st, x: seen.append(np.array(x)))
        apart = all(exact_toi(xa, xb, np.flatnonzero(up), walls.tri[walls.tside < 0]) == np.inf
                    and exact_toi(xa, xb, np.flatnonzero(~up), walls.tri[walls.tside > 0]) == np.inf
                    for xa, xb in zip(seen[:-1], seen[1:]) if np.all(np.isfinite(xb)))
        assert apart == expect_apart


# ----------------------------------------------------------------------------- fixed pattern

def _path_spd(n, pairs, rng):
    """SPD matrix on the path graph of ``n`` points + the point ``pairs`` given, 3x3 blocks,
    diagonally dominant (long enough for a sparse analysis: each pair is outside the last)."""
    import scipy.sparse as sp

    G = sp.lil_matrix((n, n))
    for i, j in [(i, i + 1) for i in range(n - 1)] + pairs:
        G[i, j] = G[j, i] = 1
    B = sp.kron(G, np.ones((3, 3))).tocoo()
    A = sp.csr_matrix((rng.uniform(-0.1, 0.1, B.nnz), (B.row, B.col)), shape=(3 * n, 3 * n))
    A = A + A.T
    return (A + sp.diags(np.abs(A).sum(axis=1).A1 + 1.0)).tocsr()


def _clique(n, pts):
    """The boolean point graph (n x n) joining every two of ``pts`` (a reserve)."""
    import scipy.sparse as sp

    k = len(pts)
    return sp.csr_matrix((np.ones(k * k, bool), (np.repeat(pts, k), np.tile(pts, k))), shape=(n, n))


def test_reanalysis_reserves_the_pattern_to_come():
    """ShiftedFactoriser(reserve=...): the first analysis is of the matrix alone; a matrix whose
    pattern leaves it is re-analysed with the reserved point graph added, so a later matrix inside
    that graph needs no third analysis (without the reserve it does), and every solve is exact."""
    import scipy.sparse.linalg as spla

    from umbrella.solve.linalg import ShiftedFactoriser

    n = 400
    rng = np.random.default_rng(0)
    spd = functools.partial(_path_spd, n, rng=rng)
    reserve = _clique(n, [0, 100, 200, 300])
    mats = [spd([]), spd([(0, 200)]), spd([(100, 300), (0, 300), (100, 200)])]
    for res, analyses in ((lambda: reserve, [1, 2, 2]), (None, [1, 2, 3])):
        fz = ShiftedFactoriser(reserve=res)
        for A, k in zip(mats, analyses):
            solve, pd = fz(A, None, n)
            b = rng.normal(size=(n, 3))
            assert pd and fz.n_analyses == k
            assert np.allclose(solve(b).ravel(), spla.spsolve(A.tocsc(), b.ravel()), rtol=1e-10, atol=1e-12)


def test_matrices_inside_the_reserve_share_one_pattern(monkeypatch):
    """After the reserving re-analysis every matrix is stored on the reserved pattern (explicit
    zeros elsewhere), so the entries are mapped to the fronts once however often the pairs change;
    the factor is bit for bit that of the matrix itself; a pair outside the reserve (inside the
    fill) grows the pattern, and a matrix outside the fill gets a new analysis -- every solve exact."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    from umbrella.solve import cholesky
    from umbrella.solve.linalg import ShiftedFactoriser, _Pattern

    n = 400
    rng = np.random.default_rng(1)
    spd = functools.partial(_path_spd, n, rng=rng)
    maps = []
    real_map = cholesky.CholeskyAnalysis._numpy_map
    monkeypatch.setattr(cholesky.CholeskyAnalysis, "_numpy_map",
                        lambda self, *a: maps.append(1) or real_map(self, *a))
    reserve = _clique(n, [0, 100, 200, 300])
    fz = ShiftedFactoriser(reserve=lambda: reserve)
    fz(spd([]), None, n)
    inside = [spd([(0, 200)]), spd([(100, 300)]), spd([(0, 100), (200, 300)]), spd([(0, 300)])]
    for k, A in enumerate(inside):   # four patterns, the first leaves the springs' analysis
        solve, pd = fz(A, None, n)
        b = rng.normal(size=(n, 3))
        assert pd and np.allclose(solve(b).ravel(), spla.spsolve(A.tocsc(), b.ravel()), rtol=1e-10, atol=1e-12)
        if k == 0:
            before = len(maps)
    assert fz.n_analyses == 2
    assert len(maps) == before           # later patterns: no new map
    for A in inside:
        padded = fz._padded(A)
        assert padded.nnz > A.nnz and abs(padded - A).max() == 0.0
        b = rng.normal(size=3 * n)
        F1 = fz.analysis.factor(padded)
        x1 = F1.solve(b)
        assert np.array_equal(x1, fz.analysis.factor(A).solve(b))   # the same factor, bit for bit
    # a pair outside the reserve: the pattern grows by it, or a third analysis -- exact either way
    A = spd([(50, 250)])
    solve, pd = fz(A, None, n)
    b = rng.normal(size=(n, 3))
    assert pd and np.allclose(solve(b).ravel(), spla.spsolve(A.tocsc(), b.ravel()), rtol=1e-10, atol=1e-12)
    assert fz._pattern.embed(A) is not None
    # embedding refuses what lies outside
    P, A0 = _Pattern(reserve), spd([])
    assert P.embed(A0) is None   # the path's blocks are not in a 4-point clique's pattern
    with pytest.raises(ValueError, match="shape"):
        P.embed(sp.identity(9, format="csr"))


def test_contact_solve_analyses_once_more_than_the_baseline(exact_mesh):
    """An over-closing contact solve: pairs come and go at many steps, yet the Cholesky is
    analysed at most twice (the springs' pattern, then once with every wall pair reserved)."""
    from umbrella.bench.timing import PhaseTimer

    over = dict(lambda0=0.8, lambdaR=0.975, p=1.0)
    model = build_model(exact_mesh, _scene(0.0625), strain_field({}, **over), exact_mesh["meta"]["R"])
    timer = PhaseTimer()
    seen = []
    term = model.terms[1]
    res = relax_newton(model, positions(exact_mesh), force_tol=1e-6, timer=timer,
                       callback=lambda it, x: seen.append(len(term._collisions(x)[1])))
    assert res.success, res.message
    assert len(set(seen) - {0}) > 2          # the collision set changed several times
    assert timer.n["analysis"] <= 2, timer.n


def test_without_couplings_drops_exactly_the_entries_between_faces():
    """linalg.without_couplings(A, dofs, labels) is A with the entries between two of ``dofs`` of
    different labels set to structural zeros (against the dense mask), every other entry kept."""
    import scipy.sparse as sp

    from umbrella.solve.linalg import without_couplings

    rng = np.random.default_rng(4)
    for _ in range(40):
        N = int(rng.integers(4, 40))
        M = sp.random(N, N, density=0.3, random_state=int(rng.integers(2**31)), format="csr")
        A = (M + M.T).tocsr()
        dofs = np.sort(rng.choice(N, int(rng.integers(0, N)), replace=False))
        labels = rng.choice([-1, 1], len(dofs))
        lab = np.zeros(N)
        lab[dofs] = labels
        on = np.zeros(N, bool)
        on[dofs] = True
        across = on[:, None] & on[None, :] & (lab[:, None] != lab[None, :])
        B = without_couplings(A, dofs, labels)
        B.check_format(full_check=True)
        dense = A.toarray()
        assert np.array_equal(B.toarray(), np.where(across, 0.0, dense))
        assert B.nnz == A.nnz - int((across & (dense != 0)).sum())


def test_factor_without_pairs_keeps_the_minimum_and_the_springs_analysis(exact_mesh, prof):
    """A closing wound's solve with its factorisations left without the pairs across the cut
    (factor_without_pairs, the default) and with the true matrices factorised: the same minimum,
    with and without the exact pair curvature at the end. What the factor leaves out is exactly
    the barrier's entries between opposite faces; no spring joins the faces, and what is left
    lies on the springs' pattern: the springs' symbolic analysis factorises it (the true matrix
    needs a second, with the pairs)."""
    import scipy.sparse as sp

    from umbrella.solve.linalg import ShiftedFactoriser, point_dofs, shifted_free, without_couplings

    over = dict(lambda0=0.8, lambdaR=0.975, p=1.0)
    model = build_model(exact_mesh, _scene(0.03125), strain_field({}, **over), exact_mesh["meta"]["R"])
    runs = []
    for kw in (dict(), dict(factor_without_pairs=False), dict(exact_contact_below=0.0),
               dict(exact_contact_below=0.0, factor_without_pairs=False)):
        res = relax_newton(model, positions(exact_mesh), force_tol=1e-8, **kw)
        assert res.success, res.message
        runs.append(res)
    for res, on in zip(runs, (True, False, True, False)):
        assert ("without the pairs across the cut" in res.message) == on, res.message
        assert res.energy == pytest.approx(runs[1].energy, rel=1e-11)
        assert _rigid_misfit(res.x, runs[1].x) < 1e-5
    # a mesh where a factor without the pairs is indefinite (a compressed spring), so the true
    # Hessian is taken as indefinite unfactorised and the projected one is factorised without its
    # pairs: the same minimum too, every accepted state lower in energy than the one before
    other = M.apply_cut(M.build_base_mesh(prof, 300, 0, 0, method="delaunay"), "linear", 30.0,
                        cut_faces="exact", profiles=prof)
    m2 = build_model(other, _scene(0.03125), strain_field({}, **over), other["meta"]["R"])
    log, states = [], [positions(other)]
    a = relax_newton(m2, states[0], force_tol=1e-8, log=log.append, callback=lambda it, x: states.append(x.copy()))
    b = relax_newton(m2, states[0], force_tol=1e-8, factor_without_pairs=False)
    assert a.success and b.success, (a.message, b.message)
    assert any("true Hessian indefinite (without the pairs), projected, factorised without the pairs" in line
               for line in log), log
    assert a.energy == pytest.approx(b.energy, rel=1e-11) and _rigid_misfit(a.x, b.x) < 1e-5
    assert all(m2.energy_change(x0, x1) < 0 for x0, x1 in zip(states, states[1:]))   # Armijo's own measure
    x = runs[0].x
    W, faces = model.wall_points, model.wall_faces
    assert model.wall_active(x) and len(np.unique(faces)) == 2
    springs, barrier = (sp.csr_matrix(t.hessian(x)) for t in model.terms)
    S, B = springs.toarray(), barrier.toarray()
    side = np.zeros(model.n)
    side[W] = faces
    on = np.zeros(model.n, bool)
    on[W] = True
    pt = np.arange(3 * model.n) // 3
    across = on[pt][:, None] & on[pt][None, :] & (side[pt][:, None] != side[pt][None, :])
    assert np.abs(B[across]).max() > 0 and not S[across].any()
    A0 = without_couplings(springs + barrier, point_dofs(W), np.repeat(faces, 3))
    assert np.array_equal(A0.toarray(), S + np.where(across, 0.0, B))
    pattern = springs.copy()
    pattern.data[:] = 1.0
    assert (abs(A0) > 0).multiply(pattern).nnz == A0.nnz   # inside the springs' stored pattern
    shift = 1e-3 * springs.diagonal().mean()
    fz = ShiftedFactoriser()
    for mat, analyses in ((springs, 1), (A0, 1), (springs + barrier, 2)):
        _, pd = fz(shifted_free(mat, shift), None, model.n)
        assert pd and fz.n_analyses == analyses
