"""The paper's fitting stages on one frame, each a named entry point (Zhang et al., CVPR 2017, Sec. 4).

All minimise E = l_skin E_skin + l_outside E_outside + l_fit E_fit + l_cpl E_cpl + l_prior E_prior
(toolkit.fit.objective) with the weights they are given (a data spec's `weights`, adjusted per stage by
the caller) and the spec's `solver:` settings; they differ in what is held and where they start:

- `register_frame` (Sec. 4.1, stage 1): T_cloth^k and theta_k on scan k, pose free, from the previous frame
  or given joints or an automatic alignment;
- `fit_fusion_mesh` (Sec. 4.2, stage 4): T_Fu and beta on the canonical fusion scan, pose held at zero;
- `refine_frame` (Sec. 4.3, stage 5): the detailed T_Est^k from T_Fu, beta held, the registration's pose held.
"""

from __future__ import annotations

import numpy as np

from toolkit.body.model import BodyModel
from toolkit.fit.frame import Clock, FrameFit, solve, solver_threads
from toolkit.fit.init import registration_start, rest_state, second_look, warm_state
from toolkit.fit.objective import comparable_fit_energy, objective, skin_mask
from toolkit.scan import Scan


def register_frame(scan: Scan, model: BodyModel, weights: dict, settings: dict, labels: np.ndarray | None = None,
                   previous: FrameFit | None = None, joints: np.ndarray | None = None, seed: int = 0) -> FrameFit:
    """Stage 1 (Sec. 4.1, every point skin for textured scans): the clothed template T_cloth^k and pose theta_k fitted to one scan (metres): the full
    objective with pose, translation, beta and T_Est free. labels (P,) per scan point (0 skin, else cloth;
    None = all skin, as textured scans are registered); previous: the previous frame's fit (warm start);
    joints (J, 3) given landmarks (NaN = unknown) to start from instead, also held by a landmark term of
    weight weights["joints"]. The same fit with other weights and labels gives the baselines.

    An automatic cold start (no previous fit, no joints) on points labelled skin and cloth has a pose prior
    solver.cold_pose_prior_scale times wider. An automatic cold start whose fit looks bad (energy without the
    reverse term above solver.pose_search.second_look_energy) is fitted again from each of the second look's
    starts in turn (toolkit.fit.init.second_look: its own trunk with the limbs searched again, then itself
    and its best runner-up trunk with each limb searched again on the others), each fit on its own, until
    the energy is no longer above the threshold: the first start's fit is kept when its energy is lower,
    a later one only when lower by solver.pose_search.second_look_margin (a share: the fit of a runner-up
    trunk can end at about the same energy in a wrong pose, a naked random pose 2.80 against 2.83 with the
    pelvis 162 degrees off, 16 mm against 4.5)."""
    with solver_threads(settings):
        clock = Clock()
        automatic = previous is None and joints is None
        is_skin = skin_mask(scan, labels)
        wide = automatic and is_skin.any() and not is_skin.all()
        obj = objective(scan, model, is_skin, weights, settings, hold_pose=False, hold_beta=False, seed=seed,
                        joints=joints, pose_prior_scale=float(settings["cold_pose_prior_scale"]) if wide else 1.0)
        clock.lap("setup")
        starts, coarse, warm, n = registration_start(obj, scan, previous, joints)
        clock.lap("init")
        # the automatic start's globals stage settles (toolkit.fit.frame.iterate), one from given joints does not
        fit = solve(obj, coarse, starts, warm, clock, n, settle=automatic)
        bad, margin = (float(settings["pose_search"][k]) for k in ("second_look_energy", "second_look_margin"))
        if automatic and comparable_fit_energy(fit) > bad:
            n_all = fit.iterations
            for k, start in enumerate(second_look(obj, scan, fit)):
                if comparable_fit_energy(fit) <= bad:
                    break
                again = solve(obj, coarse, [start], False, clock, settle=True)
                n_all += again.iterations
                if comparable_fit_energy(again) < (1.0 - margin * (k > 0)) * comparable_fit_energy(fit):
                    fit = again
            fit.iterations, fit.timings = n_all, clock.timings()
        return fit


def fit_fusion_mesh(fusion_scan: Scan, model: BodyModel, labels: np.ndarray, weights: dict, settings: dict,
                    beta: np.ndarray, seed: int = 0) -> FrameFit:
    """Stage 4 (Sec. 4.2): the fusion mesh T_Fu and shape beta fitted to the canonical fusion scan (all sampled
    frames unposed into the zero pose, labels (P,) per point), pose and translation held at zero, from
    beta (B,) (the registrations' mean shape) and T_Est = M(beta, 0)."""
    with solver_threads(settings):
        clock = Clock()
        obj = objective(fusion_scan, model, skin_mask(fusion_scan, labels), weights, settings, hold_pose=True,
                        hold_beta=False, seed=seed)
        clock.lap("setup")
        state = rest_state(model, beta)
        clock.lap("init")
        return solve(obj, obj, [state], False, clock)


def refine_frame(scan: Scan, model: BodyModel, labels: np.ndarray, weights: dict, settings: dict,
                 registration: FrameFit, template: np.ndarray, beta: np.ndarray, free_pose: bool = False,
                 joints: np.ndarray | None = None, seed: int = 0) -> FrameFit:
    """Stage 5 (Sec. 4.3, l_skin x 10 on BUFF): the detailed body T_Est^k of one frame, from the template T_Fu (N, 3) with shape beta (B,)
    held, posed with the registration's theta_k (held, unless free_pose: untextured scans, whose
    registration had no skin to align to, then held by the given joints (J, 3) if any). The caller
    multiplies l_skin by the spec's refine.skin_factor, so the detail follows the skin closely. With
    solver.refine_cpl_template E_cpl couples T_Est to the template itself instead of M(beta, 0)."""
    with solver_threads(settings):
        clock = Clock()
        rest = template - model.rest_shape(beta) if settings["refine_cpl_template"] else None
        obj = objective(scan, model, skin_mask(scan, labels), weights, settings, hold_pose=not free_pose,
                        hold_beta=True, seed=seed, joints=joints, cpl_rest=rest)
        clock.lap("setup")
        state = warm_state(model, registration.pose, registration.trans, beta, template)
        clock.lap("init")
        return solve(obj, obj, [state], True, clock)
