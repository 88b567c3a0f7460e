"""Analytic Jacobians of posed vertices with respect to pose, translation, shape and template.

The posed vertices are those of `toolkit.body.lbs.pose_body(model, pose, trans,
beta, template)`, with the skinning joints always J(beta) (beta None = zeros).
Layout, chosen for a solver that Schur-complements the global block:

- `d_globals` (N, 3, P) dense, columns `[pose 3 J | trans 3 | beta B]`
  (SMPL: P = 72 + 3 + 10 = 85), i.e. d v[n, a] / d g[p];
- `d_template` (N, 3, 3): the block-diagonal derivative d v[n] / d t[n] of a
  vertex with respect to its own rest position (the blended rotation
  sum_j w_nj G_j; joints come from J(beta), so no other vertex moves).

Derivation (world frame): a rotation increment of joint k, dR_k = [Jl(r_k) dr]_x R_k
with Jl the left Jacobian of SO(3), turns the whole subtree of k rigidly about
the posed joint g_k with angular velocity w = G_parent(k) Jl(r_k) dr. So
d v_n / d r_k = [w]_x (sum_{j in sub(k)} w_nj A_j t_n - W_nk g_k) with
W_nk = sum_{j in sub(k)} w_nj, plus the pose correctives' share. Moving a rest
joint J_m by dJ moves every point skinned to its subtree by
(G_parent(m) - G_m) dJ, so d v_n / d J_m = W_nm (G_parent(m) - G_m).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial

import numpy as np

from toolkit.body.lbs import Posed, angle_terms, pose_body, skew
from toolkit.body.model import BodyModel


@dataclass
class BodyJacobian:
    """Posed body and its derivatives: `posed` (lbs.Posed), `d_globals` (N, 3, P) with columns
    [pose 3 J | trans 3 | beta B] (None when not computed; computed by `globals_fn(columns)` on first use, so
    a state that is only scored never pays for it, and a step over some globals only computes theirs:
    `globals_columns`), `d_template` (N, 3, 3) block diagonal; `n_pose`, `n_betas` sizes; `with_template`
    False tells the fit terms to leave out their template columns."""

    posed: Posed
    d_template: np.ndarray
    n_pose: int
    n_betas: int
    with_template: bool = True
    globals_fn: Callable[[np.ndarray | None], np.ndarray] | None = field(default=None, repr=False)
    _d_globals: tuple = field(default=(None, None), init=False, repr=False)

    @property
    def d_globals(self) -> np.ndarray | None:
        return self.globals_columns(None)

    def globals_columns(self, columns: np.ndarray | None) -> np.ndarray | None:
        """(N, 3, C) the columns (C,) of d_globals (None: all of them), computed alone on first use and kept
        for the next call with the same columns; None without global Jacobians."""
        if self.globals_fn is None:
            return None
        key = None if columns is None else np.asarray(columns).tobytes()
        if self._d_globals[1] is None or self._d_globals[0] != key:
            self._d_globals = (key, self.globals_fn(columns))
        return self._d_globals[1]

    @property
    def vertices(self) -> np.ndarray:
        """Posed vertices (N, 3)."""
        return self.posed.vertices

    @property
    def pose_slice(self) -> slice:
        return slice(0, self.n_pose)

    @property
    def trans_slice(self) -> slice:
        return slice(self.n_pose, self.n_pose + 3)

    @property
    def beta_slice(self) -> slice:
        return slice(self.n_pose + 3, self.n_pose + 3 + self.n_betas)


def left_jacobian_so3(r: np.ndarray) -> np.ndarray:
    """Left Jacobians (K, 3, 3) of SO(3) at axis-angle vectors r (K, 3): exp(r + d) ~ exp([Jl d]) exp(r); exact near 0."""
    r, theta2, small, safe, b = angle_terms(r, 1e-3)
    c = np.where(small, 1 / 6 - theta2 / 120 + theta2**2 / 5040, (safe - np.sin(safe)) / safe**3)
    K = skew(r)
    return np.eye(3) + b[:, None, None] * K + c[:, None, None] * (K @ K)


def subtree_matrix(parents: np.ndarray) -> np.ndarray:
    """(J, J) 0/1 matrix D with D[j, k] = 1 when joint j is k or one of its descendants."""
    nj = len(parents)
    D = np.eye(nj)
    for j in range(1, nj):
        D[j] = np.maximum(D[j], D[parents[j]])
    return D


def _model_constants(model: BodyModel) -> dict:
    """Per-model constants cached on the model: subtree matrix, subtree weights W (N, J), J_regressor . shapedirs."""
    cache = model._cache
    if "jac_D" not in cache:
        D = subtree_matrix(model.parents)
        cache["jac_D"] = D
        cache["jac_W"] = np.ascontiguousarray(model.weights @ D)
        S = model.shapedirs.reshape(model.n_vertices, -1)
        cache["jac_JS"] = np.asarray(model.J_regressor @ S).reshape(model.n_joints, 3, model.n_betas)
        cache["jac_wsum"] = model.weights.sum(axis=1)
        if model.posedirs is not None:
            cache["jac_posedirs"] = np.ascontiguousarray(
                model.posedirs.reshape(model.n_vertices * 3, model.n_joints - 1, 9).transpose(1, 0, 2))
    return cache


def body_jacobian(model: BodyModel, pose: np.ndarray | None = None, trans: np.ndarray | None = None,
                  beta: np.ndarray | None = None, template: np.ndarray | None = None,
                  beta_moves_template: bool | None = None, with_globals: bool = True,
                  with_template: bool = True) -> BodyJacobian:
    """Posed vertices of pose_body(model, pose, trans, beta, template) and their analytic Jacobians.

    pose (J, 3) or (3 J,), trans (3,), beta (B,) (None = zeros; skinning joints
    are J(beta)), template (N, 3) free-form rest vertices (None = T(beta)).
    beta_moves_template (default: template is None) adds the rest shape's
    dependence on beta, d_template . shapedirs, to the beta columns: use it when
    the template is parametrised as T(beta) + displacement. with_globals False
    skips the global columns (d_globals None) for steps that move the template only;
    with_template is passed on to the result (see BodyJacobian).
    """
    nj, nb = model.n_joints, model.n_betas
    beta = np.zeros(nb) if beta is None else np.asarray(beta, dtype=np.float64).reshape(-1)
    if beta.shape[0] < nb:
        beta = np.concatenate([beta, np.zeros(nb - beta.shape[0])])
    if beta_moves_template is None:
        beta_moves_template = template is None
    posed = pose_body(model, pose, trans, beta, template)
    TR = np.ascontiguousarray(posed.vertex_transforms[:, :, :3])
    pose = np.zeros((nj, 3)) if pose is None else np.array(pose, dtype=np.float64).reshape(nj, 3)  # a copy: used later
    fn = partial(_globals_jacobian, model, pose, posed, TR, beta_moves_template) if with_globals else None
    return BodyJacobian(posed=posed, d_template=TR, n_pose=3 * nj, n_betas=nb, with_template=with_template,
                        globals_fn=fn)


def _globals_jacobian(model: BodyModel, pose: np.ndarray, posed: Posed, TR: np.ndarray,
                      beta_moves_template: bool, columns: np.ndarray | None = None) -> np.ndarray:
    """d_globals (N, 3, P) of a posed body (see body_jacobian), or only its columns (C,) (N, 3, C): the pose
    columns of the joints named there, translation and beta when any of theirs is; TR (N, 3, 3) the
    blended rotations."""
    nj, nb, n = model.n_joints, model.n_betas, model.n_vertices
    c = _model_constants(model)
    W, D = c["jac_W"], c["jac_D"]
    R, A = posed.R, posed.A
    t = posed.rest_vertices
    G_R = _world_rotations(R, model.parents)
    g = posed.joints
    parent_R = np.concatenate([np.eye(3)[None], G_R[model.parents[1:]]])
    cols = np.arange(3 * nj + 3 + nb) if columns is None else np.asarray(columns, dtype=np.int64)
    ks = np.unique(cols[cols < 3 * nj] // 3)  # (K,) the joints whose pose columns are wanted
    k3 = 3 * len(ks)
    d_globals = np.empty((n, 3, k3 + 3 + nb))  # [pose 3 K | trans 3 | beta B]

    if len(ks):
        omega = parent_R[ks] @ left_jacobian_so3(pose[ks])  # (K, 3, 3c): world axis of d r_kc
        y = (t @ A[:, :, :3].transpose(1, 0, 2).reshape(3 * nj, 3).T).reshape(n, 3, nj) + A[:, :, 3].T
        u = ((y * model.weights[:, None, :]).reshape(3 * n, nj) @ D[:, ks]).reshape(n, 3, len(ks))
        u -= W[:, None, ks] * g[ks].T  # (N, 3e, K)
        # d v[n, a] / d r[k, c] = (omega[k, :, c] x u[n, :, k])[a] = sum_e u[n, e, k] Q[k, e, (a, c)]
        Q = -np.einsum("eab,kbc->keac", _AXIS_SKEW, omega).reshape(len(ks), 3, 9)
        d_pose = np.ascontiguousarray(u.transpose(2, 0, 1)) @ Q  # (K, N, 9)
        d_globals[:, :, :k3].reshape(n, 3, len(ks), 3)[...] = d_pose.reshape(len(ks), n, 3, 3).transpose(1, 2, 0, 3)
        if model.posedirs is not None and ks[-1] > 0:
            kp = ks[ks > 0]
            dpf = _rotation_derivatives(pose, R)[kp].reshape(len(kp), 9, 3)  # d pose_feature / d r_kc
            drest = (c["jac_posedirs"][kp - 1] @ dpf).reshape(len(kp), n, 3, 3).transpose(1, 2, 0, 3)
            d_globals[:, :, k3 - 3 * len(kp):k3] += TR @ drest.reshape(n, 3, -1)

    if (cols >= 3 * nj + 3).any():
        H = parent_R - G_R
        H[0] = np.eye(3) - G_R[0]
        HJS = np.einsum("mab,mbk->mak", H, c["jac_JS"])  # (J, 3, B)
        d_beta = (W @ HJS.reshape(nj, -1)).reshape(n, 3, nb)
        if beta_moves_template:
            d_beta += TR @ model.shapedirs
        d_globals[:, :, k3 + 3:] = d_beta
    d_globals[:, :, k3:k3 + 3] = c["jac_wsum"][:, None, None] * np.eye(3)
    at = np.where(cols < 3 * nj, 3 * np.searchsorted(ks, cols // 3) + cols % 3, cols - 3 * nj + k3)
    return d_globals if np.array_equal(at, np.arange(d_globals.shape[2])) else d_globals[:, :, at]


_AXIS_SKEW = skew(np.eye(3))  # (3e, 3, 3): [e_e]_x


def _world_rotations(R: np.ndarray, parents: np.ndarray) -> np.ndarray:
    """World rotations (J, 3, 3) of the joint frames from local rotations R (J, 3, 3)."""
    G = np.empty_like(R)
    G[0] = R[0]
    for j in range(1, len(parents)):
        G[j] = G[parents[j]] @ R[j]
    return G


def _rotation_derivatives(pose: np.ndarray, R: np.ndarray) -> np.ndarray:
    """d R_k / d r_kc (J, 3, 3, 3c) of local rotations R (J, 3, 3) at axis-angle pose (J, 3)."""
    Jl = left_jacobian_so3(pose)  # (J, 3, 3c)
    K = skew(Jl.transpose(0, 2, 1).reshape(-1, 3)).reshape(len(pose), 3, 3, 3)  # (J, c, 3, 3)
    return np.einsum("kcab,kbd->kadc", K, R)
