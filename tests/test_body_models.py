"""The shipped body models: mesh quality, conventions, regressor and weights, licence files."""

import zipfile

import numpy as np
import pytest

from toolkit.body.export_anny import check_mesh, fit_regressor, shape_space
from toolkit.body.model import MODELS_DIR, SMPL_JOINT_NAMES, SMPL_PARENTS, load_model


@pytest.fixture(scope="module", params=["test", "neutral", "female", "male"])
def model(request):
    return load_model(request.param)


@pytest.mark.parametrize("name", ["test"] + [pytest.param(n, marks=pytest.mark.slow) for n in ("neutral", "female", "male")])
def test_mesh_is_closed_manifold_one_piece(name):
    model = load_model(name)
    checks = check_mesh(model.v_template, model.f, model.path)
    assert checks["watertight"] and checks["components"] == 1 and checks["volume"] > 0.04


def test_smpl_conventions(model):
    V, J = model.v_template, model.rest_joints()
    assert model.joint_names == SMPL_JOINT_NAMES and tuple(model.parents) == SMPL_PARENTS
    assert abs(V[:, 1].min()) < 0.01 and 1.5 < V[:, 1].max() < 1.9  # standing on y = 0, metres
    assert np.linalg.norm(J[0, [0, 2]]) < 0.02  # pelvis above the origin
    assert J[model.joint_names.index("left_shoulder"), 0] > 0.1  # +X is the body's left
    toes = J[model.joint_names.index("left_foot")] - J[model.joint_names.index("left_ankle")]
    assert toes[2] > 0.05  # facing +Z
    assert model.posedirs is None and model.n_betas == 10


def test_weights_and_regressor_are_convex(model):
    np.testing.assert_allclose(model.weights.sum(1), 1, atol=1e-5)
    assert model.weights.min() >= 0 and model.J_regressor.min() >= 0
    np.testing.assert_allclose(model.J_regressor.sum(1), 1, atol=1e-5)
    shift = np.array([0.3, -0.2, 0.1])
    np.testing.assert_allclose(model.J_regress(model.v_template + shift), model.rest_joints() + shift, atol=1e-5)


def test_shape_space_is_unit_scaled(model):
    heights = [np.ptp(model.rest_shape(b)[:, 1]) for b in np.eye(10) * 2]
    assert np.std(heights) > 0.005 and all(1.3 < h < 2.1 for h in heights)
    assert np.all(np.linalg.norm(model.shapedirs, axis=(0, 1)) > 0)


def test_files_are_compressed_float32_with_notice():
    for name in ("test", "neutral", "female", "male"):
        path = MODELS_DIR / f"{name}.npz"
        assert path.stat().st_size < 5e6
        with np.load(path) as z:
            assert z["v_template"].dtype == np.float32 and z["shapedirs"].dtype == np.float32
        assert all(i.compress_type == zipfile.ZIP_DEFLATED for i in zipfile.ZipFile(path).infolist())
    notice = (MODELS_DIR / "NOTICE").read_text()
    assert "Derived from Anny (c) 2025 NAVER Corp., Apache-2.0; based on MakeHuman/MPFB2 assets, CC0 1.0" in notice
    assert "END OF TERMS AND CONDITIONS" in (MODELS_DIR / "LICENSE-Apache-2.0").read_text()


def test_shape_space_pca_gives_unit_coefficients():
    rng = np.random.default_rng(0)
    basis = rng.normal(size=(3, 50, 3))
    coeffs = rng.normal(size=(400, 3)) * [3.0, 1.0, 0.2]
    verts = 1.0 + np.einsum("sk,kmc->smc", coeffs, basis)
    mean, dirs, explained = shape_space(verts, 3)
    betas = np.linalg.lstsq(dirs.reshape(-1, 3), (verts - mean).reshape(400, -1).T, rcond=None)[0].T
    np.testing.assert_allclose(betas.std(0, ddof=1), 1, atol=1e-6)
    np.testing.assert_allclose(explained.sum(), 1, atol=1e-9)


def test_fit_regressor_recovers_a_convex_regressor():
    rng = np.random.default_rng(1)
    verts = rng.normal(size=(200, 30, 3))
    true = np.zeros((2, 30))
    true[0, [1, 4, 7]] = [0.2, 0.5, 0.3]
    true[1, [10, 20]] = [0.6, 0.4]
    joints = np.einsum("jn,snc->sjc", true, verts)
    R = fit_regressor(verts, joints, [np.arange(10), np.arange(5, 30)], smooth=0).toarray()
    np.testing.assert_allclose(R, true, atol=1e-4)
