"""Gauss-Newton / Levenberg-Marquardt step over the global block and the per-vertex block.

The normal equations of the stacked terms are

    [ A   B ] [dx]     [g_x]      A = sum Jg^T Jg (P, P), B = sum Jg^T JD (P, 3 N)
    [ B^T C ] [dD] = - [g_D],     C = (sum C0 + mu I) (x) I_3 (3 N, 3 N)

where C replaces the exact JD^T JD by the terms' per-coordinate bounds C0
(blended rotations have norm <= 1), so the same scalar N x N matrix serves x, y
and z: it is factorised once (sparse Cholesky, cholespy; scipy splu as the
fallback) and the ~85 global columns are eliminated by their Schur complement
S = A - B C^-1 B^T. The bound keeps the model above the Gauss-Newton one, so
the step is a descent step of the linearised energy.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as la
import scipy.sparse as sp

from toolkit.fit.terms import TermLin


class ScalarFactor:
    """A factorised SPD sparse matrix (N, N) solving for many right-hand sides (N,) or (N, k)."""

    def __init__(self, M: sp.spmatrix):
        M = sp.coo_matrix(M)
        self.n = M.shape[0]
        try:
            import cholespy

            self._chol = cholespy.CholeskySolverD(self.n, M.row.astype(np.int32), M.col.astype(np.int32),
                                                  M.data.astype(np.float64), cholespy.MatrixType.COO)
            self._lu = None
        except ImportError:
            import scipy.sparse.linalg as sla

            self._chol = None
            self._lu = sla.splu(M.tocsc())

    def solve(self, b: np.ndarray) -> np.ndarray:
        b = np.ascontiguousarray(b, dtype=np.float64)
        if self._chol is None:
            return self._lu.solve(b)
        x = np.empty_like(b)  # every entry is written by the solve
        self._chol.solve(b, x)
        if b.ndim == 2:
            # cholespy 2.2 never frees its (N, k) right-hand-side buffer in its destructor, only when a later
            # solve has another column count: a one-column solve shrinks what each factor leaks to N doubles
            self._chol.solve(np.zeros(self.n), np.zeros(self.n))
        return x


def gradient_and_hessian(terms: list[TermLin], columns: np.ndarray, n_vertices: int, with_D: bool):
    """Assemble, over the global columns (C,) alone, g_x (C,), A (C, C) and, with_D, g_D (3 N,), B (C, 3 N)
    dense, C0 (N, N) sparse (the terms compute only those columns of their Jacobians)."""
    n_globals = len(columns)
    gx = np.zeros(n_globals)
    A = np.zeros((n_globals, n_globals))
    gD = np.zeros(3 * n_vertices) if with_D else None
    BT = np.zeros((3 * n_vertices, n_globals)) if with_D else None
    C0 = sp.csr_matrix((n_vertices, n_vertices)) if with_D else None
    diag = np.zeros(n_vertices) if with_D else None
    for t in terms:
        if len(t.r) == 0:
            continue
        Jg = t.globals_jacobian(columns)
        if Jg is not None:
            gx += Jg.T @ t.r
            A += Jg.T @ Jg
        if with_D and t.JD is not None:
            JDT = t.JD.T
            gD += JDT @ t.r
            if Jg is not None:
                BT += JDT @ Jg
            if isinstance(t.C0, np.ndarray):
                diag += t.C0
            else:
                C0 = C0 + t.C0
    if with_D:
        C0 = (C0 + sp.diags(diag)).tocsr()
    return gx, A, gD, BT, C0


def solve_step(terms: list[TermLin], n_globals: int, n_vertices: int, free: np.ndarray, with_D: bool,
               damping: float = 1e-3, damping_D: float = 1e-9) -> tuple[np.ndarray, np.ndarray | None, float]:
    """One damped Gauss-Newton step: dx (P,) (zero outside `free` (P,) bool), dD (N, 3) or None, and the
    predicted decrease of the linearised energy sum(r ** 2) (exact for the undamped model). damping is Levenberg-Marquardt's mu on diag(A)."""
    return prepare_step(terms, n_globals, n_vertices, free, with_D, damping_D)(damping)


def prepare_step(terms: list[TermLin], n_globals: int, n_vertices: int, free: np.ndarray, with_D: bool,
                 damping_D: float = 1e-9):
    """The damping-independent part of solve_step (normal equations, factorisation of C, the Schur
    complement): returns step(damping) -> (dx, dD, pred), so Levenberg-Marquardt retries with a larger
    mu on the same linearisation cost only a (P_f, P_f) dense solve."""
    f = np.flatnonzero(free)
    gf, Af, gD, BTf, C0 = gradient_and_hessian(terms, f, n_vertices, with_D)
    dAf = np.diag(np.diag(Af))
    if not with_D:
        def step(damping: float):
            dx = np.zeros(n_globals)
            dx[f] = -la.solve(Af + damping * dAf + 1e-12 * np.eye(len(f)), gf, assume_a="pos")
            return dx, None, -float(gf @ dx[f])
        return step
    n = n_vertices
    cdiag = np.asarray(C0.diagonal())
    C = C0 + sp.diags(damping_D * max(cdiag.max(), 1e-30) + 1e-30 * np.ones(n))
    fac = ScalarFactor(C)
    if len(f) == 0:
        dD0 = -fac.solve(gD.reshape(n, 3)).reshape(-1)

        def step(damping: float):
            return np.zeros(n_globals), dD0.reshape(n, 3).copy(), -float(gD @ dD0)
        return step
    # right-hand sides per coordinate: columns [B^T_a (P_f) | g_D,a] for a = x, y, z
    rhs = np.concatenate([BTf.reshape(n, 3, -1), gD.reshape(n, 3, 1)], axis=2).reshape(n, -1)
    sol = fac.solve(rhs).reshape(n, 3, len(f) + 1)
    Y = sol[:, :, :-1].reshape(3 * n, len(f))
    z = sol[:, :, -1].reshape(3 * n)
    S0 = Af + 1e-12 * np.eye(len(f)) - BTf.T @ Y
    S0 = 0.5 * (S0 + S0.T)
    b = -gf + BTf.T @ z

    def step(damping: float):
        S = S0 + damping * dAf
        try:
            dxf = la.solve(S, b, assume_a="pos")
        except la.LinAlgError:
            dxf = la.lstsq(S, b)[0]
        dx = np.zeros(n_globals)
        dx[f] = dxf
        dD = -z - Y @ dxf
        pred = -float(gf @ dxf + gD @ dD)
        return dx, dD.reshape(n, 3), pred
    return step
