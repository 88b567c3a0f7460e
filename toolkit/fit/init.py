"""A frame's first state: every way the fit of a scan finds where to start from.

- `warm_state`: a previous fit's pose, translation and beta with a given template: for stage 1 the
  previous frame's fit with T_Est reset to T(beta) (`registration_start`), for the refinement the
  registration's pose with the fusion shape T_Fu.
- `rest_state`: the zero pose at the origin (the fusion mesh, fitted to the canonical fusion scan).
- `from_joints`: given 3-D landmarks (init_joints.npz; the INRIA protocol): root by Procrustes, then
  Gauss-Newton on the joints.
- `automatic`: no previous frame and no landmarks: the candidates of the pose search over the kinematic
  tree (toolkit.fit.pose_search: any pose, from the scan points alone) and the upright pose facing
  either way along the scan's thinnest horizontal axis; a few globals iterations on each; the two best
  after them and the search's first go on to the globals stage, which keeps the lower energy (both
  compared without the body-to-scan term, a convergence aid that charges body surface hidden by
  contact, a palm on the hip, as unexplained).

- `second_look`: an automatic cold start's fit that looks bad, its limbs searched again on its fitted
  trunk (also with its spine searched again and, when the spine twists far, on its pelvis turned under
  the chest), and each limb searched again on the others on the fit and its best runner-up trunk: the
  starts of more fits, tried in turn
  (toolkit.fit.stages.register_frame keeps a lower energy).

`registration_start` chooses among them for stage 1 and returns the objective a cold start aligns with
first (every point skin; toolkit.fit.objective.all_skin_objective).
"""

from __future__ import annotations

from functools import partial

import numpy as np
from scipy.spatial.transform import Rotation

from toolkit.body.model import BodyModel
from toolkit.errors import UnderclothError
from toolkit.fit import terms as T
from toolkit.fit.frame import FrameFit, iterate
from toolkit.fit.objective import (Objective, all_skin_objective, comparable_energy, evaluate_proxy, joint_depth,
                                   priors)
from toolkit.fit.solver import solve_step
from toolkit.scan import Scan


def warm_state(model: BodyModel, pose: np.ndarray, trans: np.ndarray, beta: np.ndarray,
               T_est: np.ndarray) -> T.BodyState:
    """The state of a previous fit: pose (J, 3), trans (3,), beta (B,), T_Est (N, 3) (copies)."""
    beta = np.asarray(beta, dtype=np.float64).reshape(model.n_betas).copy()
    return T.BodyState(np.asarray(pose, dtype=np.float64).reshape(model.n_joints, 3).copy(),
                       np.asarray(trans, dtype=np.float64).copy(), beta,
                       np.asarray(T_est, dtype=np.float64) - model.rest_shape(beta))


def rest_state(model: BodyModel, beta: np.ndarray | None = None) -> T.BodyState:
    """Zero pose and translation, shape beta (B,) (None = the mean shape), T_Est = M(beta, 0)."""
    b = np.zeros(model.n_betas) if beta is None else np.asarray(beta, dtype=np.float64).reshape(model.n_betas)
    return T.BodyState(np.zeros((model.n_joints, 3)), np.zeros(3), b, np.zeros((model.n_vertices, 3)))


def _rotation_y(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _axis_angle(R: np.ndarray) -> np.ndarray:
    """Axis-angle (3,) of a rotation matrix (3, 3)."""
    return Rotation.from_matrix(R).as_rotvec()


def from_joints(obj: Objective, state: T.BodyState, joints: np.ndarray) -> T.BodyState:
    """Globals of `state` fitted to given 3-D joints (J, 3) (NaN = unknown): root from a Procrustes fit,
    then solver.iterations_joints Gauss-Newton steps on the joints and the priors."""
    model = obj.model
    joints = np.asarray(joints, dtype=np.float64).reshape(model.n_joints, 3)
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
    free = obj.free.copy()
    px = obj.proxy
    for _ in range(obj.s["iterations_joints"]):
        body = T.BodyState(state.pose, state.trans, state.beta, state.D[px.ids]).linearise(px.model)
        jt = T.joint_residuals(body, px.model.J_regressor, joints, valid, obj.unit)
        dx, _, _ = solve_step([jt, *priors(obj, state)], len(free), px.model.n_vertices, free, False, damping=obj.s["damping"])
        state = state.with_step(dx, None)
    return state


def _near_person(points: np.ndarray) -> np.ndarray:
    """(P,) bool: scan points (P, 3) near the person, within 1.5 m horizontally and 1.5 m vertically of the
    median (far outliers out; every point when fewer than 11 are)."""
    med = np.median(points, axis=0)
    d = points - med
    keep = (np.hypot(d[:, 0], d[:, 2]) < 1.5) & (np.abs(d[:, 1]) < 1.5)
    return keep if keep.sum() > 10 else np.ones(len(points), dtype=bool)


def upright_candidates(model: BodyModel, points: np.ndarray, beta: np.ndarray) -> list[T.BodyState]:
    """Upright states facing both ways along the thinnest horizontal axis of the scan points (P, 3), feet on
    the scan's floor, shape beta (B,)."""
    pts = points[_near_person(points)]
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


def automatic(coarse: Objective, scan: Scan, beta: np.ndarray, skin: np.ndarray) -> tuple[list[T.BodyState], int]:
    """First states of a cold start on the scan's points near the person (and the normals of those
    labelled skin, skin (P,) bool: body surface behind skin is hidden by contact, behind cloth it is
    merely covered), shape beta (B,): the pose search's candidates (toolkit.fit.pose_search) and the
    two upright states, ranked by the search's own score (body on the scan, scan covered), each after
    solver.iterations_flip globals iterations (trunk and legs only, the first Geman-McClure scale,
    solver.flip_skin_points skin points, stopping once settled: toolkit.fit.frame.iterate) on the
    `coarse` objective. Returned: the two of lowest energy after those iterations (without the
    body-to-scan convergence aid: toolkit.fit.objective.comparable_energy) and, when another, the one
    the search ranks first (the globals stage runs from each and keeps the lowest energy): the flip
    iterations hold the arms, so they rank trunks, not arms (a clothed random pose: the runner-up, its
    right arm right and its left shoulder 46 degrees off, ends at 4.6 mm where the first, its right arm
    turned about the bone, ends at 6.9); (states, evaluations)."""
    from toolkit.fit.pose_search import search

    model, s = coarse.model, coarse.s
    trunk_free = coarse.free.copy()
    trunk_free[:3 * model.n_joints] &= np.repeat(joint_depth(model.parents) <= s["pose_depth_stages"][0], 3)
    flip_eval = partial(evaluate_proxy, coarse, n_skin=int(s["flip_skin_points"]))
    near = _near_person(scan.points)
    ranked = search(scan.points[near], model, beta, s["pose_search"],
                    also=upright_candidates(model, scan.points, beta),
                    normals=scan.normals[near] * skin[near, None])
    states, energies, n = [], [], 0
    for cand in ranked:
        c_state, _, c_terms, n_it = iterate(coarse, flip_eval, cand, s["iterations_flip"],
                                            [float(s["sigma_m"][0])], False, trunk_free,
                                            coarse.proxy.model.n_vertices, settle=True)
        states.append(c_state)
        energies.append(comparable_energy(c_terms))
        n += n_it
    keep = dict.fromkeys([*np.argsort(energies, kind="stable")[:2].tolist(), 0])
    return [states[k] for k in keep], n


def second_look(obj: Objective, scan: Scan, fit) -> list[T.BodyState]:
    """The first states of a cold start's second fits (FrameFit `fit`), in the order they are tried: its
    trunk, translation and shape with its limbs searched again from scratch, then the fit itself and its
    best runner-up trunk with each limb searched again on the others (toolkit.fit.pose_search.search_limbs,
    on the scan's points near the person). The root stage's trunk is coarse and a limb searched on a wrong
    trunk takes a wrong basin (a clothed squat's right arm 105 degrees off, 21.6 mm); on the fitted trunk
    the search finds it."""
    from toolkit.fit.pose_search import search_limbs

    model = obj.model
    near = _near_person(scan.points)
    state = T.BodyState(fit.pose, fit.trans, fit.beta, np.zeros((model.n_vertices, 3)))
    return search_limbs(scan.points[near], model, state, obj.s["pose_search"],
                        normals=scan.normals[near] * obj.scan_is_skin[near, None], others=fit.runner_ups)


def registration_start(obj: Objective, scan: Scan, previous: FrameFit | None,
                       joints: np.ndarray | None) -> tuple[list[T.BodyState], Objective, bool, int]:
    """Stage 1's first states of a frame: from given joints when there are any, else from the previous
    frame's fit, else automatic (aligned with every point skin first when some are cloth). Returns (states,
    the objective of the first globals sub-stages, warm: whether the state is a previous fit's, evaluations).

    From a previous fit only its pose, translation and beta are taken; T_Est starts again at T(beta). A
    free-form template can take up part of the pose (an arm bent in T_Est with the shoulder's rotation short
    by as much explains the scan as well), and a template carried from frame to frame hands what it took
    up on and adds to it along the chain of warm starts: on a 120-frame sequence the detailed error rose
    within every chunk and from key frame to key frame (README, "Tracking large motions")."""
    model = obj.model
    if joints is not None:
        return [from_joints(obj, rest_state(model), joints)], obj, False, 0
    if previous is not None:
        return [warm_state(model, previous.pose, previous.trans, previous.beta, model.rest_shape(previous.beta))], \
            obj, True, 0
    coarse = all_skin_objective(obj, scan) if obj.any_cloth else obj
    starts, n = automatic(coarse, scan, np.zeros(model.n_betas), obj.scan_is_skin)
    return starts, coarse, False, n
