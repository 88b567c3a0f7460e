"""Cold-start pose search: the pose of a person in any pose from scan points alone (no faces, normals
or colours needed), as a few scored candidate states for the LM fit.

The body is reduced to rigid parts (every model vertex moves with the joint of its largest skinning
weight): a few hundred surface points and one capsule per part. A pose hypothesis is scored by

    E = mean over body points of rho(distance to the scan)                      (the body lies on the scan)
      + coverage_weight * mean over scan points of rho(distance to the capsules)  (the scan is explained)

with rho(d) = d^2 / (d^2 + sigma^2), and distance 0 for body points hidden_m[0] to hidden_m[1] behind
skin (by the scan's normals: surface hidden by contact, a palm on the hip; DistanceGrid). The search is
coarse to fine over the kinematic tree, every stage scoring all its candidates in one batched evaluation:

1. root: facing (yaw_steps about the vertical) x forward tilt (pitch_deg) x pelvis height (drop_m) x
   pelvis behind the scan's median point (back_m), each fitted rigidly onto the scan by ICP on the
   pelvis and lower spine and scored with the whole trunk at its best spine bend (pitch x yaw); the
   best `root_refits` are fitted again on their bent trunk; the best `roots` distinct ones and their
   front/back flips go on;
2. spine: a bend of spine1-3 (pitch x roll x yaw grids), then the legs (the limbs on the root); the
   best `roots` hypotheses go on;
3. each arm (the other limbs); a limb search is the upper bone's direction alone (a Fibonacci sphere
   in the parent's frame, inside the limb's joint limits), then the middle joint's bend (elbows and
   knees bend one way only) x the hinge's twist below the best directions, then local refinement;
4. the spine and limbs again (`passes`), each refined against the others' found poses.

`search_limbs` is a cold start's second look when its fit looks bad: the limbs searched again on the
fitted trunk, and each limb searched again with the others held on the fit and its runner-up trunks
(toolkit.fit.init.second_look).

Only the parts a stage moves are re-scored; the coverage of the scan by the parts held fixed is
computed once per stage. Settings: the data spec's `solver.pose_search`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from toolkit.body.limbs import (Limb, half_spaces, joint_limits, limb_rotations, rotation_about, twisted_hinges,
                                unit, within_limits)
from toolkit.body.model import BodyModel
from toolkit.fit.terms import BodyState

REFINE_SEEDS = 5
DIVERSE_DEG = 20.0
TWIST_DEG = 60.0
CORE = ("pelvis", "spine1")
SPINE = ("spine1", "spine2", "spine3")
CAPSULE_BLOCK = 1 << 16
TRUNK_POINTS = 64


@dataclass
class PartBody:
    """A body as rigid parts, rest pose: joints (J, 3), parents (J,), points (M, 3) with their part (M,),
    capsules a, b (J, 3) and radius (J,) (radius 0 = a part too small for one), limbs, joint names."""

    joints: np.ndarray
    parents: np.ndarray
    points: np.ndarray
    part: np.ndarray
    cap_a: np.ndarray
    cap_b: np.ndarray
    radius: np.ndarray
    limbs: list
    names: list
    floor_height: float

    def parts(self, names) -> np.ndarray:
        """(J,) bool of the joints named (a missing name is ignored)."""
        return np.isin(np.arange(len(self.names)), [self.names.index(n) for n in names if n in self.names])

    def subtree(self, joint: int) -> np.ndarray:
        """(J,) bool of a joint and its descendants."""
        out = np.zeros(len(self.parents), dtype=bool)
        out[joint] = True
        for j in range(joint + 1, len(self.parents)):
            out[j] = out[self.parents[j]]
        return out


def part_body(model: BodyModel, beta: np.ndarray, s: dict) -> PartBody:
    """The rigid-part body of a model with shape beta (B,) for settings s (the spec's pose_search)."""
    V, Jr = model.rest_shape(beta), model.rest_joints(beta)
    part = np.argmax(model.weights, axis=1)
    step = max(1, model.n_vertices // int(s["points"]))
    pick = np.arange(0, model.n_vertices, step)
    nj = model.n_joints
    cap_a, cap_b, radius = np.repeat(Jr[:, None], 2, axis=1)[:, 0].copy(), Jr.copy(), np.zeros(nj)
    for j in range(nj):
        P = V[part == j]
        if len(P) < 8:
            continue
        c = P.mean(0)
        axis = np.linalg.svd(P - c, full_matrices=False)[2][0]
        t = (P - c) @ axis
        lo, hi = np.percentile(t, [8, 92])
        cap_a[j], cap_b[j] = c + lo * axis, c + hi * axis
        perp = np.linalg.norm((P - c) - np.outer(t, axis), axis=1)
        radius[j] = np.percentile(perp, 60)
    names = list(model.joint_names)
    lim = joint_limits(names, model.parents, Jr, s["limbs"])
    limbs = list(zip(lim.kinds, lim.sides, lim.limbs))
    return PartBody(joints=Jr, parents=np.asarray(model.parents), points=V[pick], part=part[pick], cap_a=cap_a,
                    cap_b=cap_b, radius=radius, limbs=limbs, names=names, floor_height=float(Jr[0, 1] - V[:, 1].min()))


def forward_kinematics(body: PartBody, R: np.ndarray, trans: np.ndarray,
                       moving: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """World rotations (K, J, 3, 3) and joint positions (K, J, 3) of local rotations R (K, J, 3, 3) and
    translations trans (K, 3) (the root joint moves by trans, as in pose_body). moving (J,) bool, not the
    root: the hypotheses differ only in these joints' rotations (and share trans), so the others are
    computed once, from hypothesis 0 (a non-moving descendant of a moving joint is then not valid)."""
    K, nj = R.shape[:2]
    if moving is not None:
        Rw0, pos0 = forward_kinematics(body, R[:1], trans[:1])
        Rw, pos = np.repeat(Rw0, K, axis=0), np.repeat(pos0, K, axis=0)
        joints = np.flatnonzero(moving)
    else:
        Rw, pos = np.empty_like(R), np.empty((K, nj, 3))
        Rw[:, 0], pos[:, 0] = R[:, 0], body.joints[0] + trans
        joints = range(1, nj)
    for j in joints:
        p = body.parents[j]
        Rw[:, j] = Rw[:, p] @ R[:, j]
        pos[:, j] = pos[:, p] + Rw[:, p] @ (body.joints[j] - body.joints[p])
    return Rw, pos


def _rho(d: np.ndarray, sigma: float) -> np.ndarray:
    d2 = d * d
    return d2 / (d2 + sigma * sigma)


def _capsule_distance(q: np.ndarray, a: np.ndarray, b: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Distance (K, Q) from points q (Q, 3) to the nearest of the capsules a, b (K, C, 3), radius (C,),
    zero inside (every capsule at once, in blocks of hypotheses of about CAPSULE_BLOCK values)."""
    K, C = a.shape[:2]
    qq = np.einsum("qd,qd->q", q, q)
    out = np.empty((K, len(q)))
    step = max(1, CAPSULE_BLOCK // max(C * len(q), 1))
    for k in range(0, K, step):
        out[k:k + step] = _capsule_block(q, qq, a[k:k + step], b[k:k + step], r)
    return out


def _capsule_block(q: np.ndarray, qq: np.ndarray, a: np.ndarray, b: np.ndarray, r: np.ndarray) -> np.ndarray:
    """_capsule_distance of capsules a, b (K, C, 3) to points q (Q, 3) with squared norms qq (Q,): (K, Q)."""
    K, C = a.shape[:2]
    ab = b - a
    L = np.maximum(np.einsum("kcd,kcd->kc", ab, ab), 1e-12)[..., None]
    q_ab = (ab.reshape(-1, 3) @ q.T).reshape(K, C, -1)
    q_ab -= np.einsum("kcd,kcd->kc", a, ab)[..., None]
    t = np.clip(q_ab / L, 0.0, 1.0)
    d2 = qq - 2 * (a.reshape(-1, 3) @ q.T).reshape(K, C, -1)
    d2 += np.einsum("kcd,kcd->kc", a, a)[..., None]
    q_ab *= t
    q_ab *= 2
    d2 -= q_ab
    t *= t
    t *= L
    d2 += t
    np.maximum(d2, 0.0, out=d2)
    np.sqrt(d2, out=d2)
    d2 -= r[:, None]
    return np.maximum(d2.min(axis=1), 0.0)


class DistanceGrid:
    """Distance (m) from any point to the nearest scan point, looked up in a voxel grid (Euclidean
    distance transform of the occupied cells, cell metres; about cell off), and the nearest occupied
    cell's mean scan point (the correspondences of the root stage's rigid fits): build once per scan.

    With the points' outward normals (P, 3) (zero: a point that hides nothing, e.g. cloth), cells
    hidden_m = (near, far) metres behind the surface (on the inner side of their nearest occupied cell,
    whose points' normals agree) get distance 0: body surface there is hidden by contact (a palm on
    the hip, an arm against the side: a few cm under the skin in front of it) and has no scan points to
    lie on. Nearer cells are the surface's own (a body slightly too big or small), farther ones deep
    inside the body (a forearm put through the chest), so both keep their distance."""

    def __init__(self, points: np.ndarray, cell: float, pad: float, normals: np.ndarray | None = None,
                 hidden_m: tuple[float, float] = (0.0, 0.0)):
        from scipy.ndimage import distance_transform_edt

        self.cell = cell
        self.origin = points.min(0) - pad
        self.dims = np.ceil((points.max(0) + pad - self.origin) / cell).astype(np.int64) + 1
        occupied = np.zeros(self.dims, dtype=bool)
        idx = np.floor((points - self.origin) / cell).astype(np.int64)
        occupied[idx[:, 0], idx[:, 1], idx[:, 2]] = True
        self.far = float(pad)
        dist, near = distance_transform_edt(~occupied, return_indices=True)
        grid = (dist * cell).astype(np.float32)
        # each occupied cell's mean scan point, and per cell the nearest occupied cell
        cells, inv = np.unique(np.ravel_multi_index(idx.T, self.dims), return_inverse=True)
        count = np.bincount(inv)

        def cell_mean(v):  # (cells, 3) the mean of per-point vectors v (P, 3) in each occupied cell
            return np.column_stack([np.bincount(inv, v[:, a]) / count for a in range(3)])

        self.means = cell_mean(points)
        lookup = np.zeros(int(np.prod(self.dims)), dtype=np.int32)
        lookup[cells] = np.arange(len(cells), dtype=np.int32)
        owner = lookup[np.ravel_multi_index(tuple(near), self.dims)]
        if normals is not None:
            # the mean normal of each cell's nearest occupied cell: short where a cell holds both sides of a thin part
            n_near = cell_mean(normals)[owner.reshape(-1)]
            side = np.einsum("ca,ca->c", (np.indices(self.dims) - near).reshape(3, -1).T, n_near)
            consistent = np.einsum("ca,ca->c", n_near, n_near) > 0.25
            depth = grid.reshape(-1)
            depth[(side < 0) & consistent & (depth >= hidden_m[0]) & (depth <= hidden_m[1])] = 0.0
        # flat, with one layer of `far` cells around it: a cell index clipped to [-1, dims] is looked up directly
        padded = np.pad(grid.astype(np.float64), 1, constant_values=self.far)
        self._flat = padded.ravel()
        self._strides = np.array([padded.shape[1] * padded.shape[2], padded.shape[2], 1], dtype=np.float64)
        self._owner = np.pad(owner, 1, mode="edge").ravel()

    def _cells(self, x: np.ndarray) -> np.ndarray:
        """(...) flat indices into the padded grid of the cells of points x (..., 3)."""
        cell = np.floor((x - self.origin) / self.cell)
        np.maximum(cell, -1, out=cell)
        np.minimum(cell, self.dims, out=cell)
        cell += 1
        return (cell @ self._strides).astype(np.int64)

    def distance(self, x: np.ndarray) -> np.ndarray:
        """(...) distances of points x (..., 3); points outside the grid are `far`."""
        return self._flat[self._cells(x)]

    def nearest(self, x: np.ndarray) -> np.ndarray:
        """(..., 3) the mean scan point of the occupied cell nearest to each point x (..., 3)'s cell (outside
        the grid: its nearest edge cell's)."""
        return self.means[self._owner[self._cells(x)]]


class _Scorer:
    """Energies of pose hypotheses against one scan: its distance grid, q (Q, 3) coverage points,
    settings s."""

    def __init__(self, body: PartBody, grid: DistanceGrid, q: np.ndarray, s: dict):
        self.body, self.grid, self.q, self.s = body, grid, q, s
        self.sigma = float(s["sigma_m"])
        self.caps = body.radius > 0
        self._fixed: tuple = (None, None)
        self._groups: dict = {}

    def forward(self, Rw, pos, moving: np.ndarray, sigma: float) -> np.ndarray:
        """(K,) sum over the body points of the moving parts of rho(distance to the scan), / all points:
        each part's points moved rigidly by one matrix product (no (K, M, 3, 3) gather of the rotations)."""
        K = Rw.shape[0]
        e = np.zeros(K)
        for j, X in self.groups(moving):
            x = (X @ Rw[:, j].reshape(3 * K, 3).T).reshape(-1, K, 3) + pos[:, j]  # (M_j, K, 3)
            e += _rho(self.grid.distance(x), sigma).sum(0)
        return e / len(self.body.points)

    def groups(self, moving: np.ndarray) -> list:
        """Per part j of the parts `moving` (J,) bool: (j, its body points' offsets (M_j, 3) from joint j) (cached)."""
        key = moving.tobytes()
        if key not in self._groups:
            b = self.body
            self._groups[key] = [(j, b.points[b.part == j] - b.joints[j]) for j in np.unique(b.part[moving[b.part]])]
        return self._groups[key]

    def capsule_distance(self, Rw, pos, parts: np.ndarray, q: np.ndarray) -> np.ndarray:
        """(K, Q) distance from q (Q, 3) to the capsules of parts (J,) bool (inf without any)."""
        sel = np.flatnonzero(parts & self.caps)
        if sel.size == 0 or len(q) == 0:
            return np.full((Rw.shape[0], len(q)), np.inf)
        b = self.body
        a = np.einsum("kcab,cb->kca", Rw[:, sel], b.cap_a[sel] - b.joints[sel]) + pos[:, sel]
        e = np.einsum("kcab,cb->kca", Rw[:, sel], b.cap_b[sel] - b.joints[sel]) + pos[:, sel]
        return _capsule_distance(q, a, e, b.radius[sel])

    def fixed_distance(self, Rw: np.ndarray, pos: np.ndarray, fixed: np.ndarray) -> np.ndarray:
        """(Q,) distance from the coverage points to the capsules of the parts `fixed` (J,) bool of one
        hypothesis, world rotations Rw (J, 3, 3) and joints pos (J, 3); the last one is kept (the scorings
        of one limb stage hold the same parts)."""
        sel = fixed & self.caps
        key = (sel.tobytes(), Rw[sel].tobytes(), pos[sel].tobytes())
        if self._fixed[0] != key:
            self._fixed = (key, self.capsule_distance(Rw[None], pos[None], fixed, self.q)[0])
        return self._fixed[1]

    def coverage(self, d: np.ndarray, sigma: float) -> np.ndarray:
        """(K,) weighted mean over the coverage points of rho(d (K, Q'))."""
        return float(self.s["coverage_weight"]) * _rho(d, sigma).sum(1) / len(self.q)

    def stage(self, R: np.ndarray, trans: np.ndarray, moving: np.ndarray, fixed: np.ndarray,
              coarse: bool = False) -> np.ndarray:
        """(K,) energies of hypotheses R (K, J, 3, 3), trans (K, 3) that differ only in the parts `moving`
        (J,) bool, the parts `fixed` (J,) bool held as in R[0] (the rest of the body is left out). Only the
        coverage_share of the hypotheses with the best body-on-scan term get the coverage term; the
        others get inf. coarse: with the wider scale sigma_coarse_m (a coarse grid's candidates are far
        from any exact fit)."""
        sigma = float(self.s["sigma_coarse_m" if coarse else "sigma_m"])
        Rw, pos = forward_kinematics(self.body, R, trans, moving)
        e = self.forward(Rw, pos, moving, sigma)
        d_fixed = self.fixed_distance(Rw[0], pos[0], fixed)
        open_q = d_fixed > float(self.s["explained_m"])
        best = np.argsort(e)[: max(1, int(np.ceil(float(self.s["coverage_share"]) * len(e))))]
        d = np.minimum(d_fixed[open_q][None], self.capsule_distance(Rw[best], pos[best], moving, self.q[open_q]))
        out = np.full(len(e), np.inf)
        out[best] = e[best] + self.coverage(d, sigma)
        return out

    def total(self, R: np.ndarray, trans: np.ndarray) -> np.ndarray:
        """(K,) energies of whole-body hypotheses."""
        Rw, pos = forward_kinematics(self.body, R, trans)
        every = np.ones(len(self.body.names), dtype=bool)
        return (self.forward(Rw, pos, every, self.sigma)
                + self.coverage(self.capsule_distance(Rw, pos, every, self.q), self.sigma))


def _fibonacci_sphere(n: int) -> np.ndarray:
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    phi = np.pi * (1 + 5 ** 0.5) * i
    r = np.sqrt(1 - z * z)
    return np.column_stack([r * np.cos(phi), z, r * np.sin(phi)])


def _root_stage(sc: _Scorer, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Root hypotheses: local rotations (R, J, 3, 3) all rest but the root, and translations (R, 3). Every
    grid start (facing x tilt x pelvis height x pelvis behind the scan's median point) is fitted rigidly
    to the scan on the core parts and scored with the trunk at its best spine bend (`_trunk_energy`: the
    pelvis and lower spine alone fit a bent or crouching trunk in many wrong places); the best
    `root_refits` are fitted again on their whole bent trunk and scored again."""
    s, body = sc.s, sc.body
    yaw = np.arange(int(s["yaw_steps"])) * 2 * np.pi / int(s["yaw_steps"])
    grids = [np.deg2rad(np.asarray(s["pitch_deg"], dtype=np.float64)), np.asarray(s["drop_m"], dtype=np.float64),
             np.asarray(s["back_m"], dtype=np.float64)]
    Y, P, D, B = (g.ravel() for g in np.meshgrid(yaw, *grids, indexing="ij"))
    R0 = rotation_about([0.0, 1.0, 0.0], Y) @ rotation_about([1.0, 0.0, 0.0], P)
    floor = np.percentile(points[:, 1], 1.0)
    centre = np.median(points, axis=0)
    j0 = body.joints[0]
    pelvis = np.column_stack([np.full(len(Y), centre[0]), floor + body.floor_height - D, np.full(len(Y), centre[2])])
    pelvis -= B[:, None] * np.column_stack([np.sin(Y), np.zeros_like(Y), np.cos(Y)])
    core = body.parts(CORE)
    X = np.broadcast_to(body.points[core[body.part]] - j0, (len(Y), int(core[body.part].sum()), 3))
    R0, pelvis = _rigid_fit(sc, R0, pelvis, X)
    trunk = _trunk_points(body, _spine_bends(s, roll=False))
    e, bend = _trunk_energy(sc, R0, pelvis, trunk)
    top = np.argsort(e)[: int(s["root_refits"])]
    R0, pelvis = _rigid_fit(sc, R0[top], pelvis[top], trunk[bend[top]])
    e, _ = _trunk_energy(sc, R0, pelvis, trunk)
    R = np.tile(np.eye(3), (len(top), len(body.names), 1, 1))
    R[:, 0] = R0
    trans = pelvis - j0
    keep = _distinct(e, np.arctan2(R0[:, 0, 2], R0[:, 2, 2]), trans, int(s["roots"]))
    return R[keep], trans[keep]


def _rigid_fit(sc: _Scorer, R0: np.ndarray, pelvis: np.ndarray, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Roots R0 (K, 3, 3) with the pelvis joint at pelvis (K, 3) moved rigidly onto the scan by icp_steps ICP
    steps of their points X (K, M, 3) (root frame, from the pelvis joint; correspondences: the distance grid's
    nearest cell, within a reach halving from 2 icp_reach_m): the moved roots and pelvis positions."""
    s = sc.s
    reach = 2 * float(s["icp_reach_m"]) * 0.5 ** np.linspace(0, 1, max(int(s["icp_steps"]), 1))
    for r in reach[: int(s["icp_steps"])]:
        x = np.einsum("kab,kmb->kma", R0, X) + pelvis[:, None]
        y = sc.grid.nearest(x)
        w = (np.linalg.norm(y - x, axis=-1) < r).astype(np.float64)[..., None]
        n = np.maximum(w.sum(1), 1.0)
        cx, cy = (w * x).sum(1) / n, (w * y).sum(1) / n
        H = np.einsum("kma,kmb->kba", w * (x - cx[:, None]), y - cy[:, None])
        U, _, Vt = np.linalg.svd(H)
        fix = np.ones((len(R0), 3))
        fix[:, 2] = np.sign(np.linalg.det(U @ Vt))
        Rd = np.einsum("kab,kb,kbc->kac", U, fix, Vt)
        R0 = Rd @ R0
        pelvis = np.einsum("kab,kb->ka", Rd, pelvis - cx) + cy
    return R0, pelvis


def _trunk_points(body: PartBody, bends: np.ndarray) -> np.ndarray:
    """Points (S, M, 3) of the pelvis and the spine parts (about TRUNK_POINTS of them) for each spine bend
    (S, 3, 3) (`_spine_bends`), in the root's frame from the pelvis joint."""
    R = _bent(body, np.tile(np.eye(3), (len(body.names), 1, 1)), bends)
    Rw, pos = forward_kinematics(body, R, np.repeat(-body.joints[:1], len(bends), axis=0))
    sel = np.flatnonzero((_spine_parts(body) | body.parts(CORE[:1]))[body.part])
    sel = sel[:: max(1, len(sel) // TRUNK_POINTS)]
    part = body.part[sel]
    return np.einsum("smab,mb->sma", Rw[:, part], body.points[sel] - body.joints[part]) + pos[:, part]


def _trunk_energy(sc: _Scorer, R0: np.ndarray, pelvis: np.ndarray, trunk: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Body-on-scan energy (K,) (coarse scale, per trunk point) of roots R0 (K, 3, 3) with the pelvis joint at
    pelvis (K, 3), the trunk trunk (S, M, 3) (`_trunk_points`) at its best bend, and that bend (K,)."""
    x = np.einsum("kab,smb->ksma", R0, trunk) + pelvis[:, None, None]
    e = _rho(sc.grid.distance(x), float(sc.s["sigma_coarse_m"])).mean(-1)
    return e.min(1), e.argmin(1)


def _distinct(e: np.ndarray, yaw: np.ndarray, trans: np.ndarray, n: int) -> np.ndarray:
    """Indices of the n lowest energies e (K,) among hypotheses at least 30 degrees of yaw or 0.1 m apart."""
    out = []
    for k in np.argsort(e):
        close = [abs(np.angle(np.exp(1j * (yaw[k] - yaw[i])))) < np.pi / 6 and
                 np.linalg.norm(trans[k] - trans[i]) < 0.1 for i in out]
        if not any(close):
            out.append(k)
        if len(out) == n:
            break
    return np.array(out)


def _spine_bends(s: dict, roll: bool = True) -> np.ndarray:
    """Local rotations (S, 3, 3) of each of spine1-3 for the spine grid's bends (pitch x roll x yaw, a
    third of the bend each; roll False: pitch x yaw only)."""
    grids = [np.deg2rad(np.asarray(s[k], dtype=np.float64))
             for k in ("spine_pitch_deg", "spine_roll_deg", "spine_yaw_deg")]
    if not roll:
        grids[1] = np.zeros(1)
    P, Ro, Yw = (g.ravel() for g in np.meshgrid(*grids, indexing="ij"))
    bend = (Rotation.from_rotvec(np.column_stack([np.zeros_like(Yw), Yw, np.zeros_like(Yw)]))
            * Rotation.from_rotvec(np.column_stack([P, np.zeros_like(P), -Ro])))
    return Rotation.from_rotvec(bend.as_rotvec() / 3).as_matrix()


def _bent(body: PartBody, R: np.ndarray, bends: np.ndarray) -> np.ndarray:
    """Local rotations (S, J, 3, 3): R (J, 3, 3) with each of spine1-3 rotated by each of bends (S, 3, 3)."""
    cand = np.repeat(R[None], len(bends), axis=0)
    for name in SPINE:
        if name in body.names:
            cand[:, body.names.index(name)] = bends
    return cand


def _limb_parts(body: PartBody) -> np.ndarray:
    """(J,) bool: the joints of every limb (a limb's root and its descendants)."""
    limbs = np.zeros(len(body.names), dtype=bool)
    for _, _, limb in body.limbs:
        limbs |= body.subtree(limb.root)
    return limbs


def _spine_parts(body: PartBody) -> np.ndarray:
    """(J,) bool: spine1 and the joints above it that are not in a limb (the spine stage's moving parts)."""
    return body.subtree(body.names.index(SPINE[0])) & ~_limb_parts(body)


def _spine_stage(sc: _Scorer, R: np.ndarray, trans: np.ndarray) -> np.ndarray:
    """The best spine bend of one hypothesis R (J, 3, 3), trans (3,): its local rotations (J, 3, 3)."""
    body = sc.body
    third = _spine_bends(sc.s)
    cand = _bent(body, R, third)
    e = sc.stage(cand, np.repeat(trans[None], len(third), 0), _spine_parts(body),
                 ~_limb_parts(body) & ~body.subtree(body.names.index(SPINE[0])), coarse=True)
    return cand[int(np.argmin(e))]


def _limb_candidates(limb: Limb, u: np.ndarray, bend: np.ndarray, twist: np.ndarray, h_ref: np.ndarray | None):
    """All (u, bend, twist) combinations: directions u (U, 3), hinges (N, 3) turned by twist about u from
    h_ref (U, 3) (None: the rest hinge carried along), bends (N,)."""
    U, B, T = (g.ravel() for g in np.meshgrid(np.arange(len(u)), np.arange(len(bend)), np.arange(len(twist)),
                                               indexing="ij"))
    once = (bend[B] > 0) | (T == 0)  # a straight limb needs no twist
    U, B, T = U[once], B[once], T[once]
    uu = u[U]
    if h_ref is None:
        h = twisted_hinges(limb, uu, twist[T])
    else:
        base = unit(h_ref[U] - np.einsum("ka,ka->k", h_ref[U], uu)[:, None] * uu)
        h = np.einsum("kab,kb->ka", rotation_about(uu, twist[T]), base)
    return uu, h, bend[B]


def _limb_stage(sc: _Scorer, R: np.ndarray, trans: np.ndarray, kind: str, side: str, limb: Limb,
                fine_only: bool) -> np.ndarray:
    """The best pose of one limb of hypothesis R (J, 3, 3), trans (3,); returns the hypothesis' local
    rotations (J, 3, 3) with the limb posed. Unless fine_only: the upper bone's direction alone on the
    sphere (its own part scored), then the bend x twist grid below the best `upper_seeds` directions
    (the whole limb scored); then local refinement of the best few."""
    s, body = sc.s, sc.body
    ls = s["limbs"][kind]
    moving = body.subtree(limb.root)
    lo, hi = np.deg2rad(ls["bend_range_deg"])

    def score(u, h, phi, coarse=False, parts=moving):
        Rr, Rm = limb_rotations(limb, u, h, phi)
        cand = np.repeat(R[None], len(u), axis=0)
        cand[:, limb.root], cand[:, limb.mid] = Rr, Rm
        return cand, sc.stage(cand, np.repeat(trans[None], len(u), 0), parts, ~moving, coarse)

    if fine_only:
        seeds = ((R[limb.root] @ limb.u0)[None], (R[limb.root] @ limb.h0)[None], np.array([_bend_of(R, limb)]))
    else:
        dirs = _fibonacci_sphere(int(s["directions"]))
        dirs = dirs[within_limits(dirs, *half_spaces(ls["limits"], side))]
        h = twisted_hinges(limb, dirs, np.zeros(len(dirs)))
        upper = np.zeros_like(moving)
        upper[limb.root] = True
        _, e = score(dirs, h, np.full(len(dirs), limb.phi0), coarse=True, parts=upper)
        top = _diverse(e, dirs, np.zeros(len(dirs)), int(s["upper_seeds"]))
        spacing = np.sqrt(4 * np.pi / int(s["directions"]))
        near, _, _ = _neighbours(dirs[top], h[top], np.zeros(len(top)), spacing / 2, side, ls["limits"])
        near = np.unique(np.round(near, 9), axis=0)
        u, h, phi = _limb_candidates(limb, near, np.deg2rad(ls["bend_deg"]), np.deg2rad(ls["twist_deg"]), None)
        _, e = score(u, h, phi, coarse=True)
        top = _diverse(e, u, phi, REFINE_SEEDS)
        seeds = (u[top], h[top], phi[top])
    step = np.deg2rad(float(s["refine_deg"]))
    for _ in range(int(s["refine_rounds"])):
        u, h, phi = _neighbours(*seeds, step, side, ls["limits"])
        phi = np.clip(phi, lo, hi)
        cand, e = score(u, h, phi)
        top = np.argsort(e)[:REFINE_SEEDS]
        seeds = (u[top], h[top], phi[top])
        step /= 2
    return cand[top[0]]


def _diverse(e: np.ndarray, u: np.ndarray, phi: np.ndarray, n: int) -> np.ndarray:
    """Indices of the n lowest energies e (K,) whose directions u (K, 3) differ by more than DIVERSE_DEG or
    whose bends phi (K,) differ by more than DIVERSE_DEG."""
    out: list[int] = []
    cos_min, dphi = np.cos(np.deg2rad(DIVERSE_DEG)), np.deg2rad(DIVERSE_DEG)
    for k in np.argsort(e):
        if not np.isfinite(e[k]) or len(out) == n:
            break
        if all(u[k] @ u[i] < cos_min or abs(phi[k] - phi[i]) > dphi for i in out):
            out.append(int(k))
    return np.array(out)


def _bend_of(R: np.ndarray, limb: Limb) -> float:
    """The middle joint's bend (rad) in local rotations R (J, 3, 3)."""
    f = R[limb.mid] @ rotation_about(limb.h0, limb.phi0)[0] @ limb.u0
    return float(np.arctan2(np.cross(limb.u0, f) @ limb.h0, limb.u0 @ f))


def _neighbours(u, h, phi, step: float, side: str, limits: list):
    """Each seed (u (S, 3), h (S, 3), phi (S,)) and its neighbours: u tilted by step four ways, the bend
    changed by +-step, the hinge turned by +-2 step; directions outside the limits dropped."""
    p1 = unit(np.cross(u, h))
    tilt = [u] + [unit(u + np.tan(step) * sgn * v) for v in (h, p1) for sgn in (1, -1)]
    U = np.concatenate(tilt)
    H = np.tile(h, (len(tilt), 1))
    PH = np.tile(phi, len(tilt))
    ok = within_limits(U, *half_spaces(limits, side))
    ok[: len(u)] = True
    U, H, PH = U[ok], H[ok], PH[ok]
    n = len(U)
    twist = np.repeat(np.array([0.0, 2 * step, -2 * step]), n)
    U3, H3 = np.tile(U, (3, 1)), unit(np.tile(H, (3, 1)))
    H3 = unit(H3 - np.einsum("ka,ka->k", H3, U3)[:, None] * U3)
    H3 = np.einsum("kab,kb->ka", rotation_about(U3, twist), H3)
    PH3 = np.tile(PH, 3)
    U9, H9 = np.tile(U3, (3, 1)), np.tile(H3, (3, 1))
    return U9, H9, np.concatenate([PH3, PH3 + step, PH3 - step])


def _search_parts(sc: _Scorer, R: np.ndarray, trans: np.ndarray, limbs: list, spine: bool,
                  fine_only: bool = False) -> np.ndarray:
    """Hypothesis R (J, 3, 3), trans (3,) with the spine (when `spine`) and then `limbs` searched."""
    if spine:
        R = _spine_stage(sc, R, trans)
    for kind, side, limb in limbs:
        R = _limb_stage(sc, R, trans, kind, side, limb, fine_only)
    return R


def _scorer(points: np.ndarray, model: BodyModel, beta: np.ndarray, s: dict, normals: np.ndarray | None) -> _Scorer:
    """The scorer of hypotheses of the model with shape beta (B,) against scan points (P, 3) with normals
    (P, 3) or None (`search`)."""
    rng = np.random.default_rng(0)
    q = points[rng.choice(len(points), min(len(points), int(s["scan_points"])), replace=False)]
    grid = DistanceGrid(points, float(s["grid_cell_m"]), 0.3, normals, tuple(float(x) for x in s["hidden_m"]))
    return _Scorer(part_body(model, beta, s), grid, q, s)


def _trunks(body: PartBody, R: np.ndarray) -> list[np.ndarray]:
    """The trunks a second look searches the limbs on, local rotations (T, J, 3, 3): R itself, then R with
    the spine to be searched again (the fit of a clothed hands-behind-back pose bent spine2 22 mm off on a
    right pelvis: searched again 3.77 mm) and, when the spine twists the upper trunk more than TWIST_DEG
    about the pelvis' vertical against the pelvis, the pelvis turned to face as the upper trunk does (spine1
    takes the twist off; its spine is searched again too, which also covers the upper trunk turned to face
    as the pelvis does). The fit of a random pose can
    catch the hips facing backwards under a chest facing right (pelvis 140 degrees off, spine1 60) or the
    chest twisted 120 degrees round on right hips, neither of which a spine takes; the pose library's random
    poses twist by at most 40."""
    spine = [body.names.index(n) for n in SPINE if n in body.names]
    chain = np.linalg.multi_dot([R[j] for j in spine]) if len(spine) > 1 else R[spine[0]]
    q = Rotation.from_matrix(chain).as_quat()  # (x, y, z, w): the twist about y is the (y, w) part
    twist = 2 * np.arctan2(q[1], q[3])
    if abs(np.angle(np.exp(1j * twist))) < np.deg2rad(TWIST_DEG):
        return [R, R.copy()]
    turn = rotation_about([0.0, 1.0, 0.0], twist)[0]
    pelvis = R.copy()
    pelvis[0], pelvis[spine[0]] = R[0] @ turn, turn.T @ R[spine[0]]
    return [R, R.copy(), pelvis]


def _limb_pass(sc: _Scorer, R: np.ndarray, trans: np.ndarray) -> tuple[np.ndarray, float]:
    """Each limb of hypothesis R (J, 3, 3), trans (3,) searched again from scratch with the rest of the body
    held as found (the limbs already posed), its new pose kept when the whole-body energy drops: (R, energy)."""
    e = float(sc.total(R[None], trans[None])[0])
    for kind, side, limb in sc.body.limbs:
        new = _limb_stage(sc, R, trans, kind, side, limb, False)
        e_new = float(sc.total(new[None], trans[None])[0])
        if e_new < e:
            R, e = new, e_new
    return R, e


def search_limbs(points: np.ndarray, model: BodyModel, state: BodyState, s: dict,
                 normals: np.ndarray | None = None, others: list[BodyState] = ()) -> list[BodyState]:
    """A fitted state's limbs searched again, the first states of a cold start's second look when its fit
    looks bad (toolkit.fit.init.second_look): the limbs searched from scratch on the state's own trunk,
    then the state itself and the lowest-energy of the states `others` (the fit's runner-up trunks) after a
    limb pass (`_limb_pass`: each limb searched again with the others held), each one unless the pass
    changed nothing or a state before it is the same.

    From scratch: root, spine, translation and shape beta held; the limbs on the root first, then the
    others, then one refinement pass; the same with the spine bend searched again first (neck and head
    start straight), and, when its spine twists far, on its pelvis turned under the chest (`_trunks`); the
    lowest-energy one. The root stage's trunk is coarse (pelvis tilt and spine bend 15-40 degrees off on
    the pose library's failures), and a limb searched on a wrong trunk takes a wrong basin; on the fitted
    trunk the search finds it. But with every limb reset a limb can take another's points (a clothed
    squat's left arm 130 degrees off where the fit had it right), and the fit's runner-up may hold the
    right trunk (a clothed random pose: the fit's pelvis 140 degrees off, the runner-up's right with one
    arm wrong): the limb pass keeps what was right and searches each limb on the others. The search's
    energy ranks these starts poorly (an arms-crossed pose: the runner-up's pass scores 0.38 and ends at
    4.8 mm, the fit's 0.42 and 2.1 mm), so each is fitted in turn (toolkit.fit.stages.register_frame).
    points (P, 3), normals as in `search`."""
    sc = _scorer(points, model, state.beta, s, normals)
    body = sc.body
    on_root = [(k, side, limb) for k, side, limb in body.limbs if limb.parent == 0]
    others_limbs = [(k, side, limb) for k, side, limb in body.limbs if limb.parent != 0]
    found = []
    for k, R in enumerate(_trunks(body, Rotation.from_rotvec(state.pose).as_matrix())):
        R[_limb_parts(body) | (_spine_parts(body) & (k > 0))] = np.eye(3)
        R = _search_parts(sc, R, state.trans, on_root, k > 0)
        R = _search_parts(sc, R, state.trans, others_limbs, False)
        found.append(_search_parts(sc, R, state.trans, body.limbs, False, fine_only=True))
    found = np.stack(found)
    best = found[int(np.argmin(sc.total(found, np.repeat(state.trans[None], len(found), 0))))]
    out = [BodyState(Rotation.from_matrix(best).as_rotvec(), state.trans.copy(), state.beta.copy(),
                     np.zeros((model.n_vertices, 3)))]
    passed = []
    for c in (state, *others):
        R0 = Rotation.from_rotvec(c.pose).as_matrix()
        R, e = _limb_pass(sc, R0, c.trans)
        passed.append((e, R, c, not np.array_equal(R, R0)))
    for _, R, c, changed in passed[:1] + sorted(passed[1:], key=lambda p: p[0])[:1]:
        pose = Rotation.from_matrix(R).as_rotvec()
        if changed and not any(np.allclose(pose, o.pose) and np.allclose(c.trans, o.trans) for o in out):
            out.append(BodyState(pose, c.trans.copy(), c.beta.copy(), np.zeros((model.n_vertices, 3))))
    return out


def search(points: np.ndarray, model: BodyModel, beta: np.ndarray, s: dict,
           also: list[BodyState] = (), normals: np.ndarray | None = None) -> list[BodyState]:
    """Cold-start candidates for scan points (P, 3) (metres, Y up, outliers removed), the model with
    shape beta (B,), settings s (the spec's `solver.pose_search`): the `candidates` best BodyStates
    (pose (J, 3), trans (3,), beta, D = 0) and the states `also` (other first guesses, scored the
    same way), lowest energy first. normals (P, 3): the points' outward normals (zero rows for points
    that hide nothing; body points hidden_m behind the scan surface then cost nothing: DistanceGrid)."""
    sc = _scorer(points, model, beta, s, normals)
    body = sc.body
    roots, trans = _root_stage(sc, points)
    flips = roots.copy()
    flips[:, 0] = rotation_about([0.0, 1.0, 0.0], np.full(len(roots), np.pi)) @ roots[:, 0]
    roots, trans = np.concatenate([roots, flips]), np.concatenate([trans, trans])
    on_root = [(k, side, limb) for k, side, limb in body.limbs if limb.parent == 0]
    others = [(k, side, limb) for k, side, limb in body.limbs if limb.parent != 0]
    found = np.stack([_search_parts(sc, R.copy(), t, on_root, True) for R, t in zip(roots, trans)])
    keep = np.argsort(sc.total(found, trans))[: int(s["roots"])]
    found, trans = found[keep], trans[keep]
    for k in range(len(found)):
        found[k] = _search_parts(sc, found[k], trans[k], others, False)
        for _ in range(int(s["passes"]) - 1):
            found[k] = _search_parts(sc, found[k], trans[k], body.limbs, True, fine_only=True)
    order = np.argsort(sc.total(found, trans))[: int(s["candidates"])]
    pose = Rotation.from_matrix(found[order].reshape(-1, 3, 3)).as_rotvec().reshape(len(order), -1, 3)
    out = [BodyState(p, t.copy(), np.asarray(beta, dtype=np.float64).copy(), np.zeros((model.n_vertices, 3)))
           for p, t in zip(pose, trans[order])] + list(also)
    R = np.stack([Rotation.from_rotvec(c.pose).as_matrix() for c in out])
    e = sc.total(R, np.stack([c.trans for c in out]))
    return [out[k] for k in np.argsort(e, kind="stable")]
