"""Body model files: SMPL chumpy pickles without chumpy, smplx-style npz, the project's npz, bad input."""

import pickle
import sys
import types
import zipfile

import numpy as np
import pytest
import scipy.sparse as sp

from toolkit.body.model import SMPL_PARENTS, BodyModel, load_model
from toolkit.errors import UnderclothError


@pytest.fixture(scope="module")
def arrays():
    """SMPL-sized arrays (from the shipped test model) plus random pose correctives."""
    m = load_model("test")
    rng = np.random.default_rng(0)
    return dict(v_template=m.v_template, f=m.f.astype(np.uint32), shapedirs=m.shapedirs,
                J_regressor=sp.csc_matrix(m.J_regressor), weights=m.weights,
                posedirs=rng.normal(0, 1e-3, (m.n_vertices, 3, 207)),
                kintree_table=np.array([[2**32 - 1] + list(SMPL_PARENTS[1:]), list(range(24))], dtype=np.uint32))


def _fake_chumpy(monkeypatch):
    """A module tree `chumpy.ch.Ch` that pickles like chumpy (its __dict__ without the caches)."""
    chumpy = types.ModuleType("chumpy")
    ch = types.ModuleType("chumpy.ch")

    class Ch:
        def __init__(self, x):
            self.x = np.asarray(x, dtype=np.float64)
            self._dirty_vars = set()
            self._itr = None
            self._depends_on_deps = {}
            self._make_dense = False
            self._make_sparse = False
            self._parents = {}
            self._cache = {"r": None, "drs": {}}

        def __getstate__(self):
            state = dict(self.__dict__)
            del state["_parents"], state["_cache"]
            return state

    Ch.__module__, Ch.__qualname__ = "chumpy.ch", "Ch"
    ch.Ch = Ch
    chumpy.ch = ch
    monkeypatch.setitem(sys.modules, "chumpy", chumpy)
    monkeypatch.setitem(sys.modules, "chumpy.ch", ch)
    return Ch


def test_smpl_pickle_loads_without_chumpy(tmp_path, arrays, monkeypatch):
    with monkeypatch.context() as mp:
        Ch = _fake_chumpy(mp)
        payload = dict(arrays, v_template=Ch(arrays["v_template"]), shapedirs=Ch(arrays["shapedirs"]),
                       J=Ch(np.zeros((24, 3))), bs_style="lbs", bs_type="lrotmin")
        blob = pickle.dumps(payload, protocol=2)
    assert b"chumpy.ch" in blob and "chumpy" not in sys.modules
    path = tmp_path / "basicModel_f_lbs_10_207_0_v1.0.0.pkl"
    path.write_bytes(blob)
    m = load_model(path)
    np.testing.assert_array_equal(m.v_template, arrays["v_template"])
    np.testing.assert_array_equal(m.shapedirs, arrays["shapedirs"])
    np.testing.assert_array_equal(m.posedirs, arrays["posedirs"])
    np.testing.assert_array_equal(m.f, arrays["f"].astype(np.int64))
    assert sp.issparse(m.J_regressor)
    np.testing.assert_allclose(m.J_regressor.toarray(), arrays["J_regressor"].toarray())
    np.testing.assert_array_equal(m.parents, SMPL_PARENTS)
    assert m.gender == "female" and m.n_joints == 24


def test_smpl_pickle_protocol0_and_coo(tmp_path, arrays, monkeypatch):
    with monkeypatch.context() as mp:
        Ch = _fake_chumpy(mp)
        payload = dict(arrays, weights=Ch(arrays["weights"]), J_regressor=sp.coo_matrix(arrays["J_regressor"]))
        blob = pickle.dumps(payload, protocol=0)
    path = tmp_path / "SMPL_MALE.pkl"
    path.write_bytes(blob)
    m = load_model(path)
    np.testing.assert_array_equal(m.weights, arrays["weights"])
    np.testing.assert_allclose(m.J_regressor.toarray(), arrays["J_regressor"].toarray())
    assert m.gender == "male"


def test_smplx_npz(tmp_path, arrays):
    n = arrays["v_template"].shape[0]
    flat = arrays["posedirs"].reshape(n * 3, -1).T  # smplx layout (P, 3N)
    path = tmp_path / "SMPLX_NEUTRAL.npz"
    kintree = arrays["kintree_table"].astype(np.int64)
    kintree[0, 0] = -1
    np.savez(path, v_template=arrays["v_template"], f=arrays["f"], shapedirs=arrays["shapedirs"],
             posedirs=flat, J_regressor=arrays["J_regressor"].toarray(), weights=arrays["weights"],
             kintree_table=kintree, joint2num=np.array({"pelvis": 0}, dtype=object))
    m = load_model(path)
    np.testing.assert_allclose(m.posedirs, arrays["posedirs"])
    np.testing.assert_allclose(m.J_regressor, arrays["J_regressor"].toarray())
    np.testing.assert_array_equal(m.parents, SMPL_PARENTS)
    assert m.posedirs.shape == (n, 3, 207)


def test_project_npz_round_trip(tmp_path):
    m = load_model("test")
    m.posedirs = np.random.default_rng(1).normal(0, 1e-3, (m.n_vertices, 3, 207))
    m.save(tmp_path / "copy.npz")
    back = load_model(tmp_path / "copy.npz")
    for key in ("v_template", "shapedirs", "weights", "posedirs"):
        np.testing.assert_allclose(getattr(back, key), getattr(m, key), atol=1e-6)
    np.testing.assert_allclose(back.J_regressor, m.J_regressor.toarray() if sp.issparse(m.J_regressor)
                               else m.J_regressor, atol=1e-6)
    assert (back.gender, back.joint_names, back.licence) == (m.gender, m.joint_names, m.licence)


def _model_arrays(**changes):
    m = load_model("test")
    d = dict(v_template=m.v_template, f=m.f, shapedirs=m.shapedirs, J_regressor=np.asarray(m.J_regressor.todense())
             if sp.issparse(m.J_regressor) else m.J_regressor, weights=m.weights, parents=m.parents)
    d.update(changes)
    return d


@pytest.mark.parametrize("change, problem", [
    (dict(weights=np.ones((10, 24))), "weights"),
    (dict(shapedirs=np.zeros((5, 3, 10))), "shapedirs"),
    (dict(f=np.array([[0, 1, 10**6]])), "f indexes"),
    (dict(v_template=np.full((1229, 3), np.nan)), "NaN"),
    (dict(parents=np.arange(24)), "kinematic tree"),
])
def test_bad_arrays_name_the_file(tmp_path, change, problem):
    path = tmp_path / "bad_model.npz"
    np.savez(path, **_model_arrays(**change))
    with pytest.raises(UnderclothError, match=problem) as info:
        load_model(path)
    assert "bad_model.npz" in str(info.value)


def test_missing_unknown_and_corrupt_files(tmp_path):
    with pytest.raises(UnderclothError, match="not found") as info:
        load_model(tmp_path / "nowhere.pkl")
    assert "nowhere.pkl" in str(info.value)
    (tmp_path / "body.obj").write_text("v 0 0 0\n")
    with pytest.raises(UnderclothError, match="unknown model format") as info:
        load_model(tmp_path / "body.obj")
    assert "body.obj" in str(info.value)
    (tmp_path / "broken.npz").write_bytes(b"PK\x03\x04 not a zip")
    with pytest.raises(UnderclothError, match="broken.npz"):
        load_model(tmp_path / "broken.npz")
    (tmp_path / "list.pkl").write_bytes(pickle.dumps([1, 2, 3]))
    with pytest.raises(UnderclothError, match="list.pkl.*not an SMPL model"):
        load_model(tmp_path / "list.pkl")
    np.savez(tmp_path / "partial.npz", v_template=np.zeros((4, 3)))
    with pytest.raises(UnderclothError, match="partial.npz.*missing arrays"):
        load_model(tmp_path / "partial.npz")
    assert not zipfile.is_zipfile(tmp_path / "broken.npz")


def test_models_are_body_models():
    assert isinstance(load_model("test"), BodyModel)


def test_npz_that_would_unpickle_is_refused_without_numpy_jargon(tmp_path):
    marker = tmp_path / "ran"
    (tmp_path / "pickled.npz").write_bytes(pickle.dumps([1]))
    np.save(tmp_path / "array.npy", np.zeros(3))
    (tmp_path / "array.npy").rename(tmp_path / "array.npz")
    objects = _model_arrays(f=np.array([open, str(marker)], dtype=object))
    np.savez(tmp_path / "objects.npz", **objects)
    for name, problem in (("pickled.npz", "not an npz archive"), ("array.npz", "not an npz archive"),
                          ("objects.npz", "entry 'f' holds Python objects")):
        with pytest.raises(UnderclothError, match=problem) as info:
            load_model(tmp_path / name)
        assert name in str(info.value) and "allow_pickle" not in str(info.value)
    assert not marker.exists()
