"""Every fit term's analytic Jacobian against central finite differences (frozen correspondences)."""

import numpy as np
import pytest
import scipy.sparse as sp

from toolkit.fit import terms as T
from toolkit.geometry import mesh_edges



def _state(model, rng, scale=0.4):
    pose = rng.normal(size=(24, 3)) * scale
    pose[2] = 1e-8
    return T.BodyState(pose, rng.normal(size=3) * 0.1, rng.normal(size=model.n_betas),
                       rng.normal(size=(model.n_vertices, 3)) * 0.01)


def _fd_check(model, state, residual_fn, h=1e-6):
    """Compare a term's Jg / JD with central differences of residual_fn(state) -> r."""
    lin = residual_fn(state)
    x0 = state.globals_vector()
    P = x0.size
    if lin.Jg is not None:
        fd = np.zeros((len(lin.r), P))
        for p in range(P):
            e = np.zeros(P)
            e[p] = h
            fd[:, p] = (residual_fn(state.with_step(e, None)).r - residual_fn(state.with_step(-e, None)).r) / (2 * h)
        assert np.abs(lin.Jg - fd).max() <= 1e-5 * max(np.abs(fd).max(), 1e-12)
    if lin.JD is not None:
        n = model.n_vertices
        JD = lin.JD.toarray()
        fd = np.zeros_like(JD)
        for c in range(3 * n):
            dD = np.zeros(3 * n)
            dD[c] = h
            fd[:, c] = (residual_fn(state.with_step(np.zeros(P), dD.reshape(n, 3))).r
                        - residual_fn(state.with_step(np.zeros(P), -dD.reshape(n, 3))).r) / (2 * h)
        assert np.abs(JD - fd).max() <= 1e-5 * max(np.abs(fd).max(), 1e-12)
        # the per-coordinate bound: C0 (x) I_3 - JD^T JD is positive semi-definite
        C0 = np.diag(lin.C0) if isinstance(lin.C0, np.ndarray) else lin.C0.toarray()
        C = np.kron(C0, np.eye(3)) - JD.T @ JD
        assert np.linalg.eigvalsh(C).min() > -1e-9 * max(np.abs(C).max(), 1e-3)
    return lin


@pytest.fixture
def setup(random_model):
    rng = np.random.default_rng(0)
    model = random_model(n=30, n_betas=3)
    return model, _state(model, rng), rng


def test_skin_residuals(setup):
    model, state, rng = setup
    S = 40
    face = rng.integers(0, len(model.f), S)
    bary = rng.dirichlet(np.ones(3), S)
    normal = rng.normal(size=(S, 3))
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    pts = rng.normal(size=(S, 3))
    sw = rng.random(S)
    _fd_check(model, state, lambda st: T.skin_residuals(st.linearise(model), model.f, pts, face, bary, normal, sw))


def test_vertex_plane_and_cloth_terms(setup):
    model, state, rng = setup
    n = model.n_vertices
    idx = rng.choice(n, 12, replace=False)
    q = rng.normal(size=(12, 3))
    nn = rng.normal(size=(12, 3))
    nn /= np.linalg.norm(nn, axis=1, keepdims=True)
    sw = rng.random(12)
    _fd_check(model, state, lambda st: T.vertex_plane_residuals(st.linearise(model), "x", idx, q, nn, sw))
    body = state.linearise(model)
    targets = body.vertices + rng.normal(size=(n, 3)) * 0.01
    normals = rng.normal(size=(n, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    cloth = rng.random(n) < 0.7
    fit_w = rng.random(n)
    out, fit = T.cloth_terms(body, targets, normals, cloth, fit_w, 100.0, 3.0, 0.01)
    side = np.einsum("ic,ic->i", normals, body.vertices - targets)
    assert np.all(side[np.isin(np.arange(n), np.flatnonzero(cloth & (side > 0)))] > 0)
    assert len(out.r) + len(fit.r) == cloth.sum()
    # energy: weights / N times the squared plane distances in units
    d = side / 0.01
    assert np.isclose(out.energy, 100.0 / n * (d[cloth & (side > 0)] ** 2).sum())
    assert np.isclose(fit.energy, 3.0 / n * (fit_w * d ** 2)[cloth & (side <= 0)].sum())
    assert np.isclose(out.energy + fit.energy, (out.r @ out.r) + (fit.r @ fit.r))


def test_coupling_term(setup):
    model, state, rng = setup
    edges = mesh_edges(model.f)
    K = T.coupling_operator(model.n_vertices, edges, rng.random(len(edges)), rng.random(model.n_vertices))
    lin = _fd_check(model, state, lambda st: T.coupling_term(st.D, K))
    assert np.allclose(lin.C0.toarray(), (K.T @ K).toarray())


def test_priors_and_joints(setup):
    model, state, rng = setup
    sigma = rng.random((24, 3)) + 0.2
    free = np.ones(24, bool)
    free[0] = False
    _fd_check(model, state, lambda st: T.prior_terms(st, sigma, 0.1, free, False)[0])
    _fd_check(model, state, lambda st: T.prior_terms(st, sigma, 0.1, free, False)[1])
    joints = rng.normal(size=(24, 3))
    valid = rng.random(24) < 0.8
    _fd_check(model, state, lambda st: T.joint_residuals(st.linearise(model), model.J_regressor, joints, valid, 0.01))


def test_geman_mcclure_weight_is_derivative():
    e = np.linspace(-0.1, 0.1, 21)
    h = 1e-7
    rho, w = T.geman_mcclure(e, 0.02)
    drho = (T.geman_mcclure(e + h, 0.02)[0] - T.geman_mcclure(e - h, 0.02)[0]) / (2 * h)
    assert np.allclose(2 * e * w, drho, atol=1e-8)
    assert np.all(rho <= e ** 2 + 1e-15) and rho.max() < 0.02 ** 2


def test_skin_term_energy_and_reverse(setup):
    from toolkit.geometry import MeshQuery, vertex_normals

    model, state, rng = setup
    body = state.linearise(model)
    pts = body.vertices[:10] + vertex_normals(body.vertices, model.f)[:10] * 0.003
    lin = T.skin_term(body, model.f, pts, 100.0, 0.02, 0.01)
    dist = MeshQuery(body.vertices, model.f).closest(pts).dist / 0.01
    assert len(lin.r) == 10
    assert np.isclose(lin.energy, 100.0 / 10 * (4 * dist ** 2 / (4 + dist ** 2)).sum())
    # IRLS residuals never exceed the plane distance, and match it where the closest point is inside a face
    assert np.all(np.abs(lin.r) <= np.sqrt(100.0 / 10) * dist + 1e-12)


def test_normal_gated_terms_rescored_at_another_scale_charge_their_outliers(setup):
    """energy_at(sigma) of a term with a normal gate equals that term computed at sigma: the pairs the gate
    made outliers cost sigma^2 there too (the annealing compares a trial's energy with this estimate)."""
    from toolkit.geometry import vertex_normals

    model, state, rng = setup
    body = state.linearise(model)
    vn = vertex_normals(body.vertices, model.f)
    pts = body.vertices[::7] + rng.normal(size=(len(body.vertices[::7]), 3)) * 0.01
    pn = vn[::7].copy()
    pn[::3] *= -1  # a third of the points face the other way: the gate makes them outliers
    for make in (lambda sg: T.skin_term(body, model.f, pts, 100.0, sg, 0.01, pn, 0.0),
                 lambda sg: T.skin_vertex_term(body, vn, pts, 100.0, sg, 0.01, pn, 0.0)):
        coarse, fine = make(0.05), make(0.01)
        assert not coarse.robust[2].all()
        assert np.isclose(coarse.energy_at(0.01 / 0.01), fine.energy, rtol=1e-12)
        assert np.isclose(fine.energy_at(0.05 / 0.01), coarse.energy, rtol=1e-12)


def _cloth_around(model, state, rng):
    """The linearised body, cloth points near each vertex (N, 3) with random unit normals (N, 3), fit weights (N,)."""
    n = model.n_vertices
    body = state.linearise(model)
    targets = body.vertices + rng.normal(size=(n, 3)) * 0.01
    normals = rng.normal(size=(n, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return body, targets, normals, rng.random(n)


def test_robust_fit_term_gradient_and_energy(setup):
    """With a Geman-McClure E_fit the IRLS residuals give the robust energy's exact gradient (2 Jg^T r)."""
    model, state, rng = setup
    n = model.n_vertices
    body, targets, normals, fit_w = _cloth_around(model, state, rng)
    cloth = np.ones(n, bool)

    def fit_of(st):
        return T.cloth_terms(st.linearise(model), targets, normals, cloth, fit_w, 100.0, 3.0, 0.01, 0.004)[1]

    fit = fit_of(state)
    quad = T.cloth_terms(body, targets, normals, cloth, fit_w, 100.0, 3.0, 0.01)[1]
    side = np.einsum("ic,ic->i", normals, body.vertices - targets)
    inside = side <= 0
    assert len(fit.r) == inside.sum() > 0
    rho = T.geman_mcclure(side[inside] / 0.01, 0.4)[0]
    assert np.isclose(fit.energy, (3.0 / n * fit_w[inside] * rho).sum())
    assert fit.energy < quad.energy
    x0, h = state.globals_vector(), 1e-6
    grad = np.zeros(x0.size)
    for p in range(x0.size):
        e = np.zeros(x0.size)
        e[p] = h
        grad[p] = (fit_of(state.with_step(e, None)).energy - fit_of(state.with_step(-e, None)).energy) / (2 * h)
    assert np.allclose(2 * fit.Jg.T @ fit.r, grad, rtol=1e-4, atol=1e-8 * np.abs(grad).max())


def test_fit_term_takes_a_robust_scale_per_vertex(setup):
    """E_fit with a scale per vertex: each vertex's Geman-McClure cost at its own scale; one scale given for
    every vertex is the same as that scale alone."""
    model, state, rng = setup
    n = model.n_vertices
    body, targets, normals, fit_w = _cloth_around(model, state, rng)
    cloth = np.ones(n, bool)
    sigma = np.where(rng.random(n) < 0.5, 0.002, 0.01)
    fit = T.cloth_terms(body, targets, normals, cloth, fit_w, 100.0, 3.0, 0.01, sigma)[1]
    side = np.einsum("ic,ic->i", normals, body.vertices - targets)
    inside = side <= 0
    rho = T.geman_mcclure(side[inside] / 0.01, sigma[inside] / 0.01)[0]
    assert np.isclose(fit.energy, (3.0 / n * fit_w[inside] * rho).sum())
    one = T.cloth_terms(body, targets, normals, cloth, fit_w, 100.0, 3.0, 0.01, np.full(n, 0.004))[1]
    ref = T.cloth_terms(body, targets, normals, cloth, fit_w, 100.0, 3.0, 0.01, 0.004)[1]
    assert np.isclose(one.energy, ref.energy) and np.allclose(one.r, ref.r)
    assert not np.isclose(fit.energy, ref.energy)


def test_fit_scales_per_body_part():
    from toolkit.body.model import load_model
    from toolkit.body.parts import semantic_groups
    from toolkit.errors import UnderclothError
    from toolkit.fit.objective import fit_scales

    model = load_model("test")
    groups = semantic_groups(model)
    s = {"fit_sigma_m": 0.002, "fit_sigma_part_m": {"forearms": 0.01, "hands": 0.001}}
    sigma = fit_scales(model, s)
    assert np.all(sigma[groups["forearms"]] == 0.01) and np.all(sigma[groups["hands"]] == 0.002)
    assert np.all(sigma[~groups["forearms"]] == 0.002)
    assert fit_scales(model, {"fit_sigma_m": None, "fit_sigma_part_m": {"forearms": 0.01}}) is None
    with pytest.raises(UnderclothError, match="fit_sigma_part_m"):
        fit_scales(model, {"fit_sigma_m": 0.002, "fit_sigma_part_m": {"elbows": 0.01}})


def test_globals_only_terms_leave_out_the_template_block(setup):
    model, state, rng = setup
    body = state.linearise(model, with_template=False)
    idx = rng.choice(model.n_vertices, 12, replace=False)
    q, nn = rng.normal(size=(12, 3)), rng.normal(size=(12, 3))
    sw = rng.random(12)
    lin = T.vertex_plane_residuals(body, "x", idx, q, nn, sw)
    ref = T.vertex_plane_residuals(state.linearise(model), "x", idx, q, nn, np.ones(12))
    assert lin.JD is None and lin.C0 is None and ref.JD is not None
    assert np.allclose(lin.Jg, sw[:, None] * ref.Jg)


def test_template_only_step_lowers_the_linearised_energy(setup):
    from toolkit.fit.solver import solve_step

    model, state, rng = setup
    n = model.n_vertices
    body = state.linearise(model, with_globals=False)
    edges = mesh_edges(model.f)
    K = T.coupling_operator(n, edges, np.full(len(edges), 0.1), np.full(n, 0.01))
    idx = rng.choice(n, 20, replace=False)
    q, nn = rng.normal(size=(20, 3)), rng.normal(size=(20, 3))
    nn /= np.linalg.norm(nn, axis=1, keepdims=True)
    terms = [T.vertex_plane_residuals(body, "x", idx, q, nn, np.ones(20)), T.coupling_term(state.D, K)]
    assert terms[0].Jg is None
    P = state.globals_vector().size
    dx, dD, pred = solve_step(terms, P, n, np.zeros(P, bool), True)
    assert np.all(dx == 0) and pred > 0
    before = sum(t.r @ t.r for t in terms)
    after = sum(np.sum((t.r + t.JD @ dD.reshape(-1)) ** 2) for t in terms)
    assert after < before - 0.5 * pred


def test_cloth_terms_leave_out_cloth_facing_away(setup):
    """With body normals and a minimum dot product, vertices whose normal opposes their cloth point's get
    neither E_outside nor E_fit; the others are as without the test."""
    model, state, rng = setup
    n = model.n_vertices
    body, targets, normals, fit_w = _cloth_around(model, state, rng)
    body_normals = np.where(rng.random(n)[:, None] < 0.5, normals, -normals)
    cloth = np.ones(n, dtype=bool)
    facing = np.einsum("ic,ic->i", body_normals, normals) > 0
    gated = T.cloth_terms(body, targets, normals, cloth, fit_w, 100.0, 3.0, 0.01, None, body_normals, 0.0)
    only = T.cloth_terms(body, targets, normals, facing, fit_w, 100.0, 3.0, 0.01)
    assert 0 < facing.sum() < n and sum(len(t.r) for t in gated) == facing.sum()
    for g, o in zip(gated, only):
        assert np.allclose(g.r, o.r) and np.isclose(g.energy, o.energy)
    plain = T.cloth_terms(body, targets, normals, cloth, fit_w, 100.0, 3.0, 0.01, None, body_normals, None)
    assert sum(len(t.r) for t in plain) == n


def test_joint_limits_penalise_only_beyond_the_limits():
    """Zero inside the limits (rest pose); a knee bent backwards costs its overshoot; an arm pointing across
    the body and a leg raised high cost their half-spaces; the Jacobian matches finite differences."""
    from scipy.spatial.transform import Rotation

    from toolkit.body.limbs import joint_limits, minimal_rotation, unit
    from toolkit.body.model import load_model
    from toolkit.specs import load_spec

    model = load_model("test")
    lim = joint_limits(list(model.joint_names), model.parents, model.rest_joints(),
                       load_spec("buff")["solver"]["pose_search"]["limbs"])
    assert sorted(l.name for l in lim.limbs) == ["left_arm", "left_leg", "right_arm", "right_leg"]
    free = np.ones(24, bool)
    free[0] = False
    state = T.BodyState(np.zeros((24, 3)), np.zeros(3), np.zeros(model.n_betas), np.zeros((model.n_vertices, 3)))
    assert T.limit_term(state, lim, 0.1, 0.01, free).energy == 0.0
    knee = next(l for l in lim.limbs if l.name == "left_leg")
    back = state.copy()
    back.pose[knee.mid] = -(knee.phi0 + 0.2) * knee.h0
    assert np.isclose(T.limit_term(back, lim, 0.1, 0.01, free).energy, 0.1 * (0.2 / 0.01) ** 2)
    held = free.copy()
    held[knee.mid] = False
    assert T.limit_term(back, lim, 0.1, 0.01, held).energy == 0.0
    rng = np.random.default_rng(4)
    wild = T.BodyState(rng.normal(size=(24, 3)) * 0.3, np.zeros(3), np.zeros(model.n_betas),
                       np.zeros((model.n_vertices, 3)))
    arm, leg = (next(l for l in lim.limbs if l.name == n) for n in ("left_arm", "right_leg"))
    for limb, u in ((arm, [-0.9, -0.4, 0.2]), (leg, [0.0, 0.8, 0.6])):
        wild.pose[limb.root] = Rotation.from_matrix(minimal_rotation(limb.u0, unit(np.array(u)))).as_rotvec()[0]
    wild.pose[knee.mid] = -(knee.phi0 + 0.2) * knee.h0 + 0.05 * rng.normal(size=3)
    lin = T.limit_term(wild, lim, 0.1, 0.01, free)
    assert np.count_nonzero(lin.r) == 3
    _fd_check(model, wild, lambda st: T.limit_term(st, lim, 0.1, 0.01, free))


@pytest.mark.parametrize("with_D", [False, True])
def test_step_over_some_globals_equals_the_dense_solve_of_every_column(with_D, random_model):
    """The solver assembles the normal equations over the free globals alone, the terms computing only those
    Jacobian columns: the same step as every column's Jacobian sliced and the damped system solved densely."""
    from toolkit.fit.solver import solve_step

    rng = np.random.default_rng(2)
    model = random_model(n=30, n_betas=3)
    state = _state(model, rng)
    n, P = model.n_vertices, state.globals_vector().size
    edges = mesh_edges(model.f)
    K = T.coupling_operator(n, edges, np.full(len(edges), 0.1), np.full(n, 0.01))
    idx = rng.choice(n, 25, replace=False)
    q, nn = rng.normal(size=(25, 3)), rng.normal(size=(25, 3))
    nn /= np.linalg.norm(nn, axis=1, keepdims=True)
    free = np.zeros(P, dtype=bool)
    free[rng.choice(P - 6, 20, replace=False)] = True
    free[-6:] = True  # some translation and beta
    joints = rng.normal(size=(24, 3))

    def terms():
        body = state.linearise(model)
        return [T.vertex_plane_residuals(body, "x", idx, q, nn, np.ones(25)),
                T.joint_residuals(body, model.J_regressor, joints, np.ones(24, bool), 0.1),
                *T.prior_terms(state, np.full((24, 3), 0.3), 1.0, np.ones(24, bool), False),
                T.coupling_term(state.D, K)]
    mu, mu_D = 0.01, 1e-9
    dx, dD, _ = solve_step(terms(), P, n, free, with_D, damping=mu, damping_D=mu_D)
    whole = terms()
    f = np.flatnonzero(free)
    J = np.concatenate([t.Jg[:, f] if t.Jg is not None else np.zeros((len(t.r), len(f))) for t in whole])
    r = np.concatenate([t.r for t in whole])
    A = J.T @ J
    A += mu * np.diag(np.diag(A)) + 1e-12 * np.eye(len(f))
    if not with_D:
        assert dD is None
        assert np.allclose(dx[f], -np.linalg.solve(A, J.T @ r), rtol=1e-9, atol=1e-12)
        assert np.all(dx[~free] == 0)
        return
    JD = sp.vstack([t.JD if t.JD is not None else sp.csr_matrix((len(t.r), 3 * n)) for t in whole]).toarray()
    C0 = sum((sp.diags(t.C0) if isinstance(t.C0, np.ndarray) else t.C0).toarray()
             for t in whole if t.C0 is not None)
    C = C0 + np.eye(n) * (mu_D * C0.diagonal().max() + 1e-30)
    M = np.block([[A, J.T @ JD], [JD.T @ J, np.kron(C, np.eye(3))]])
    want = -np.linalg.solve(M, np.concatenate([J.T @ r, JD.T @ r]))
    assert np.allclose(dx[f], want[:len(f)], rtol=1e-7, atol=1e-10)
    assert np.allclose(dD.reshape(-1), want[len(f):], rtol=1e-7, atol=1e-10)


def test_a_term_with_some_jacobian_columns_gives_no_others(setup):
    model, state, rng = setup
    body = state.linearise(model)
    lin = T.vertex_plane_residuals(body, "x", np.arange(5), rng.normal(size=(5, 3)), np.eye(3)[[0, 1, 2, 0, 1]],
                                   np.ones(5))
    cols = np.array([3, 4, 5, 72])
    assert np.array_equal(lin.globals_jacobian(cols), lin.globals_jacobian(cols.copy()))
    with pytest.raises(ValueError, match="other global columns"):
        lin.globals_jacobian(None)
