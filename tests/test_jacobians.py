"""Analytic body Jacobians against central finite differences."""

import numpy as np
import pytest

from toolkit.body.jacobians import body_jacobian, left_jacobian_so3
from toolkit.body.lbs import pose_body, rodrigues


def fd_globals(model, pose, trans, beta, template, moves, h=1e-6):
    """Central differences of the posed vertices over [pose | trans | beta] -> (N, 3, P)."""
    x0 = np.concatenate([pose.ravel(), trans, beta])
    npose = pose.size
    S = model.shapedirs

    def f(x):
        b = x[npose + 3:]
        tpl = template
        if template is not None and moves:
            tpl = template + S @ (b - beta)
        return pose_body(model, x[:npose], x[npose:npose + 3], b, tpl).vertices

    cols = []
    for p in range(x0.size):
        e = np.zeros_like(x0)
        e[p] = h
        cols.append((f(x0 + e) - f(x0 - e)) / (2 * h))
    return np.stack(cols, -1)


def rel_err(a, b):
    return np.abs(a - b).max() / max(np.abs(b).max(), 1e-12)


@pytest.mark.parametrize("scale", [1e-9, 1e-5, 0.3, 1.2])
@pytest.mark.parametrize("posedirs", [True, False])
def test_globals_match_fd(scale, posedirs, random_model):
    rng = np.random.default_rng(int(scale * 1e9) % 1000)
    model = random_model(posedirs=posedirs)
    pose = rng.normal(size=(24, 3)) * scale
    pose[3] = 0.0
    trans, beta = rng.normal(size=3), rng.normal(size=4)
    jac = body_jacobian(model, pose, trans, beta)
    assert np.allclose(jac.vertices, pose_body(model, pose, trans, beta).vertices)
    fd = fd_globals(model, pose, trans, beta, None, True)
    assert rel_err(jac.d_globals, fd) < 1e-5


@pytest.mark.parametrize("moves", [False, True])
def test_template_and_beta_with_free_template(moves, random_model):
    rng = np.random.default_rng(3)
    model = random_model()
    pose, trans, beta = rng.normal(size=(24, 3)) * 0.5, rng.normal(size=3), rng.normal(size=4)
    tpl = model.rest_shape(beta) + rng.normal(size=(model.n_vertices, 3)) * 0.02
    jac = body_jacobian(model, pose, trans, beta, tpl, beta_moves_template=moves)
    assert rel_err(jac.d_globals, fd_globals(model, pose, trans, beta, tpl, moves)) < 1e-5
    h = 1e-6
    fd_t = np.zeros((model.n_vertices, 3, 3))
    for c in range(3):
        e = np.zeros_like(tpl)
        e[:, c] = h
        fd_t[:, :, c] = (pose_body(model, pose, trans, beta, tpl + e).vertices
                         - pose_body(model, pose, trans, beta, tpl - e).vertices) / (2 * h)
    assert rel_err(jac.d_template, fd_t) < 1e-5


def test_left_jacobian_near_zero_and_large():
    rng = np.random.default_rng(1)
    for scale in (1e-7, 1e-3, 1.0, 2.5):
        r = rng.normal(size=3) * scale
        d = rng.normal(size=3) * 1e-6
        lhs = rodrigues(r + d)[0]
        rhs = rodrigues(left_jacobian_so3(r)[0] @ d)[0] @ rodrigues(r)[0]
        assert np.abs(lhs - rhs).max() < 1e-10


def test_shipped_model_matches_fd():
    from toolkit.body.model import MODELS_DIR, load_model

    if not (MODELS_DIR / "test.npz").exists():
        pytest.skip("shipped test model not built yet")
    model = load_model("test")
    rng = np.random.default_rng(7)
    pose = rng.normal(size=(24, 3)) * 0.4
    pose[5] = 1e-7
    trans, beta = rng.normal(size=3) * 0.1, rng.normal(size=model.n_betas)
    jac = body_jacobian(model, pose, trans, beta)
    assert rel_err(jac.d_globals, fd_globals(model, pose, trans, beta, None, True)) < 1e-5


def test_template_block_alone_matches_the_full_jacobian(random_model):
    rng = np.random.default_rng(4)
    model = random_model()
    pose, trans, beta = rng.normal(size=(24, 3)) * 0.5, rng.normal(size=3), rng.normal(size=4)
    tpl = model.rest_shape(beta) + rng.normal(size=(model.n_vertices, 3)) * 0.02
    full = body_jacobian(model, pose, trans, beta, tpl)
    part = body_jacobian(model, pose, trans, beta, tpl, with_globals=False, with_template=False)
    assert part.d_globals is None and not part.with_template and full.with_template
    assert np.allclose(part.vertices, full.vertices) and np.allclose(part.d_template, full.d_template)


@pytest.mark.parametrize("posedirs", [True, False])
@pytest.mark.parametrize("columns", [np.r_[0:12, 27:30, 72:79], np.r_[9:15], np.r_[72:75], np.r_[75:79],
                                     np.r_[3:6, 78], np.zeros(0, dtype=np.int64)])
def test_some_global_columns_equal_those_of_the_whole_jacobian(posedirs, columns, random_model):
    """A step over some globals computes only their columns: those of the whole d_globals (to rounding: the pose
    correctives' products over fewer joints may add in another order)."""
    rng = np.random.default_rng(5)
    model = random_model(posedirs=posedirs)
    pose, trans, beta = rng.normal(size=(24, 3)) * 0.5, rng.normal(size=3), rng.normal(size=4)
    tpl = model.rest_shape(beta) + rng.normal(size=(model.n_vertices, 3)) * 0.02
    whole = body_jacobian(model, pose, trans, beta, tpl, beta_moves_template=True).d_globals
    jac = body_jacobian(model, pose, trans, beta, tpl, beta_moves_template=True)
    some = jac.globals_columns(columns)
    assert some.shape == (model.n_vertices, 3, len(columns))
    assert np.allclose(some, whole[:, :, columns], rtol=1e-14, atol=1e-15)
    assert jac.globals_columns(columns) is some  # kept for the terms of the same step
    assert np.array_equal(jac.d_globals, whole)
