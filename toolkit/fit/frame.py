"""The solver of one frame's fit: Levenberg-Marquardt over the objective in stages, and its `FrameFit` result.

From a first state (toolkit.fit.init) the objective (toolkit.fit.objective) is minimised in two stages:
globals only (pose, translation, beta) on a vertex subset, joints released by depth in the kinematic
tree (trunk and legs first) with the Geman-McClure scale annealed on a cold start; then globals and the
free-form template T_Est together. Correspondences are recomputed at every iteration; a step that raises
the true energy is undone and the damping raised. The paper's stages (registration, fusion mesh,
refinement; toolkit.stages) choose the objective, the first state and what is held.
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
from threadpoolctl import threadpool_limits

from toolkit.body.lbs import pose_body
from toolkit.errors import UnderclothError
from toolkit.fit import terms as T
from toolkit.fit.objective import Objective, comparable_energy, energies, evaluate, evaluate_proxy, joint_depth
from toolkit.fit.solver import prepare_step
from toolkit.io_atomic import write_npz
from toolkit.scan import write_ply

log = logging.getLogger(__name__)

SETTLE_DAMPING = 0.1


@dataclass
class FrameFit:
    """A fitted frame: pose (J, 3) axis-angle, trans (3,), beta (B,), T_Est (N, 3) rest-pose template,
    vertices (N, 3) posed T_Est, faces (F, 3), energies {term: weighted value, total}, iterations,
    timings {stage: seconds}; metres. runner_ups: the globals-stage states (T.BodyState) of the other
    first states, when a fit had several (an automatic cold start's second look searches them too; not saved)."""

    pose: np.ndarray
    trans: np.ndarray
    beta: np.ndarray
    T_Est: np.ndarray
    vertices: np.ndarray
    faces: np.ndarray
    energies: dict = field(default_factory=dict)
    iterations: int = 0
    timings: dict = field(default_factory=dict)
    runner_ups: list = field(default_factory=list)

    def save(self, path: str | Path, units: str = "m", ply: bool = True) -> None:
        """Write `path` (.npz, metres) and, with ply, the posed mesh beside it (.ply, in `units` 'm' or 'mm')."""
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


def iterate(obj: Objective, evaluate, state: T.BodyState, n_iter: int, sigmas: list[float], with_D: bool,
             free: np.ndarray, n_vertices: int, settle: bool = False):
    """Levenberg-Marquardt iterations, correspondences recomputed by evaluate(state, sigma) -> (terms,
    energy) every time: (state, energy, terms, evaluations). The terms compute their Jacobians when a step
    is prepared from them, so rejected trials and the final state cost only their residuals.

    Iteration k uses the Geman-McClure scale sigmas[min(k, len - 1)]; a trial state is scored with the next
    iteration's scale (the current state is re-scored from its stored distances, no new query). A trial
    that raises the energy is retried with ten times the damping, or, when no global is free (the
    damping acts on the globals only), with the template step halved.

    settle (an automatic cold start's iterations: those ranking its candidates, its globals stage): a fit that
    has settled into the noise of its correspondences stops trying. A trial that raises the energy
    although its linearisation predicted a decrease under solver.tolerance ends the iterations at the
    final scale (more damping only shortens the step further), and a rejected trial is retried with at
    least SETTLE_DAMPING (below it the damped step hardly differs from the rejected one): most of the
    rejected trials of a cold start were these."""
    mu = obj.s["damping"]
    unit = obj.unit

    def sigma_of(k):
        return sigmas[min(k, len(sigmas) - 1)]

    terms, energy = evaluate(state, sigma_of(0))
    done = 1
    for it in range(n_iter):
        energy_next = (sum(t.energy_at(sigma_of(it + 1) / unit) for t in terms)
                       if sigma_of(it + 1) != sigma_of(it) else energy)
        step = prepare_step(terms, len(free), n_vertices, free, with_D)
        for attempt in range(6):
            dx, dD, pred = step(mu)
            if not free.any() and dD is not None:  # the damping acts on the globals only: shorten the step
                a = 0.5 ** attempt
                dD, pred = dD * a, pred * a * (2 - a)
            rot = np.linalg.norm(dx[:state.pose.size].reshape(-1, 3), axis=1).max()
            if rot > obj.s["max_rotation_step"]:  # trust region on joint rotations
                f = obj.s["max_rotation_step"] / rot
                dx, dD = dx * f, None if dD is None else dD * f
            trial = state.with_step(dx, dD)
            t_terms, t_energy = evaluate(trial, sigma_of(it + 1))
            done += 1
            if t_energy <= energy_next or pred <= 1e-12 * max(energy, 1e-30):
                break
            if settle and pred < obj.s["tolerance"] * energy_next and sigma_of(it + 1) == sigmas[-1]:
                break
            mu = max(mu * 10.0, SETTLE_DAMPING) if settle else mu * 10.0
        if t_energy > energy_next:
            break
        rel = (energy_next - t_energy) / max(energy_next, 1e-30)
        if log.isEnabledFor(logging.DEBUG):
            log.debug("it %d sigma %.3f with_D %s: energy %.6g -> %.6g (pred %.3g, mu %.1e) %s", it, sigma_of(it),
                      with_D, energy_next, t_energy, pred, mu, {k: round(v, 5) for k, v in energies(t_terms).items()})
        state, terms, energy = trial, t_terms, t_energy
        mu = max(mu / 3.0, 1e-5)
        if rel < obj.s["tolerance"] and sigma_of(it + 1) == sigmas[-1]:
            break
    return state, energy, terms, done


def solver_threads(settings: dict):
    """The BLAS thread limit of a fit (solver.blas_threads; small matrices, frames run in parallel processes),
    a context manager."""
    return threadpool_limits(limits=int(settings["blas_threads"]), user_api="blas")


class Clock:
    """Wall seconds per part of a fit (`lap(name)` closes the part since the previous lap) and the total
    wall and CPU time (`timings()`)."""

    def __init__(self):
        self.start, self.cpu_start = time.perf_counter(), time.process_time()
        self.last, self.parts = self.start, {}

    def lap(self, name: str) -> None:
        now = time.perf_counter()
        self.parts[name], self.last = now - self.last, now

    def timings(self) -> dict:
        return {**self.parts, "total": time.perf_counter() - self.start, "cpu": time.process_time() - self.cpu_start}


def globals_stages(obj: Objective, coarse: Objective, state: T.BodyState, warm: bool,
                   settle: bool = False) -> tuple[T.BodyState, float, int]:
    """The globals stage (pose, translation, beta; T_Est fixed) on the proxy vertices: (state, energy of
    its last sub-stage without the reverse term (objective.comparable_energy; inf without any), evaluations).

    Not warm (a first state found for this scan): one sub-stage per solver.pose_depth_stages depth on the
    `coarse` objective, the first with the Geman-McClure scale annealed over solver.sigma_m, then the full
    objective with every joint if coarse is another one. Warm (a previous fit's state): the full objective,
    every joint, the final scale. Nothing when no global is free. settle: every sub-stage stops once settled
    (`iterate`; the automatic cold start's)."""
    s, model = obj.s, obj.model
    sig = [float(x) for x in s["sigma_m"]]
    depth = joint_depth(model.parents)
    stages = [] if warm else [(coarse, d) for d in s["pose_depth_stages"]]
    if not stages or coarse is not obj:
        stages.append((obj, int(depth.max())))
    if not obj.free.any():
        stages = []
    n, energy = 0, np.inf
    for k, (o, max_depth) in enumerate(stages):
        free = obj.free.copy()
        free[:3 * model.n_joints] &= np.repeat(depth <= max_depth, 3)
        state, _, terms, n_it = iterate(o, partial(evaluate_proxy, o, n_skin=int(s["globals_skin_points"])), state,
                                        s["iterations_globals"], sig if (k == 0 and not warm) else sig[-1:], False,
                                        free, obj.proxy.model.n_vertices, settle=settle)
        energy = comparable_energy(terms)
        n += n_it
    return state, energy, n


def free_form_stage(obj: Objective, state: T.BodyState, warm: bool) -> tuple[T.BodyState, list, int]:
    """Globals and the free-form template T_Est together on every vertex at the final scale: (state, terms,
    evaluations). The pose stays where the globals stage left it without solver.free_form_pose (or, warm,
    solver.warm_free_form_pose); a warm fit with the pose free runs solver.iterations_free_warm iterations."""
    s, model = obj.s, obj.model
    free = obj.free.copy()
    if not s["free_form_pose"] or (warm and not s["warm_free_form_pose"]):
        free[:3 * model.n_joints + 3] = False
    n_iter = s["iterations_free_warm"] if warm and not obj.hold_pose else s["iterations_free"]
    state, _, terms, n = iterate(obj, partial(evaluate, obj, with_globals=bool(free.any())), state, n_iter,
                                 [float(s["sigma_m"][-1])], True, free, model.n_vertices)
    return state, terms, n


def solve(obj: Objective, coarse: Objective, starts: list[T.BodyState], warm: bool, clock: Clock,
          evaluations: int = 0, settle: bool = False) -> FrameFit:
    """Both stages from first states `starts` (`evaluations` spent finding them), timed by `clock`: the
    globals stage from each (settle: `globals_stages`), the free-form stage from the one whose globals end
    with the lowest energy; the FrameFit (the others' globals states its runner_ups)."""
    n_globals, ends = 0, []
    for start in starts:
        state, energy, n = globals_stages(obj, coarse, start, warm, settle)
        n_globals += n
        ends.append((energy, state))
    best = min(range(len(ends)), key=lambda k: ends[k][0])
    state = ends[best][1]
    clock.lap("globals")
    state, terms, n_free = free_form_stage(obj, state, warm)
    clock.lap("free_form")
    model = obj.model
    T_est = state.template(model)
    posed = pose_body(model, state.pose, state.trans, state.beta, T_est)
    return FrameFit(pose=state.pose, trans=state.trans, beta=state.beta, T_Est=T_est, vertices=posed.vertices,
                    faces=model.f.copy(), energies=energies(terms), iterations=evaluations + n_globals + n_free,
                    timings=clock.timings(), runner_ups=[s for k, (_, s) in enumerate(ends) if k != best])
