"""fit_frame on small synthetic scans of the test model: naked, clothed with labels, save/load, zero pose."""

import numpy as np
import pytest

from eval.bench.bm_fit import surface_error, synthetic_frame
from toolkit.body.model import MODELS_DIR, load_model
from toolkit.errors import UnderclothError
from toolkit.fit.frame import FrameFit, fit_frame
from toolkit.specs import load_spec

pytestmark = pytest.mark.skipif(not (MODELS_DIR / "test.npz").exists(), reason="shipped test model not built")


BUFF = load_spec("buff")


@pytest.fixture(scope="module")
def model():
    return load_model("test")


def buff_fit(scan, model, weights=None, settings=None, **kw):
    """fit_frame with the BUFF spec's weights and solver settings unless given."""
    return fit_frame(scan, model, weights=weights or BUFF["weights"], settings=settings or BUFF["solver"], **kw)


def test_naked_scan_is_recovered(model):
    frame = synthetic_frame(model, np.random.default_rng(2), 6000, yaw=0.7)
    fit = buff_fit(frame.scan, model)
    err = surface_error(frame.body, fit.vertices, model.f)
    assert err.mean() < 2e-3
    assert fit.energies["total"] > 0 and fit.iterations > 0
    assert np.isclose(fit.pose[0, 1], 0.7, atol=0.1)


def test_clothed_scan_with_labels_beats_naive_fit(model):
    frame = synthetic_frame(model, np.random.default_rng(7), 8000, clothed=True, yaw=-0.3, pose_scale=0.1)
    fit = buff_fit(frame.scan, model, labels=frame.labels)
    naive = buff_fit(frame.scan, model, settings=dict(BUFF["solver"], iterations_free=0))
    e_fit = surface_error(frame.body, fit.vertices, model.f).mean()
    e_naive = surface_error(frame.body, naive.vertices, model.f).mean()
    assert e_fit < 0.8 * e_naive
    assert fit.energies["outside"] >= 0 and fit.energies["fit"] > 0


def test_warm_start_and_save_load(model, tmp_path):
    frame = synthetic_frame(model, np.random.default_rng(4), 4000)
    first = buff_fit(frame.scan, model)
    again = buff_fit(frame.scan, model, init=first, fix_beta=True, beta=first.beta)
    assert np.allclose(again.beta, first.beta)
    assert surface_error(frame.body, again.vertices, model.f).mean() < 3e-3
    path = tmp_path / "fit.npz"
    again.save(path, units="mm")
    assert path.with_suffix(".ply").exists()
    back = FrameFit.load(path)
    assert np.allclose(back.vertices, again.vertices) and np.allclose(back.T_Est, again.T_Est)
    assert back.energies == pytest.approx(again.energies) and back.iterations == again.iterations
    from toolkit.scan import read_mesh

    V, F = read_mesh(path.with_suffix(".ply"))
    assert np.allclose(V, again.vertices * 1000, atol=1e-2) and (F == model.f).all()


def test_zero_pose_fits_shape_only(model):
    rng = np.random.default_rng(5)
    beta = rng.normal(size=model.n_betas) * 0.8
    from toolkit.body.lbs import pose_body
    from toolkit.geometry import face_normals
    from toolkit.scan import Scan
    from eval.bench.bm_fit import sample_surface

    V = pose_body(model, None, None, beta).vertices
    pts, face, _ = sample_surface(V, model.f, 5000, rng)
    scan = Scan(points=pts, faces=None, normals=face_normals(V, model.f)[face])
    fit = buff_fit(scan, model, zero_pose=True)
    assert np.allclose(fit.pose, 0) and np.allclose(fit.trans, 0)
    assert surface_error(V, fit.vertices, model.f).mean() < 2e-3


def test_bad_labels_raise(model):
    frame = synthetic_frame(model, np.random.default_rng(6), 500)
    with pytest.raises(UnderclothError, match="labels"):
        buff_fit(frame.scan, model, labels=np.zeros(10, dtype=int))
    with pytest.raises(UnderclothError, match="not a frame fit|cannot read"):
        FrameFit.load(__file__)


def test_fixed_pose_refinement_keeps_the_pose(model):
    frame = synthetic_frame(model, np.random.default_rng(8), 5000, clothed=True, yaw=0.2, pose_scale=0.1)
    first = buff_fit(frame.scan, model)
    again = buff_fit(frame.scan, model, labels=frame.labels, init=first, template=first.T_Est, beta=first.beta,
                      fix_beta=True, fix_pose=True)
    assert np.array_equal(again.pose, first.pose) and np.array_equal(again.trans, first.trans)
    assert np.array_equal(again.beta, first.beta) and not np.allclose(again.T_Est, first.T_Est)
    # the clothed registration is too fat; the labelled refinement moves it towards the body
    e_first = surface_error(frame.body, first.vertices, model.f).mean()
    assert surface_error(frame.body, again.vertices, model.f).mean() < e_first
    with pytest.raises(ValueError, match="init"):
        buff_fit(frame.scan, model, fix_pose=True)


def test_given_joints_term(model):
    from toolkit.body.lbs import pose_body

    frame = synthetic_frame(model, np.random.default_rng(9), 4000, yaw=0.4, pose_scale=0.1)
    joints = pose_body(model, frame.pose, frame.trans, frame.beta).joints
    joints[5] = np.nan
    fit = buff_fit(frame.scan, model, joints=joints, weights={**BUFF["weights"], "joints": 10.0})
    assert fit.energies["joints"] > 0
    got = pose_body(model, fit.pose, fit.trans, fit.beta).joints
    assert np.nanmean(np.linalg.norm(got - joints, axis=1)) < 0.01
    plain = buff_fit(frame.scan, model, joints=joints)
    assert plain.energies["joints"] == 0
