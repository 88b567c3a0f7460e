"""The single-frame objective (paper Sec. 4.1, supplementary 1.2), each term assembled next to its weighting.

    E(theta, beta, T_Est) = l_skin E_skin + l_outside E_outside + l_fit E_fit + l_detail E_detail + l_cpl E_cpl
                            + l_prior E_prior

- E_skin: skin-labelled scan points to the body surface, Geman-McClure robust, normal-gated;
  in the globals stage also body vertices to the skin points (the reverse term, a convergence aid).
- E_outside: body vertices outside the cloth-labelled scan pushed back inside.
- E_fit: body vertices pulled to the cloth, weighted per vertex by exp(-d_geo / tau), d_geo the
  geodesic distance on the body from the vertices whose nearest scan point is skin (`cloth_weights`),
  Geman-McClure robust at solver.fit_sigma_m, longer on the parts of solver.fit_sigma_part_m (`fit_scales`).
- E_detail (in the refinement, l_detail = refine.detail, and in the fusion mesh, fusion.detail; toolkit.fit.detail): the
  same vertices pulled along their normals by the short-scale part of their gap to the cloth, so the body takes
  the cloth's shape at scales shorter than solver.detail_smooth_m (a belly under a shirt), not its distance.
- E_cpl: T_Est coupled to the model's own shape M(beta, 0) on the mesh edges and vertices,
  stiffer on head, hands and feet (`coupling`, the spec's `cpl_part_factor`, via `part_values`); or, with a
  rest displacement (`cpl_rest`, the refinement with solver.refine_cpl_template), to a given template.
- E_prior: pose ~ N(0, sigma) per joint and axis (`pose_sigma`; solver.cold_pose_prior_scale times wider in
  an automatic cold start on skin- and cloth-labelled points), beta ~ N(0, I), and the joint limits of
  elbows and knees (bend range, upper-bone direction; toolkit.body.limbs) as a penalty beyond them
  (solver.joint_limit_sigma).
- With given landmarks (init_joints.npz) and weights.joints > 0, the joints term.

The residuals and Jacobians are in toolkit.fit.terms; weights are a data spec's `weights`, settings its
`solver:` mapping. An `Objective` is what stays fixed during one fit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from toolkit.body.limbs import JointLimits, joint_limits
from toolkit.body.model import BodyModel
from toolkit.body.parts import semantic_groups
from toolkit.errors import UnderclothError
from toolkit.fit import terms as T
from toolkit.fit.detail import detail_term
from toolkit.geometry import GeodesicField, PointIndex, mesh_edges, vertex_normals
from toolkit.scan import Scan

TERM_NAMES = ("skin", "skin_reverse", "outside", "fit", "detail", "cpl", "pose_prior", "shape_prior", "joint_limits",
              "joints")


@dataclass
class Proxy:
    """A vertex subset of the model for the globals stage: model (BodyModel on the subset, same joints),
    ids (M,) model vertex ids, normals (M, 3) rest vertex normals."""

    model: BodyModel
    ids: np.ndarray
    normals: np.ndarray


def proxy(model: BodyModel, n_target: int) -> Proxy:
    """The joint regressor's support plus evenly spread vertices, about n_target in all (cached per model);
    its J_regressor is the model's restricted to the subset, so J(beta) is exact."""
    key = ("fit_proxy", n_target)
    if key not in model._cache:
        Jr = model.J_regressor.toarray() if sp.issparse(model.J_regressor) else model.J_regressor
        keep = np.abs(Jr).sum(0) > 0
        step = max(1, int(np.ceil(model.n_vertices / max(n_target - keep.sum(), 1))))
        keep[::step] = True
        ids = np.flatnonzero(keep)
        sub = BodyModel(v_template=model.v_template[ids], f=np.array([[0, 1, 2]]), shapedirs=model.shapedirs[ids],
                        J_regressor=Jr[:, ids], weights=model.weights[ids], parents=model.parents,
                        posedirs=None if model.posedirs is None else model.posedirs[ids], gender=model.gender,
                        joint_names=model.joint_names, source=model.source, path=model.path)
        model._cache[key] = Proxy(sub, ids, vertex_normals(model.v_template, model.f)[ids])
    return model._cache[key]


@dataclass
class Objective:
    """Everything fixed during one frame's fit: the model, settings s and weights w, the length unit, the
    E_skin point subset, the scan with its skin flags and KD-tree, the geodesic field of E_fit's weights and
    E_detail's bands, E_cpl's operator K and rest displacement cpl_rest (N, 3) (residuals K (D - cpl_rest);
    None = 0: T_Est coupled to M(beta, 0)), the pose prior sigmas and joint limits, the optimised variables
    (pose_free (J,), free (P,) over [pose | trans | beta], hold_pose, hold_beta), the globals-stage proxy, and
    given joints (J, 3) or None."""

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
    index: PointIndex
    geodesic: GeodesicField | None
    K: sp.csr_matrix
    pose_sigma: np.ndarray
    limits: JointLimits
    pose_free: np.ndarray
    free: np.ndarray
    hold_pose: bool
    hold_beta: bool
    proxy: Proxy
    joints: np.ndarray | None = None
    cpl_rest: np.ndarray | None = None


def skin_mask(scan: Scan, labels: np.ndarray | None) -> np.ndarray:
    """(P,) bool: the scan points labelled skin (labels (P,) int, 0 skin, else a garment; None = all skin)."""
    if scan.n_points == 0:
        raise UnderclothError(f"{scan.path or 'scan'}: no points to fit; check the scan file")
    if labels is None:
        return np.ones(scan.n_points, dtype=bool)
    labels = np.asarray(labels).reshape(-1)
    if labels.shape[0] != scan.n_points:
        raise UnderclothError(f"{scan.path or 'scan'}: {labels.shape[0]} labels for {scan.n_points} points; "
                              "give one label per scan point")
    return labels == 0


def objective(scan: Scan, model: BodyModel, is_skin: np.ndarray, weights: dict, settings: dict, hold_pose: bool,
              hold_beta: bool, seed: int = 0, index: PointIndex | None = None,
              joints: np.ndarray | None = None, cpl_rest: np.ndarray | None = None,
              pose_prior_scale: float = 1.0) -> Objective:
    """The objective of a fit: scan points with skin flags is_skin (P,) bool (E_skin uses a random subset of
    at most max_skin_points skin points), pose and translation held (hold_pose) or beta held (hold_beta),
    the scan's PointIndex (built when None), given joints (J, 3) (NaN = unknown) for a landmark term in
    every globals evaluation when weights["joints"] > 0, E_cpl's rest displacement cpl_rest (N, 3) from
    M(beta, 0) (None: none), the pose prior's sigmas times pose_prior_scale."""
    s, w = settings, dict(weights)
    w.setdefault("detail", 0.0)  # the refinement's (refine.detail) and the all-cloth fusion's; other fits have none
    unit = float(s["length_unit_m"])
    skin_idx = np.flatnonzero(is_skin)
    np.random.default_rng(seed).shuffle(skin_idx)
    skin_idx = skin_idx[: int(s["max_skin_points"])]
    pose_free = np.full(model.n_joints, not hold_pose)
    pose_free[0] = False
    any_skin, any_cloth = bool(is_skin.any()), bool((~is_skin).any())
    if joints is not None:
        joints = np.asarray(joints, dtype=np.float64).reshape(model.n_joints, 3)
    return Objective(model=model, s=s, w=w, unit=unit, skin_points=scan.points[skin_idx],
                     skin_normals=scan.normals[skin_idx], scan_points=scan.points, scan_normals=scan.normals,
                     scan_is_skin=is_skin, any_skin=any_skin, any_cloth=any_cloth,
                     index=PointIndex(scan.points) if index is None else index,
                     geodesic=geodesic(model) if any_cloth else None,
                     K=coupling(model, s, w["cpl"], unit), pose_sigma=pose_prior_scale * pose_sigma(model, s),
                     limits=model_limits(model, s), pose_free=pose_free,
                     free=free_mask(model, hold_pose, hold_beta), hold_pose=hold_pose, hold_beta=hold_beta,
                     proxy=proxy(model, int(s["proxy_vertices"])),
                     joints=joints if joints is not None and w["joints"] > 0 else None, cpl_rest=cpl_rest)


def all_skin_objective(obj: Objective, scan: Scan, seed: int = 0) -> Objective:
    """The same fit (its pose prior too) with every scan point skin (l_skin, or l_outside when l_skin = 0):
    the automatic alignment of a cold start, before the labelled objective takes over."""
    w = dict(obj.w, skin=obj.w["skin"] if obj.w["skin"] > 0 else obj.w["outside"])
    out = objective(scan, obj.model, np.ones(scan.n_points, dtype=bool), w, obj.s, obj.hold_pose, obj.hold_beta,
                    seed, obj.index, obj.joints)
    out.pose_sigma = obj.pose_sigma
    return out


def geodesic(model: BodyModel) -> GeodesicField:
    """Heat-method geodesic field on the model's template mesh, built once per model (E_fit's weights)."""
    if "fit_geodesic" not in model._cache:
        model._cache["fit_geodesic"] = GeodesicField(model.v_template, model.f)
    return model._cache["fit_geodesic"]


def skin_distance(obj: Objective, skin_full: np.ndarray) -> np.ndarray:
    """(N,) the geodesic distance (m) on the body from the vertices skin_full (N,) bool whose nearest scan point
    is skin; inf everywhere when the scan has no skin or no vertex is near it."""
    if not obj.any_skin or not skin_full.any():
        return np.full(obj.model.n_vertices, np.inf)
    return obj.geodesic.distance(skin_full)


def cloth_weights(obj: Objective, d_geo: np.ndarray) -> np.ndarray:
    """(N,) E_fit weights exp(-d_geo / tau) from the geodesic distances d_geo (N,) to skin (`skin_distance`;
    uniform without skin in the scan), at least the part's solver.fit_weight_floor: there cloth far from any
    skin holds the body too (the feet in socks), E_fit's robust cost (fit_sigma_m) keeping loose cloth from
    pulling much."""
    if not obj.any_skin:
        return np.ones(obj.model.n_vertices)
    w = np.where(np.isfinite(d_geo), np.exp(-d_geo / obj.s["tau_m"]), 0.0)
    return np.maximum(w, fit_weight_floor(obj.model, obj.s))


def fit_weight_floor(model: BodyModel, s: dict) -> np.ndarray:
    """(N,) the smallest E_fit weight per vertex (solver.fit_weight_floor per body part, 0 elsewhere)."""
    return part_values(model, s["fit_weight_floor"], 0.0, "fit_weight_floor")


def fit_scales(model: BodyModel, s: dict) -> np.ndarray | None:
    """(N,) E_fit's Geman-McClure scale per vertex (m): solver.fit_sigma_m, the larger of it and
    solver.fit_sigma_part_m on those parts; None (squared distance everywhere) without fit_sigma_m."""
    if s["fit_sigma_m"] is None:
        return None
    return part_values(model, s["fit_sigma_part_m"], s["fit_sigma_m"], "fit_sigma_part_m")


def detail_scales(model: BodyModel, s: dict) -> np.ndarray:
    """(N,) E_detail's smoothing scale per vertex (m): solver.detail_smooth_m, the larger of it and
    solver.detail_smooth_part_m on those parts."""
    return part_values(model, s["detail_smooth_part_m"], s["detail_smooth_m"], "detail_smooth_part_m")


def part_values(model: BodyModel, values: dict, base: float, key: str) -> np.ndarray:
    """(N,) a per-vertex setting from a per-part mapping of the spec (solver.`key`): values[group] on the
    model's semantic groups (the larger of it and base), base elsewhere; cached per model and setting (read
    only)."""
    cache_key = ("part_values", key, float(base), tuple(sorted(values.items())))
    if cache_key in model._cache:
        return model._cache[cache_key]
    groups = semantic_groups(model)
    out = np.full(model.n_vertices, float(base))
    for name, v in values.items():
        if name not in groups:
            raise UnderclothError(f"data spec solver.{key}: unknown body part '{name}'; "
                                  f"use one of {sorted(groups)}")
        out[groups[name]] = np.maximum(out[groups[name]], float(v))
    model._cache[cache_key] = out
    return out


def coupling(model: BodyModel, s: dict, weight: float, unit: float) -> sp.csr_matrix:
    """E_cpl's scalar operator K (edges + a weak vertex term cpl_vertex, the part factors, l_cpl over the
    counts and the unit folded in), cached per model."""
    key = ("fit_cpl", weight, unit, s["cpl_vertex"], tuple(sorted(s["cpl_part_factor"].items())))
    if key not in model._cache:
        edges = mesh_edges(model.f)
        pf = part_values(model, s["cpl_part_factor"], 1.0, "cpl_part_factor")
        ew = weight * np.maximum(pf[edges[:, 0]], pf[edges[:, 1]]) / len(edges) / unit**2
        vw = weight * s["cpl_vertex"] * pf / model.n_vertices / unit**2
        model._cache[key] = T.coupling_operator(model.n_vertices, edges, ew, vw)
    return model._cache[key]


def pose_sigma(model: BodyModel, s: dict) -> np.ndarray:
    """(J, 3) E_prior's pose standard deviations (radians) from solver.pose_prior_sigma (default + per joint),
    then solver.pose_prior_axis_sigma (per joint and axis)."""
    spec = s["pose_prior_sigma"]
    sig = np.full((model.n_joints, 3), float(spec["default"]))
    for key, values in (("pose_prior_sigma", {k: v for k, v in spec.items() if k != "default"}),
                        ("pose_prior_axis_sigma", s["pose_prior_axis_sigma"])):
        for name, v in values.items():
            if name not in model.joint_names:
                raise UnderclothError(f"data spec solver.{key}: unknown joint '{name}'")
            if np.size(v) not in (1, 3):
                raise UnderclothError(f"data spec solver.{key}.{name}: give 3 values (x, y, z), not {v}")
            sig[model.joint_names.index(name)] = np.asarray(v, dtype=np.float64)
    return sig


def model_limits(model: BodyModel, s: dict) -> JointLimits:
    """The joint limits of the model's limbs (solver.pose_search.limbs), cached per model and limbs."""
    key = ("fit_limits", repr(s["pose_search"]["limbs"]))
    if key not in model._cache:
        model._cache[key] = joint_limits(list(model.joint_names), model.parents, model.rest_joints(),
                                         s["pose_search"]["limbs"])
    return model._cache[key]


def priors(obj: Objective, state: T.BodyState) -> list[T.TermLin]:
    """E_prior at a state: the pose and shape priors and the joint-limit penalty (l_prior each)."""
    return [*T.prior_terms(state, obj.pose_sigma, obj.w["prior"], obj.pose_free, obj.hold_beta),
            T.limit_term(state, obj.limits, obj.w["prior"], float(obj.s["joint_limit_sigma"]), obj.pose_free)]


def joint_depth(parents: np.ndarray) -> np.ndarray:
    """(J,) depth of every joint in the kinematic tree (root 0)."""
    depth = np.zeros(len(parents), dtype=np.int64)
    for j in range(1, len(parents)):
        depth[j] = depth[parents[j]] + 1
    return depth


def free_mask(model: BodyModel, hold_pose: bool, hold_beta: bool) -> np.ndarray:
    """(P,) bool of the optimised globals [pose | trans | beta]."""
    npose = 3 * model.n_joints
    free = np.ones(npose + 3 + model.n_betas, dtype=bool)
    if hold_pose:
        free[:npose + 3] = False
    if hold_beta:
        free[npose + 3:] = False
    return free


def data_terms(obj: Objective, body, sigma: float, reverse: bool, vertex_ids: np.ndarray | None,
               body_normals: np.ndarray | None = None) -> list[T.TermLin]:
    """The body-vertex terms (E_skin's reverse part, E_outside, E_fit with its geodesic weights, and on the full
    body E_detail) for the posed vertices of `body`, which are the model's vertices vertex_ids (M,) (None =
    all), with posed unit normals body_normals (M, 3) (computed on the full mesh when the cloth terms'
    normal test solver.cloth_normal_min_dot or E_detail needs them and none are given)."""
    w, s, unit = obj.w, obj.s, obj.unit
    reverse = reverse and obj.any_skin and w["skin"] > 0 and s["skin_reverse"] > 0
    cloth_on = obj.any_cloth and (w["outside"] > 0 or w["fit"] > 0)
    detail_on = obj.any_cloth and w["detail"] > 0 and vertex_ids is None
    if not (reverse or cloth_on or detail_on):
        return []
    if ((cloth_on and s["cloth_normal_min_dot"] is not None) or detail_on) and body_normals is None:
        body_normals = vertex_normals(body.vertices, obj.model.f)
    dist, idx = obj.index.nearest(body.vertices)
    near = dist < s["max_vertex_dist_m"]
    targets, normals = obj.scan_points[idx], obj.scan_normals[idx]
    skin_v = near & obj.scan_is_skin[idx]
    out = []
    if reverse:
        out.append(T.skin_reverse_term(body, np.flatnonzero(skin_v), targets, normals,
                                       w["skin"] * s["skin_reverse"], sigma, unit, body_normals, s["normal_min_dot"]))
    if cloth_on or detail_on:
        full = skin_v
        if vertex_ids is not None:
            full = np.zeros(obj.model.n_vertices, dtype=bool)
            full[vertex_ids[skin_v]] = True
        d_geo = skin_distance(obj, full)
    if cloth_on:
        fit_w, fit_sigma = cloth_weights(obj, d_geo), fit_scales(obj.model, s)
        if vertex_ids is not None:
            fit_w = fit_w[vertex_ids]
            fit_sigma = None if fit_sigma is None else fit_sigma[vertex_ids]
        out.extend(T.cloth_terms(body, targets, normals, near & ~obj.scan_is_skin[idx], fit_w,
                                 w["outside"], w["fit"], unit, fit_sigma, body_normals, s["cloth_normal_min_dot"]))
    if detail_on:
        under = near & ~obj.scan_is_skin[idx] & (d_geo > s["detail_skin_m"])
        if s["cloth_normal_min_dot"] is not None:
            under &= np.einsum("ic,ic->i", body_normals, normals) > s["cloth_normal_min_dot"]
        out.append(detail_term(obj, body, under, body_normals, detail_scales(obj.model, s)))
    return out


def joint_terms(obj: Objective, body, J_regressor) -> list[T.TermLin]:
    """The landmark term of the given joints, l = weights.joints (none without joints or with weight 0)."""
    if obj.joints is None:
        return []
    valid = np.all(np.isfinite(obj.joints), axis=1)
    return [T.joint_residuals(body, J_regressor, np.nan_to_num(obj.joints), valid, obj.unit, obj.w["joints"])]


def evaluate(obj: Objective, state: T.BodyState, sigma: float, with_globals: bool = True):
    """Every term of the full model linearised at `state` (globals and T_Est, or T_Est only), at
    Geman-McClure scale sigma: (terms, true energy)."""
    model, w = obj.model, obj.w
    body = state.linearise(model, with_globals)
    out = []
    if obj.any_skin and w["skin"] > 0:
        out.append(T.skin_term(body, model.f, obj.skin_points, w["skin"], sigma, obj.unit, obj.skin_normals,
                               obj.s["normal_min_dot"]))
    out.extend(data_terms(obj, body, sigma, False, None))
    out.append(T.coupling_term(state.D if obj.cpl_rest is None else state.D - obj.cpl_rest, obj.K))
    out.extend(priors(obj, state))
    if with_globals:
        out.extend(joint_terms(obj, body, model.J_regressor))
    return out, sum(t.energy for t in out)


def evaluate_proxy(obj: Objective, state: T.BodyState, sigma: float, n_skin: int):
    """The globals-stage terms on the proxy vertex subset (T_Est fixed, so E_cpl is left out), with the
    first n_skin skin points and the body-to-skin reverse term: (terms, energy)."""
    px, w = obj.proxy, obj.w
    sub_state = T.BodyState(state.pose, state.trans, state.beta, state.D[px.ids])
    body = sub_state.linearise(px.model, with_template=False)
    out = []
    n = None
    if (obj.any_skin and w["skin"] > 0) or obj.s["cloth_normal_min_dot"] is not None:
        n = np.einsum("nab,nb->na", body.d_template, px.normals)
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    if obj.any_skin and w["skin"] > 0:
        out.append(T.skin_vertex_term(body, n, obj.skin_points[:n_skin], w["skin"], sigma, obj.unit,
                                      obj.skin_normals[:n_skin], obj.s["normal_min_dot"]))
    out.extend(data_terms(obj, body, sigma, True, px.ids, n))
    out.extend(priors(obj, state))
    out.extend(joint_terms(obj, body, px.model.J_regressor))
    return out, sum(t.energy for t in out)


def comparable_energy(terms: list[T.TermLin]) -> float:
    """The energy of evaluated terms without E_skin's reverse part: what fits from different first states
    are compared by. The reverse term (body vertices to the skin points) is a convergence aid of the
    globals stage; it charges body surface that no scan point can show (a palm pressed on the hip, an
    arm against the side) at the full outlier cost, so it ranks poses with such contact below poses
    without (hands on hips below hanging arms)."""
    return float(sum(t.energy for t in terms if t.name != "skin_reverse"))


def comparable_fit_energy(fit) -> float:
    """`comparable_energy` of a FrameFit, from its energies dict."""
    return float(fit.energies["total"] - fit.energies["skin_reverse"])


def energies(terms: list[T.TermLin]) -> dict:
    """{term name: weighted energy, total} of evaluated terms (every name of TERM_NAMES present)."""
    e = {name: 0.0 for name in TERM_NAMES}
    for t in terms:
        e[t.name] += t.energy
    e["total"] = sum(e[n] for n in TERM_NAMES)
    return e
