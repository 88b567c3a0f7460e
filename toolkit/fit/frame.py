"""The single-frame fit: initialisation, coarse-to-fine Gauss-Newton / LM, and its `FrameFit` result.

`fit_frame(scan, model, labels, weights, ...)` solves E = l_skin E_skin +
l_outside E_outside + l_fit E_fit + l_cpl E_cpl + l_prior E_prior (see
toolkit.fit.terms) for pose, translation, beta and T_Est. Stages: initial
alignment (from a previous fit, from given joints, or automatic: upright,
height, facing direction with a front/back flip test), then globals only
(joints released by depth in the kinematic tree, trunk and legs first,
Geman-McClure scale annealed), then
globals and the free-form template together. Correspondences are recomputed
at every iteration; a step that raises the true energy is undone and the
damping raised (Levenberg-Marquardt). Solver settings come from the data
spec's `solver:` mapping.
"""

from __future__ import annotations

import logging
import time
import zipfile
import zlib
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import numpy as np

from toolkit.body.model import BodyModel
from toolkit.errors import UnderclothError
from toolkit.fit import terms as T
from toolkit.fit.solver import prepare_step, solve_step
from toolkit.scan import Scan

log = logging.getLogger(__name__)

TERM_NAMES = ("skin", "skin_reverse", "outside", "fit", "cpl", "pose_prior", "shape_prior", "joints")


@dataclass
class FrameFit:
    """A fitted frame: pose (J, 3) axis-angle, trans (3,), beta (B,), T_Est (N, 3) rest-pose template,
    vertices (N, 3) posed T_Est, faces (F, 3), energies {term: weighted value, total}, iterations,
    timings {stage: seconds}; metres."""

    pose: np.ndarray
    trans: np.ndarray
    beta: np.ndarray
    T_Est: np.ndarray
    vertices: np.ndarray
    faces: np.ndarray
    energies: dict = field(default_factory=dict)
    iterations: int = 0
    timings: dict = field(default_factory=dict)

    def save(self, path: str | Path, units: str = "m", ply: bool = True) -> None:
        """Write `path` (.npz, metres) and, with ply, the posed mesh beside it (.ply, in `units` 'm' or 'mm')."""
        from toolkit.io_atomic import write_npz
        from toolkit.scan import write_ply

        path = Path(path)
        names = sorted(self.energies)
        write_npz(path, pose=self.pose, trans=self.trans, beta=self.beta, T_Est=self.T_Est,
                  vertices=self.vertices, faces=self.faces, energy_names=np.array(names, dtype=str),
                  energy_values=np.array([self.energies[k] for k in names], dtype=np.float64),
                  iterations=np.array(self.iterations), timing_names=np.array(sorted(self.timings), dtype=str),
                  timing_values=np.array([self.timings[k] for k in sorted(self.timings)], dtype=np.float64))
        if ply:
            scale = {"m": 1.0, "mm": 1000.0}[units]
            write_ply(path.with_suffix(".ply"), self.vertices * scale, self.faces)

    @classmethod
    def load(cls, path: str | Path) -> "FrameFit":
        """Read a FrameFit written by save()."""
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as z:
                d = {k: z[k] for k in z.files}
        except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as exc:  # missing or damaged
            raise UnderclothError(f"{path}: cannot read frame fit ({exc}); re-run the fit") from exc
        missing = [k for k in ("pose", "trans", "beta", "T_Est", "vertices", "faces") if k not in d]
        if missing:
            raise UnderclothError(f"{path}: not a frame fit, missing {missing}; re-run the fit")
        return cls(pose=d["pose"], trans=d["trans"], beta=d["beta"], T_Est=d["T_Est"], vertices=d["vertices"],
                   faces=d["faces"],
                   energies=dict(zip(d["energy_names"].tolist(), d["energy_values"].tolist())),
                   iterations=int(d["iterations"]),
                   timings=dict(zip(d["timing_names"].tolist(), d["timing_values"].tolist())))


@dataclass
class _Proxy:
    """A vertex subset of the model for the globals stage: model (BodyModel on the subset, same joints),
    ids (M,) model vertex ids, normals (M, 3) rest vertex normals."""

    model: BodyModel
    ids: np.ndarray
    normals: np.ndarray


def _proxy(model: BodyModel, n_target: int) -> _Proxy:
    """The joint regressor's support plus evenly spread vertices, about n_target in all (cached per model);
    its J_regressor is the model's restricted to the subset, so J(beta) is exact."""
    from toolkit.geometry import vertex_normals

    key = ("fit_proxy", n_target)
    if key not in model._cache:
        import scipy.sparse as sp

        Jr = model.J_regressor.toarray() if sp.issparse(model.J_regressor) else model.J_regressor
        keep = np.abs(Jr).sum(0) > 0
        step = max(1, int(np.ceil(model.n_vertices / max(n_target - keep.sum(), 1))))
        keep[::step] = True
        ids = np.flatnonzero(keep)
        sub = BodyModel(v_template=model.v_template[ids], f=np.array([[0, 1, 2]]), shapedirs=model.shapedirs[ids],
                        J_regressor=Jr[:, ids], weights=model.weights[ids], parents=model.parents,
                        posedirs=None if model.posedirs is None else model.posedirs[ids], gender=model.gender,
                        joint_names=model.joint_names, source=model.source, path=model.path)
        model._cache[key] = _Proxy(sub, ids, vertex_normals(model.v_template, model.f)[ids])
    return model._cache[key]


@dataclass
class _Problem:
    """Everything fixed during one frame's fit."""

    model: BodyModel
    s: dict
    w: dict
    unit: float
    skin_points: np.ndarray
    skin_normals: np.ndarray
    scan_points: np.ndarray
    scan_normals: np.ndarray
    scan_is_skin: np.ndarray
    any_skin: bool
    any_cloth: bool
    index: object
    geodesic: object
    K: object
    pose_sigma: np.ndarray
    pose_free: np.ndarray
    free: np.ndarray
    fix_beta: bool
    proxy: _Proxy
    joints: np.ndarray | None = None


def _problem(scan: Scan, model: BodyModel, is_skin: np.ndarray, w: dict, s: dict, fix_pose: bool, fix_beta: bool,
             seed: int, index, joints: np.ndarray | None = None) -> _Problem:
    """The fixed data of a fit: scan points with skin flags is_skin (P,) bool (a random subset of at most
    max_skin_points skin points for E_skin), weights w, settings s, pose and translation held (fix_pose)
    or beta held (fix_beta), the scan's PointIndex, given joints (J, 3) (NaN = unknown) for a landmark
    term in every globals evaluation when w["joints"] > 0."""
    unit = float(s["length_unit_m"])
    skin_idx = np.flatnonzero(is_skin)
    np.random.default_rng(seed).shuffle(skin_idx)
    skin_idx = skin_idx[: int(s["max_skin_points"])]
    pose_free = np.ones(model.n_joints, dtype=bool)
    pose_free[0] = False
    if fix_pose:
        pose_free[:] = False
    any_skin, any_cloth = bool(is_skin.any()), bool((~is_skin).any())
    return _Problem(model=model, s=s, w=w, unit=unit, skin_points=scan.points[skin_idx],
                    skin_normals=scan.normals[skin_idx], scan_points=scan.points, scan_normals=scan.normals,
                    scan_is_skin=is_skin, any_skin=any_skin, any_cloth=any_cloth, index=index,
                    geodesic=_geodesic(model) if any_skin and any_cloth else None,
                    K=_coupling(model, s, w["cpl"], unit), pose_sigma=_pose_sigma(model, s), pose_free=pose_free,
                    free=_free_mask(model, fix_pose, fix_beta), fix_beta=fix_beta,
                    proxy=_proxy(model, int(s["proxy_vertices"])),
                    joints=joints if joints is not None and w["joints"] > 0 else None)


def _part_factors(model: BodyModel, factors: dict) -> np.ndarray:
    """(N,) coupling multiplier per vertex: factors[group] on the model's semantic groups (max), else 1."""
    groups = _semantic_groups(model)
    out = np.ones(model.n_vertices)
    for name, f in factors.items():
        if name not in groups:
            raise UnderclothError(f"data spec solver.cpl_part_factor: unknown body part '{name}'; "
                                  f"use one of {sorted(groups)}")
        out[groups[name]] = np.maximum(out[groups[name]], float(f))
    return out


def _semantic_groups(model: BodyModel) -> dict:
    """The model's semantic vertex groups (toolkit.body.parts; by skinning-weight argmax if it is absent)."""
    try:
        from toolkit.body.parts import semantic_groups
    except ImportError:
        part = np.argmax(model.weights, axis=1)
        names = np.array(model.joint_names)[part]
        by = {"head": ("head", "neck"), "hands": ("left_wrist", "right_wrist", "left_hand", "right_hand"),
              "feet": ("left_ankle", "right_ankle", "left_foot", "right_foot")}
        return {k: np.isin(names, v) for k, v in by.items()}
    return semantic_groups(model)


def _coupling(model: BodyModel, s: dict, weight: float, unit: float):
    """The scalar coupling operator K for E_cpl (edges + weak vertex term, part factors), cached per model."""
    from toolkit.geometry import mesh_edges

    key = ("fit_cpl", weight, unit, s["cpl_vertex"], tuple(sorted(s["cpl_part_factor"].items())))
    if key not in model._cache:
        edges = mesh_edges(model.f)
        pf = _part_factors(model, s["cpl_part_factor"])
        ew = weight * np.maximum(pf[edges[:, 0]], pf[edges[:, 1]]) / len(edges) / unit**2
        vw = weight * s["cpl_vertex"] * pf / model.n_vertices / unit**2
        model._cache[key] = T.coupling_operator(model.n_vertices, edges, ew, vw)
    return model._cache[key]


def _geodesic(model: BodyModel):
    """Heat-method geodesic field on the model's template mesh, built once per model."""
    from toolkit.geometry import GeodesicField

    if "fit_geodesic" not in model._cache:
        model._cache["fit_geodesic"] = GeodesicField(model.v_template, model.f)
    return model._cache["fit_geodesic"]


def _pose_sigma(model: BodyModel, s: dict) -> np.ndarray:
    """(J, 3) pose prior standard deviations (radians) from solver.pose_prior_sigma (default + per joint),
    then solver.pose_prior_axis_sigma (per joint and axis)."""
    spec = s["pose_prior_sigma"]
    sig = np.full((model.n_joints, 3), float(spec["default"]))
    per_axis = s.get("pose_prior_axis_sigma") or {}
    for key, values in (("pose_prior_sigma", {k: v for k, v in spec.items() if k != "default"}),
                        ("pose_prior_axis_sigma", per_axis)):
        for name, v in values.items():
            if name not in model.joint_names:
                raise UnderclothError(f"data spec solver.{key}: unknown joint '{name}'")
            if np.size(v) not in (1, 3):
                raise UnderclothError(f"data spec solver.{key}.{name}: give 3 values (x, y, z), not {v}")
            sig[model.joint_names.index(name)] = np.asarray(v, dtype=np.float64)
    return sig


def _cloth_weights(prob: _Problem, skin_full: np.ndarray) -> np.ndarray:
    """(N,) E_fit weights exp(-d_geo / tau) from body vertices skin_full (N,) bool (uniform with no skin)."""
    if not prob.any_skin:
        return np.ones(prob.model.n_vertices)
    d_geo = prob.geodesic.distance(skin_full)
    return np.where(np.isfinite(d_geo), np.exp(-d_geo / prob.s["tau_m"]), 0.0)


def _data_terms(prob: _Problem, body, sigma: float, reverse: bool, vertex_ids: np.ndarray | None,
                body_normals: np.ndarray | None = None) -> list:
    """Body-vertex terms (skin reverse, outside, fit) for the posed vertices of `body`, which are the
    model's vertices vertex_ids (M,) (None = all), with posed unit normals body_normals (M, 3)."""
    w, s, unit = prob.w, prob.s, prob.unit
    reverse = reverse and prob.any_skin and w["skin"] > 0 and s["skin_reverse"] > 0
    cloth_on = prob.any_cloth and (w["outside"] > 0 or w["fit"] > 0)
    if not (reverse or cloth_on):
        return []
    dist, idx = prob.index.nearest(body.vertices)
    near = dist < s["max_vertex_dist_m"]
    targets, normals = prob.scan_points[idx], prob.scan_normals[idx]
    skin_v = near & prob.scan_is_skin[idx]
    out = []
    if reverse:
        out.append(T.skin_reverse_term(body, np.flatnonzero(skin_v), targets, normals,
                                       w["skin"] * s["skin_reverse"], sigma, unit, body_normals, s["normal_min_dot"]))
    if cloth_on:
        if vertex_ids is None:
            fit_w = _cloth_weights(prob, skin_v)
        else:
            full = np.zeros(prob.model.n_vertices, dtype=bool)
            full[vertex_ids[skin_v]] = True
            fit_w = _cloth_weights(prob, full)[vertex_ids]
        out.extend(T.cloth_terms(body, targets, normals, near & ~prob.scan_is_skin[idx], fit_w,
                                 w["outside"], w["fit"], unit, s["fit_sigma_m"]))
    return out


def _evaluate(prob: _Problem, state: T.BodyState, sigma: float, with_globals: bool = True):
    """All terms of the full model linearised at `state` (globals and T_Est, or T_Est only): (terms, true energy)."""
    model, w = prob.model, prob.w
    body = state.linearise(model, with_globals)
    out = []
    if prob.any_skin and w["skin"] > 0:
        out.append(T.skin_term(body, model.f, prob.skin_points, w["skin"], sigma, prob.unit, prob.skin_normals,
                               prob.s["normal_min_dot"]))
    out.extend(_data_terms(prob, body, sigma, False, None))
    out.append(T.coupling_term(state.D, prob.K))
    out.extend(T.prior_terms(state, prob.pose_sigma, w["prior"], prob.pose_free, prob.fix_beta))
    if with_globals:
        out.extend(_joint_terms(prob, body, model.J_regressor))
    return out, sum(t.energy for t in out)


def _joint_terms(prob: _Problem, body, J_regressor) -> list:
    """The landmark term of the given joints (none without joints or with w["joints"] = 0)."""
    if prob.joints is None:
        return []
    valid = np.all(np.isfinite(prob.joints), axis=1)
    return [T.joint_residuals(body, J_regressor, np.nan_to_num(prob.joints), valid, prob.unit, prob.w["joints"])]


def _evaluate_proxy(prob: _Problem, state: T.BodyState, sigma: float, n_skin: int):
    """The globals-stage terms on the proxy vertex subset (T_Est fixed, so E_cpl is left out), with the
    first n_skin skin points and the body-to-skin reverse term: (terms, energy)."""
    px, w = prob.proxy, prob.w
    sub_state = T.BodyState(state.pose, state.trans, state.beta, state.D[px.ids])
    body = sub_state.linearise(px.model, with_template=False)
    out = []
    if prob.any_skin and w["skin"] > 0:
        n = np.einsum("nab,nb->na", body.d_template, px.normals)
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        out.append(T.skin_vertex_term(body, n, prob.skin_points[:n_skin], w["skin"], sigma, prob.unit,
                                      prob.skin_normals[:n_skin], prob.s["normal_min_dot"]))
    else:
        n = None
    out.extend(_data_terms(prob, body, sigma, True, px.ids, n))
    out.extend(T.prior_terms(state, prob.pose_sigma, w["prior"], prob.pose_free, prob.fix_beta))
    out.extend(_joint_terms(prob, body, px.model.J_regressor))
    return out, sum(t.energy for t in out)


def _energies(terms: list[T.TermLin]) -> dict:
    e = {name: 0.0 for name in TERM_NAMES}
    for t in terms:
        e[t.name] += t.energy
    e["total"] = sum(e[n] for n in TERM_NAMES)
    return e


def _iterate(prob: _Problem, evaluate, state: T.BodyState, n_iter: int, sigmas: list[float], with_D: bool,
             free: np.ndarray, n_vertices: int):
    """Levenberg-Marquardt iterations, correspondences recomputed by evaluate(state, sigma) -> (terms,
    energy) every time: (state, energy, terms, evaluations). The terms compute their Jacobians when a step
    is prepared from them, so rejected trials and the final state cost only their residuals.

    Iteration k uses the Geman-McClure scale sigmas[min(k, len - 1)]; a trial state is scored with the next
    iteration's scale (the current state is re-scored from its stored distances, no new query)."""
    mu = prob.s["damping"]
    unit = prob.unit

    def sigma_of(k):
        return sigmas[min(k, len(sigmas) - 1)]

    terms, energy = evaluate(state, sigma_of(0))
    done = 1
    for it in range(n_iter):
        energy_next = (sum(t.energy_at(sigma_of(it + 1) / unit) for t in terms)
                       if sigma_of(it + 1) != sigma_of(it) else energy)
        step = prepare_step(terms, len(free), n_vertices, free, with_D)
        for _ in range(6):
            dx, dD, pred = step(mu)
            rot = np.linalg.norm(dx[:state.pose.size].reshape(-1, 3), axis=1).max()
            if rot > prob.s["max_rotation_step"]:  # trust region on joint rotations
                f = prob.s["max_rotation_step"] / rot
                dx, dD = dx * f, None if dD is None else dD * f
            trial = state.with_step(dx, dD)
            t_terms, t_energy = evaluate(trial, sigma_of(it + 1))
            done += 1
            if t_energy <= energy_next or pred <= 1e-12 * max(energy, 1e-30):
                break
            mu *= 10.0
        if t_energy > energy_next:
            break
        rel = (energy_next - t_energy) / max(energy_next, 1e-30)
        log.debug("it %d sigma %.3f with_D %s: energy %.6g -> %.6g (pred %.3g, mu %.1e) %s", it, sigma_of(it),
                  with_D, energy_next, t_energy, pred, mu, {k: round(v, 5) for k, v in _energies(t_terms).items()})
        state, terms, energy = trial, t_terms, t_energy
        mu = max(mu / 3.0, 1e-5)
        if rel < prob.s["tolerance"] and sigma_of(it + 1) == sigmas[-1]:
            break
    return state, energy, terms, done


def _rotation_y(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _axis_angle(R: np.ndarray) -> np.ndarray:
    """Axis-angle (3,) of a rotation matrix (3, 3)."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R).as_rotvec()


def _robust_body_points(points: np.ndarray) -> np.ndarray:
    """Scan points near the person: within 1.5 m horizontally and 1.5 m vertically of the median (far outliers out)."""
    med = np.median(points, axis=0)
    d = points - med
    keep = (np.hypot(d[:, 0], d[:, 2]) < 1.5) & (np.abs(d[:, 1]) < 1.5)
    return points[keep] if keep.sum() > 10 else points


def _auto_candidates(model: BodyModel, points: np.ndarray, beta: np.ndarray) -> list[T.BodyState]:
    """Upright initial states facing both ways along the scan's thinnest horizontal axis, feet on the scan's floor."""
    pts = _robust_body_points(points)
    xz = pts[:, [0, 2]] - np.median(pts[:, [0, 2]], axis=0)
    evals, evecs = np.linalg.eigh(xz.T @ xz)
    side = evecs[:, 1]  # widest horizontal direction: the body's left-right axis
    yaw = -np.arctan2(side[1], side[0])  # rotation about +Y taking model +X to `side`
    rest = model.rest_shape(beta)
    lo = np.percentile(pts[:, 1], 3.0)
    out = []
    for flip in (0.0, np.pi):
        R = _rotation_y(yaw + flip)
        v = rest @ R.T
        trans = np.array([np.median(pts[:, 0]) - np.median(v[:, 0]), lo - v[:, 1].min(),
                          np.median(pts[:, 2]) - np.median(v[:, 2])])
        pose = np.zeros((model.n_joints, 3))
        pose[0] = _axis_angle(R)
        # pose_body rotates about the root joint, not the origin: shift so the root stays put
        j0 = model.rest_joints(beta)[0]
        trans = trans + R @ j0 - j0
        out.append(T.BodyState(pose, trans, beta.copy(), np.zeros((model.n_vertices, 3))))
    return out


def _init_from_joints(prob: _Problem, state: T.BodyState, joints: np.ndarray) -> T.BodyState:
    """Globals fitted to given 3-D joints (J, 3) (NaN = unknown): root from a Procrustes fit, then GN."""
    model = prob.model
    valid = np.all(np.isfinite(joints), axis=1)
    if valid.sum() < 3:
        raise UnderclothError("init joints: fewer than 3 known joints; give more landmarks or no joints")
    rest_j = model.rest_joints(state.beta)
    a, b = rest_j[valid], joints[valid]
    ca, cb = a.mean(0), b.mean(0)
    U, _, Vt = np.linalg.svd((b - cb).T @ (a - ca))
    R = U @ np.diag([1, 1, np.sign(np.linalg.det(U @ Vt))]) @ Vt
    state = state.copy()
    state.pose[0] = _axis_angle(R)
    state.trans = cb - R @ ca + R @ rest_j[0] - rest_j[0]
    free = prob.free.copy()
    px = prob.proxy
    for _ in range(prob.s["iterations_joints"]):
        body = T.BodyState(state.pose, state.trans, state.beta, state.D[px.ids]).linearise(px.model)
        jt = T.joint_residuals(body, px.model.J_regressor, joints, valid, prob.unit)
        priors = T.prior_terms(state, prob.pose_sigma, prob.w["prior"], prob.pose_free, prob.fix_beta)
        dx, _, _ = solve_step([jt, *priors], len(free), px.model.n_vertices, free, False, damping=prob.s["damping"])
        state = state.with_step(dx, None)
    return state


def _joint_depth(parents: np.ndarray) -> np.ndarray:
    """(J,) depth of every joint in the kinematic tree (root 0)."""
    depth = np.zeros(len(parents), dtype=np.int64)
    for j in range(1, len(parents)):
        depth[j] = depth[parents[j]] + 1
    return depth


def _free_mask(model: BodyModel, fix_pose: bool, fix_beta: bool) -> np.ndarray:
    """(P,) bool of the optimised globals [pose | trans | beta]."""
    npose = 3 * model.n_joints
    free = np.ones(npose + 3 + model.n_betas, dtype=bool)
    if fix_pose:
        free[:npose + 3] = False
    if fix_beta:
        free[npose + 3:] = False
    return free


def fit_frame(scan: Scan, model: BodyModel, labels: np.ndarray | None = None, *, weights: dict, settings: dict,
              init: FrameFit | None = None, template: np.ndarray | None = None, beta: np.ndarray | None = None,
              fix_beta: bool = False, zero_pose: bool = False, joints: np.ndarray | None = None,
              seed: int = 0, fix_pose: bool = False) -> FrameFit:
    """Fit the body model to one scan (metres).

    labels (P,) int per scan point (0 skin, else a garment; None = all skin);
    weights {skin, outside, fit, cpl, prior, joints} (a data spec's `weights`); init a previous
    FrameFit (warm start of pose, trans, beta and T_Est); template (N, 3) initial
    T_Est (e.g. T_Fu); beta (B,) initial shape, kept with fix_beta; zero_pose
    solves T_Est and beta on a canonical (unposed) scan with no pose and no
    translation; joints (J, 3) given landmarks for the pose initialisation (NaN
    = unknown), also a term of every globals evaluation when weights["joints"] > 0;
    settings a data spec's `solver:` mapping; fix_pose keeps the
    pose and translation of `init` (detail refinement on the registration's pose).
    """
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=int(settings["blas_threads"]), user_api="blas"):
        return _fit_frame(scan, model, labels, weights, init, template, beta, fix_beta, zero_pose, joints, settings,
                          seed, fix_pose)


def _fit_frame(scan, model, labels, weights, init, template, beta, fix_beta, zero_pose, joints, s, seed, fix_pose):
    """fit_frame's body, run with the BLAS thread limit in place."""
    t_start, c_start = time.perf_counter(), time.process_time()

    w = dict(weights)
    if scan.n_points == 0:
        raise UnderclothError(f"{scan.path or 'scan'}: no points to fit; check the scan file")
    labels = np.zeros(scan.n_points, dtype=np.int64) if labels is None else np.asarray(labels).reshape(-1)
    if labels.shape[0] != scan.n_points:
        raise UnderclothError(f"{scan.path or 'scan'}: {labels.shape[0]} labels for {scan.n_points} points; "
                              "give one label per scan point")
    from toolkit.geometry import PointIndex

    is_skin = labels == 0
    if fix_pose and init is None:
        raise ValueError("fit_frame: fix_pose keeps the pose of init; give init")
    hold_pose = zero_pose or fix_pose
    given = None if joints is None else np.asarray(joints, dtype=np.float64).reshape(model.n_joints, 3)
    prob = _problem(scan, model, is_skin, w, s, hold_pose, fix_beta, seed, PointIndex(scan.points), given)
    cold = init is None and joints is None and not zero_pose
    coarse = prob
    if cold and prob.any_cloth:
        # automatic alignment to the whole scan first (every point skin), then the labelled objective
        coarse = _problem(scan, model, np.ones(scan.n_points, dtype=bool),
                          dict(w, skin=w["skin"] if w["skin"] > 0 else w["outside"]), s, hold_pose, fix_beta, seed,
                          prob.index, given)
    timings = {"setup": time.perf_counter() - t_start}
    sig = [float(x) for x in s["sigma_m"]]
    iters = 0

    t0 = time.perf_counter()
    b0 = np.zeros(model.n_betas) if beta is None else np.asarray(beta, dtype=np.float64).reshape(model.n_betas)
    if init is not None:
        state = T.BodyState(np.asarray(init.pose, dtype=np.float64).reshape(model.n_joints, 3).copy(),
                            np.asarray(init.trans, dtype=np.float64).copy(),
                            b0.copy() if beta is not None else np.asarray(init.beta, dtype=np.float64).copy(),
                            np.zeros((model.n_vertices, 3)))
        state.D = np.asarray(init.T_Est, dtype=np.float64) - model.rest_shape(state.beta)
    else:
        state = T.BodyState(np.zeros((model.n_joints, 3)), np.zeros(3), b0, np.zeros((model.n_vertices, 3)))
        if zero_pose:
            pass
        elif joints is not None:
            state = _init_from_joints(prob, state, np.asarray(joints, dtype=np.float64).reshape(model.n_joints, 3))
        else:
            best = None
            trunk_free = prob.free.copy()
            trunk_free[:3 * model.n_joints] &= np.repeat(_joint_depth(model.parents) <= s["pose_depth_stages"][0], 3)
            flip_eval = partial(_evaluate_proxy, coarse, n_skin=int(s["flip_skin_points"]))
            for cand in _auto_candidates(model, scan.points, b0):
                c_state, c_energy, _, n_it = _iterate(coarse, flip_eval, cand, s["iterations_flip"], sig[:1], False,
                                                      trunk_free, prob.proxy.model.n_vertices)
                iters += n_it
                if best is None or c_energy < best[1]:
                    best = (c_state, c_energy)
            state = best[0]
    if template is not None:
        state.D = np.asarray(template, dtype=np.float64) - model.rest_shape(state.beta)
    timings["init"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    depth = _joint_depth(model.parents)
    n_skin = int(s["globals_skin_points"])
    stages = [(coarse, d) for d in s["pose_depth_stages"]] if init is None else []
    if not stages or coarse is not prob:
        stages.append((prob, int(depth.max())))
    if not prob.free.any():
        stages = []
    for k, (p, max_depth) in enumerate(stages):
        free = prob.free.copy()
        free[:3 * model.n_joints] &= np.repeat(depth <= max_depth, 3)
        state, _, _, n_it = _iterate(p, partial(_evaluate_proxy, p, n_skin=n_skin), state, s["iterations_globals"],
                                     sig if (k == 0 and init is None) else sig[-1:], False, free,
                                     prob.proxy.model.n_vertices)
        iters += n_it
    timings["globals"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    free = prob.free.copy()
    if not s["free_form_pose"] or (init is not None and not s["warm_free_form_pose"]):
        free[:3 * model.n_joints + 3] = False
    n_free = s["iterations_free"]
    if init is not None and not hold_pose:
        n_free = s["iterations_free_warm"]
    state, energy, terms, n_it = _iterate(prob, partial(_evaluate, prob, with_globals=bool(free.any())), state,
                                          n_free, sig[-1:], True, free, model.n_vertices)
    iters += n_it
    timings["free_form"] = time.perf_counter() - t0
    timings["total"] = time.perf_counter() - t_start
    timings["cpu"] = time.process_time() - c_start
    from toolkit.body.lbs import pose_body

    T_est = state.template(model)
    posed = pose_body(model, state.pose, state.trans, state.beta, T_est)
    return FrameFit(pose=state.pose, trans=state.trans, beta=state.beta, T_Est=T_est, vertices=posed.vertices,
                    faces=model.f.copy(), energies=_energies(terms), iterations=iters, timings=timings)
