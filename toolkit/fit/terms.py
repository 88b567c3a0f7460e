"""Energy terms of the single-frame objective, each as residuals plus an analytic Jacobian.

Parametrisation: globals x = [pose 3 J | translation 3 | beta B] and a per-vertex
displacement D (N, 3) with T_Est = T(beta) + D, so M(beta, 0) = T(beta) and the
coupling term acts on D alone (a bijective change of variables of the paper's
(T_Est, beta): same minimiser).

Every term returns a `TermLin`: residuals r with everything folded in (the
term's weight lambda, the normalisation 1 / count, the length unit, robust IRLS
weights), so that its linearised energy is sum(r ** 2); `Jg` (M, P) dense =
dr/dx, `JD` (M, 3 N) sparse = dr/dD (column 3 n + a), and `C0` (N, N) sparse
or a diagonal (N,) with JD^T JD <= C0 (x) I_3: the per-coordinate bound the solver factorises
once for x, y and z. `energy` is the term's true (robust) value at the state.
Lengths are metres; residuals are divided by `unit` (metres per unit length).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import partial

import numpy as np
import scipy.sparse as sp

from toolkit.body.jacobians import BodyJacobian, body_jacobian, left_jacobian_so3
from toolkit.body.lbs import rodrigues
from toolkit.body.model import BodyModel
from toolkit.geometry import MeshQuery, PointIndex, outside_mask


class TermLin:
    """One linearised term: r (M,), Jg (M, P) or None, JD csr (M, 3 N) or None, C0 csr (N, N) or its
    diagonal (N,) or None, energy (float, weighted true value), name, robust (scale, distances (M,), kept
    (M,) bool or None: False where a normal gate made the pair an outlier) of a Geman-McClure term. The
    Jacobians are given, or computed by `jacobians(columns) -> (Jg over those global columns (None: all),
    JD, C0)` on first use, so that a trial state the solver rejects (or the last one, which takes no step)
    costs only its residuals, and a step over some globals only their columns (`globals_jacobian`)."""

    def __init__(self, name: str, r: np.ndarray, Jg: np.ndarray | None = None, JD: sp.csr_matrix | None = None,
                 C0: sp.csr_matrix | np.ndarray | None = None, energy: float = 0.0,
                 robust: tuple[float, np.ndarray, np.ndarray | None] | None = None,
                 jacobians: Callable[[np.ndarray | None], tuple] | None = None):
        self.name, self.r, self.energy, self.robust = name, r, energy, robust
        self._blocks, self._jacobians, self._columns = (Jg, JD, C0), jacobians, None

    def _block(self, i: int, columns: np.ndarray | None = None):
        if self._jacobians is not None:
            self._blocks, self._columns, self._jacobians = self._jacobians(columns), columns, None
        return self._blocks[i]

    def globals_jacobian(self, columns: np.ndarray | None) -> np.ndarray | None:
        """(M, C) the columns (C,) of Jg (None: all, (M, P)); a term computing its Jacobians on first use
        computes only those columns, and can then give no others."""
        Jg = self._block(0, columns)
        if Jg is None or _same_columns(columns, self._columns):
            return Jg
        if self._columns is None:
            return Jg[:, columns]
        raise ValueError(f"{self.name}: Jacobian computed for other global columns")

    @property
    def Jg(self) -> np.ndarray | None:
        return self.globals_jacobian(None)

    @property
    def JD(self) -> sp.csr_matrix | None:
        return self._block(1)

    @property
    def C0(self) -> sp.csr_matrix | np.ndarray | None:
        return self._block(2)

    def energy_at(self, sigma_units: float) -> float:
        """The term's energy with another Geman-McClure scale (robust terms; others unchanged); gated-out
        pairs cost sigma^2 at that scale, as the term itself charges them."""
        if self.robust is None:
            return self.energy
        scale, d, kept = self.robust
        rho = geman_mcclure(d, sigma_units)[0]
        if kept is not None:
            rho = np.where(kept, rho, sigma_units**2)
        return scale * float(rho.sum())


def _same_columns(a: np.ndarray | None, b: np.ndarray | None) -> bool:
    return a is b or (a is not None and b is not None and np.array_equal(a, b))


@dataclass
class BodyState:
    """Unknowns of a frame: pose (J, 3), trans (3,), beta (B,), displacement D (N, 3) of T_Est from T(beta)."""

    pose: np.ndarray
    trans: np.ndarray
    beta: np.ndarray
    D: np.ndarray

    def copy(self) -> "BodyState":
        return BodyState(self.pose.copy(), self.trans.copy(), self.beta.copy(), self.D.copy())

    def globals_vector(self) -> np.ndarray:
        """x = [pose | trans | beta] (P,)."""
        return np.concatenate([self.pose.ravel(), self.trans, self.beta])

    def with_step(self, dx: np.ndarray, dD: np.ndarray | None) -> "BodyState":
        """The state moved by dx (P,) on the globals and dD (N, 3) on the displacement."""
        npose = self.pose.size
        return BodyState(self.pose + dx[:npose].reshape(self.pose.shape), self.trans + dx[npose:npose + 3],
                         self.beta + dx[npose + 3:], self.D if dD is None else self.D + dD)

    def template(self, model: BodyModel) -> np.ndarray:
        """T_Est = T(beta) + D (N, 3)."""
        return model.rest_shape(self.beta) + self.D

    def linearise(self, model: BodyModel, with_globals: bool = True, with_template: bool = True) -> BodyJacobian:
        """Posed vertices of T_Est and their Jacobians (beta columns include the rest shape's shift);
        with_globals / with_template False leave out the global / template block of the terms."""
        return body_jacobian(model, self.pose, self.trans, self.beta, self.template(model), beta_moves_template=True,
                             with_globals=with_globals, with_template=with_template)


def geman_mcclure(e: np.ndarray, sigma: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Scaled Geman-McClure rho(e) = sigma^2 e^2 / (sigma^2 + e^2) (~ e^2 near 0) and its IRLS weight rho'(e) / 2e."""
    s2 = sigma * sigma
    d = s2 + e * e
    return s2 * e * e / d, (s2 / d) ** 2


def _vertex_rows_to_jacobians(body: BodyJacobian, coef: np.ndarray, vert: np.ndarray, normal: np.ndarray,
                              columns: np.ndarray | None = None):
    """Jacobians of residuals r_m = sum_k coef[m, k] normal[m] . v[vert[m, k]] (M, K): Jg (M, P), or its
    global columns (C,) (M, C) (None without body.d_globals), JD csr (M, 3 N) and its per-coordinate
    diagonal bound C0 (N,) (both None without body.with_template)."""
    m, k = vert.shape
    n = body.d_template.shape[0]
    cn = coef[:, :, None] * normal[:, None, :]  # (M, K, 3)
    Jg = None
    d_globals = body.globals_columns(columns)
    if d_globals is not None:
        # a sparse (M, 3 N) row operator times the dense vertex Jacobians: ~2.5x faster than gathering
        # d_globals[vert] (M, K, 3, P) and contracting it with einsum
        cols = (3 * vert[:, :, None] + np.arange(3)).reshape(-1)
        M = sp.csr_matrix((cn.reshape(-1), cols, np.arange(0, 3 * k * m + 1, 3 * k)), shape=(m, 3 * n))
        Jg = M @ d_globals.reshape(3 * n, -1)
    if not body.with_template:
        return Jg, None, None
    cols = (3 * vert[:, :, None] + np.arange(3)).reshape(-1)
    jd = np.einsum("mka,mkab->mkb", cn, body.d_template[vert]).reshape(-1)
    JD = sp.csr_matrix((jd, cols, np.arange(0, 3 * k * m + 1, 3 * k)), shape=(m, 3 * n))
    return Jg, JD, _diag_bound(coef, vert, n)


def _diag_bound(coef: np.ndarray, vert: np.ndarray, n: int) -> np.ndarray:
    """C0 = diag(sum_m |coef_mi| sum_k |coef_mk|) (N,): bounds JD^T JD since every blended rotation has norm <= 1."""
    a = np.abs(coef)
    return np.bincount(vert.ravel(), weights=(a * a.sum(1, keepdims=True)).ravel(), minlength=n)


def skin_residuals(body: BodyJacobian, faces: np.ndarray, points: np.ndarray, face: np.ndarray,
                   bary: np.ndarray, normal: np.ndarray, sqrt_w: np.ndarray, energy: float = 0.0) -> TermLin:
    """Point-to-plane residuals of scan points (S, 3) to their closest body faces (S,), frozen
    barycentrics (S, 3) and normals (S, 3): r_s = sqrt_w_s n_s . (p_s - sum_k bary_sk v_k)."""
    vert = faces[face]
    v = body.vertices
    c = np.einsum("sk,skc->sc", bary, v[vert])
    r = sqrt_w * np.einsum("sc,sc->s", normal, points - c)
    coef = -sqrt_w[:, None] * bary
    return TermLin("skin", r, energy=energy, jacobians=partial(_vertex_rows_to_jacobians, body, coef, vert, normal))


def _normal_gate(rho: np.ndarray, w_irls: np.ndarray, n_a: np.ndarray | None, n_b: np.ndarray, min_dot: float,
                 sigma_units: float):
    """Pairs whose normals n_a, n_b (M, 3) disagree (dot <= min_dot) count as outliers: cost sigma^2, weight 0.
    Returns rho, w_irls and the kept mask (M,) bool (None without n_a)."""
    if n_a is None:
        return rho, w_irls, None
    ok = np.einsum("ic,ic->i", n_a, n_b) > min_dot
    return np.where(ok, rho, sigma_units**2), np.where(ok, w_irls, 0.0), ok


def skin_term(body: BodyJacobian, faces: np.ndarray, points: np.ndarray, weight: float, sigma: float,
              unit: float, point_normals: np.ndarray | None = None, min_dot: float = 0.0) -> TermLin:
    """E_skin: lambda / S sum_s rho(dist(p_s, body surface)) over skin scan points (S, 3), Geman-McClure
    (sigma metres), point-to-surface via the closest point, linearised by IRLS on its tangent plane.
    With point_normals (S, 3), points whose normal and the body's differ (dot <= min_dot) are outliers."""
    cl = MeshQuery(body.vertices, faces).closest(points)
    rho, w_irls = geman_mcclure(cl.dist / unit, sigma / unit)
    rho, w_irls, kept = _normal_gate(rho, w_irls, point_normals, cl.normal, min_dot, sigma / unit)
    scale = weight / max(len(points), 1)
    energy = scale * float(rho.sum())
    sqrt_w = np.sqrt(scale * w_irls) / unit
    lin = skin_residuals(body, faces, points, cl.face, cl.bary, cl.normal, sqrt_w, energy)
    lin.robust = (scale, cl.dist / unit, kept)
    return lin


def skin_vertex_term(body: BodyJacobian, vertex_normals: np.ndarray, points: np.ndarray, weight: float,
                     sigma: float, unit: float, point_normals: np.ndarray | None = None,
                     min_dot: float = 0.0) -> TermLin:
    """E_skin on a vertex subset (no faces): skin scan points (S, 3) to the tangent plane of their nearest
    body vertex (vertex_normals (N, 3) posed, unit), Geman-McClure, lambda / S; the fast stand-in of
    skin_term used while only the globals move."""
    _, idx = PointIndex(body.vertices).nearest(points)
    d = np.einsum("ic,ic->i", vertex_normals[idx], body.vertices[idx] - points) / unit
    rho, w_irls = geman_mcclure(d, sigma / unit)
    rho, w_irls, kept = _normal_gate(rho, w_irls, point_normals, vertex_normals[idx], min_dot, sigma / unit)
    scale = weight / max(len(points), 1)
    lin = vertex_plane_residuals(body, "skin", idx, points, vertex_normals[idx], np.sqrt(scale * w_irls) / unit,
                                 scale * float(rho.sum()))
    lin.robust = (scale, d, kept)
    return lin


def skin_reverse_term(body: BodyJacobian, idx: np.ndarray, targets: np.ndarray, normals: np.ndarray,
                      weight: float, sigma: float, unit: float, body_normals: np.ndarray | None = None,
                      min_dot: float = 0.0) -> TermLin:
    """Body vertices idx (M,) whose closest scan point is skin, to that point's tangent plane (targets,
    normals (N, 3) per body vertex), Geman-McClure, lambda / N: the reverse direction of E_skin, which
    pulls body parts that no scan point reaches (used by the globals stage to widen convergence)."""
    n = body.vertices.shape[0]
    d = np.einsum("ic,ic->i", normals[idx], body.vertices[idx] - targets[idx]) / unit
    rho, w_irls = geman_mcclure(d, sigma / unit)
    rho, w_irls, kept = _normal_gate(rho, w_irls, None if body_normals is None else body_normals[idx], normals[idx],
                               min_dot, sigma / unit)
    scale = weight / n
    lin = vertex_plane_residuals(body, "skin_reverse", idx, targets[idx], normals[idx],
                                 np.sqrt(scale * w_irls) / unit, scale * float(rho.sum()))
    lin.robust = (scale, d, kept)
    return lin


def vertex_plane_residuals(body: BodyJacobian, name: str, idx: np.ndarray, targets: np.ndarray,
                           normals: np.ndarray, sqrt_w: np.ndarray, energy: float = 0.0) -> TermLin:
    """Residuals r_i = sqrt_w_i n_i . (v[idx_i] - q_i) of body vertices idx (M,) to the tangent planes of
    scan points q (M, 3) with normals n (M, 3)."""
    v = body.vertices[idx]
    r = sqrt_w * np.einsum("ic,ic->i", normals, v - targets)
    return TermLin(name, r, energy=energy,
                   jacobians=partial(_vertex_rows_to_jacobians, body, sqrt_w[:, None], idx[:, None], normals))


def cloth_terms(body: BodyJacobian, targets: np.ndarray, normals: np.ndarray, cloth: np.ndarray,
                fit_w: np.ndarray, w_outside: float, w_fit: float, unit: float,
                fit_sigma: float | np.ndarray | None = None, body_normals: np.ndarray | None = None,
                min_dot: float | None = None) -> tuple[TermLin, TermLin]:
    """E_outside and E_fit over body vertices whose closest scan point (targets (N, 3), normals (N, 3))
    is cloth (N,) bool: outside (normal side) vertices get w_outside / N d^2, inside ones
    w_fit / N fit_w (N,) rho(d), d the distance to the scan's tangent plane, rho(d) = d^2 or, with
    fit_sigma (metres; one scale or (N,) per vertex), Geman-McClure (IRLS), so that cloth far from the
    body pulls little. With body_normals (N, 3) posed unit normals and min_dot, vertices facing away from
    their cloth point's normal (dot <= min_dot: the cloth's inside, e.g. a skirt seen from the legs) get
    neither term."""
    n = len(targets)
    v = body.vertices
    if body_normals is not None and min_dot is not None:
        cloth = cloth & (np.einsum("ic,ic->i", body_normals, normals) > min_dot)
    out = outside_mask(v, targets, normals)
    d = np.einsum("ic,ic->i", normals, v - targets) / unit
    terms = []
    for name, sel, w in (("outside", cloth & out, np.full(n, w_outside)), ("fit", cloth & ~out, w_fit * fit_w)):
        idx = np.flatnonzero(sel)
        ww = w[idx] / n
        rho, irls = d[idx] ** 2, np.ones(len(idx))
        if name == "fit" and fit_sigma is not None:
            rho, irls = geman_mcclure(d[idx], np.broadcast_to(fit_sigma, (n,))[idx] / unit)
        lin = vertex_plane_residuals(body, name, idx, targets[idx], normals[idx], np.sqrt(ww * irls) / unit,
                                     float((ww * rho).sum()))
        terms.append(lin)
    return terms[0], terms[1]


def coupling_operator(n: int, edges: np.ndarray, edge_w: np.ndarray, vertex_w: np.ndarray) -> sp.csr_matrix:
    """Scalar coupling operator K ((E + N), N): rows sqrt(edge_w_e) (D_i - D_j), then sqrt(vertex_w_i) D_i;
    K.kron3 = K (x) I_3 and K.KtK = K^T K are attached for coupling_term."""
    e = len(edges)
    rows = np.concatenate([np.arange(e), np.arange(e), e + np.arange(n)])
    cols = np.concatenate([edges[:, 0], edges[:, 1], np.arange(n)])
    se = np.sqrt(edge_w)
    vals = np.concatenate([se, -se, np.sqrt(vertex_w)])
    K = sp.csr_matrix((vals, (rows, cols)), shape=(e + n, n))
    K.kron3 = sp.kron(K, sp.eye(3), format="csr")
    K.KtK = (K.T @ K).tocsr()
    return K


def coupling_term(D: np.ndarray, K: sp.csr_matrix) -> TermLin:
    """E_cpl on the displacement D (N, 3) = T_Est - M(beta, 0) with scalar operator K (from
    coupling_operator, weights and normalisation folded in): residuals (K D) per coordinate."""
    r = np.asarray(K @ D).reshape(-1)
    return TermLin("cpl", r, None, K.kron3, K.KtK, energy=float(r @ r))


def prior_terms(state: BodyState, pose_sigma: np.ndarray, weight: float, pose_free: np.ndarray,
                fix_beta: bool) -> tuple[TermLin, TermLin]:
    """E_prior: pose ~ N(0, pose_sigma (J, 3)) on the joints in pose_free (J,) bool (the root excluded by
    the caller), lambda / count each; shape beta ~ N(0, I), lambda / B."""
    npose, nb = state.pose.size, state.beta.size
    P = npose + 3 + nb
    sel = np.flatnonzero(np.repeat(pose_free, 3))
    s = np.sqrt(weight / max(len(sel), 1))
    rp = s * state.pose.ravel()[sel] / pose_sigma.ravel()[sel]
    Jp = np.zeros((len(sel), P))
    Jp[np.arange(len(sel)), sel] = s / pose_sigma.ravel()[sel]
    sb = 0.0 if fix_beta else np.sqrt(weight / nb)
    rb = sb * state.beta
    Jb = np.zeros((nb, P))
    Jb[:, npose + 3:] = sb * np.eye(nb)
    return (TermLin("pose_prior", rp, Jp, energy=float(rp @ rp)),
            TermLin("shape_prior", rb, Jb, energy=float(rb @ rb)))


def limit_term(state: BodyState, limits, weight: float, sigma: float, pose_free: np.ndarray) -> TermLin:
    """E_prior's joint limits (toolkit.body.limbs.JointLimits) as a penalty, zero inside the limits: per limb
    the bend b = phi0 + h0 . r_mid (the middle joint's rotation about its hinge) beyond [lo, hi], and the
    upper bone's direction u = R(r_root) u0 beyond each half-space u . a <= c, each residual
    sqrt(weight) x violation / sigma (rad; direction cosines for the half-spaces); limbs whose joint is not
    in pose_free (J,) bool add nothing."""
    npose = state.pose.size
    P = npose + 3 + state.beta.size
    k = np.sqrt(weight) / sigma
    L = limits.limbs
    mid, root = np.array([l.mid for l in L], dtype=np.int64), np.array([l.root for l in L], dtype=np.int64)
    h0 = np.array([l.h0 for l in L]).reshape(-1, 3)
    b = np.array([l.phi0 for l in L]) + np.einsum("la,la->l", state.pose[mid], h0)
    r_bend = k * (b - np.clip(b, limits.lo, limits.hi)) * pose_free[mid]
    J_bend = np.zeros((len(L), P))
    J_bend[np.arange(len(L))[:, None], 3 * mid[:, None] + np.arange(3)] = k * h0 * (r_bend != 0)[:, None]
    u0 = np.array([l.u0 for l in L]).reshape(-1, 3)
    u = np.einsum("lab,lb->la", rodrigues(state.pose[root]), u0)
    g = np.einsum("lha,la->lh", limits.a, u) - limits.c
    active = (g > 0) & pose_free[root][:, None]
    r_dir = k * np.where(active, g, 0.0)
    # d u / d r = -[u]x Jl(r), so d (a . u) / d r = -Jl^T (a x u)
    rows = -np.einsum("lba,lhb->lha", left_jacobian_so3(state.pose[root]), np.cross(limits.a, u[:, None]))
    J_dir = np.zeros((*g.shape, P))
    l_idx, h_idx = np.nonzero(active)
    J_dir[l_idx[:, None], h_idx[:, None], 3 * root[l_idx, None] + np.arange(3)] = k * rows[l_idx, h_idx]
    r = np.concatenate([r_bend, r_dir.ravel()])
    return TermLin("joint_limits", r, np.concatenate([J_bend, J_dir.reshape(-1, P)]), energy=float(r @ r))


def joint_residuals(body: BodyJacobian, J_regressor, joints: np.ndarray, valid: np.ndarray, unit: float,
                    weight: float = 1.0) -> TermLin:
    """Given 3-D joints (J, 3) (valid (J,) bool) against the joints regressed from the posed vertices,
    lambda = weight over the number of valid joints: landmarks for the pose (globals only; Jg None when
    body has no global Jacobian; computed on first use)."""
    n = body.vertices.shape[0]
    Jr = J_regressor[valid]
    s = np.sqrt(weight / max(valid.sum(), 1)) / unit
    r = s * (np.asarray(Jr @ body.vertices) - joints[valid]).reshape(-1)

    def jacobians(columns: np.ndarray | None = None):
        d = body.globals_columns(columns)
        return None if d is None else s * np.asarray(Jr @ d.reshape(n, -1)).reshape(-1, d.shape[2]), None, None
    return TermLin("joints", r, energy=float(r @ r), jacobians=jacobians)
