"""The Levenberg-Marquardt loop (toolkit.fit.frame.iterate) on a small energy of its own: a settled fit stops
trying (the cold start's `settle`), and a fit with nothing to settle is the same with or without it; and
which of the globals stage's fits settle."""

from types import SimpleNamespace

import numpy as np
import pytest

from toolkit.fit import terms as T
from toolkit.fit.frame import iterate

SETTINGS = {"damping": 1e-3, "max_rotation_step": 3.0, "tolerance": 1e-3}
TARGET = np.array([0.02, -0.01, 0.03, 0.01, 0.0, -0.02, 0.1, 0.05, -0.05, 0.3])


def _energy(base: float, moved_cost: float, start: np.ndarray):
    """evaluate(state, sigma) of |x - TARGET|^2 + base, plus moved_cost anywhere but at `start`: a state
    settled into the noise of its correspondences when moved_cost exceeds what a step can gain."""

    def evaluate(state, sigma):
        x = state.globals_vector()
        r = x - TARGET
        e = float(r @ r) + base + moved_cost * float(np.abs(x - start).max() > 0)
        return [T.TermLin("fake", r, np.eye(len(x)), energy=e)], e
    return evaluate


def _run(evaluate, settle: bool):
    state = T.BodyState(np.zeros((2, 3)), np.zeros(3), np.zeros(1), np.zeros((1, 3)))
    free = np.ones(state.globals_vector().size, dtype=bool)
    obj = SimpleNamespace(s=SETTINGS, unit=1.0)
    return iterate(obj, evaluate, state, 4, [0.03], False, free, 1, settle=settle)


def test_a_settled_fit_stops_after_one_rejected_trial():
    """Every move costs more than it gains and the model predicts a gain under the tolerance: without settle
    the loop tries six ever more damped steps, with it one; both keep the start."""
    gain = float(TARGET @ TARGET)
    evaluate = _energy(base=1e4 * gain, moved_cost=2 * gain, start=np.zeros(10))
    plain, settled = _run(evaluate, False), _run(evaluate, True)
    assert plain[3] == 7 and settled[3] == 2
    assert np.all(settled[0].globals_vector() == 0) and settled[1] == plain[1]


def test_a_fit_with_nothing_to_settle_is_unchanged():
    """A smooth energy: no trial is rejected, so settle changes nothing."""
    evaluate = _energy(base=1.0, moved_cost=0.0, start=np.zeros(10))
    plain, settled = _run(evaluate, False), _run(evaluate, True)
    assert plain[3] == settled[3] and plain[1] == settled[1]
    assert np.array_equal(plain[0].globals_vector(), settled[0].globals_vector())
    assert plain[1] < 1.0 + 1e-6


def test_only_an_automatic_cold_start_settles_its_globals_stage(monkeypatch):
    """The globals stage settles from an automatic cold start; from given joints, warm started, and in the
    fusion mesh's fit it iterates as before."""
    from eval.bench.bm_fit import synthetic_frame
    from toolkit.body.model import MODELS_DIR, load_model
    from toolkit.fit import frame
    from toolkit.fit.stages import fit_fusion_mesh, register_frame
    from toolkit.specs import load_spec

    if not (MODELS_DIR / "test.npz").exists():
        pytest.skip("shipped test model not built")
    model, spec = load_model("test"), load_spec("buff")
    W, S = spec["weights"], dict(spec["solver"], iterations_free=0)
    scan = synthetic_frame(model, np.random.default_rng(0), 1500).scan
    calls = []

    def recording(obj, coarse, state, warm, settle=False):
        calls.append(settle)
        return state, 0.0, 1
    monkeypatch.setattr(frame, "globals_stages", recording)
    cold = register_frame(scan, model, W, S)
    register_frame(scan, model, W, S, joints=model.rest_joints())
    register_frame(scan, model, W, S, previous=cold)
    fit_fusion_mesh(scan, model, np.zeros(scan.n_points, dtype=int), W, S, beta=np.zeros(model.n_betas))
    assert calls[0] and not any(calls[-3:]) and len(set(calls[:-3])) == 1
