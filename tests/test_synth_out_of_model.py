"""Out-of-model synthetic subjects (shape outside the shape space, another rig) and minimal clothing codes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from toolkit.body import load_model
from toolkit.body.lbs import pose_body
from toolkit.errors import UnderclothError
from toolkit.synth import SynthConfig, generate
from toolkit.synth.motion import action_trajectory
from toolkit.synth.skinning import Skinning, dual_quaternion_blend
from toolkit.synth.subject import make_subject

TEST_MODELS = {"female": "test", "male": "test"}


def _shape_residual(model, template) -> np.ndarray:
    """Per-vertex distance (N,) of a rest body from its least-squares fit in the model's shape space."""
    S = model.shapedirs.reshape(-1, model.n_betas)
    D = (template - model.v_template).reshape(-1)
    r = D - S @ np.linalg.lstsq(S, D, rcond=None)[0]
    return np.linalg.norm(r.reshape(-1, 3), axis=1)


def test_out_of_model_subject_leaves_the_shape_space_and_the_rig():
    model = load_model("female")
    inside = make_subject(model, "00001", "female", np.random.default_rng(4))
    outside = make_subject(model, "00001", "female", np.random.default_rng(4), "out_of_model")
    np.testing.assert_array_equal(inside.beta, outside.beta)
    extra = np.linalg.norm(outside.template - inside.template, axis=1)
    assert 0.004 < extra.max() < 0.04
    assert _shape_residual(model, outside.template).mean() > 1.3 * _shape_residual(model, inside.template).mean()
    pose, trans = action_trajectory("hips", 20, 60.0, np.random.default_rng(1), model.rest_joints(inside.beta))
    own = outside.skinning.pose(model, pose[-1], trans[-1], outside.beta, outside.template)[0]
    lbs = pose_body(model, pose[-1], trans[-1], beta=outside.beta, template=outside.template).vertices
    assert np.linalg.norm(own - lbs, axis=1).mean() > 0.001
    rest = outside.skinning.pose(model, np.zeros((24, 3)), np.zeros(3), outside.beta, outside.template)[0]
    np.testing.assert_allclose(rest, outside.template, atol=1e-12)
    W = outside.skinning.weights
    np.testing.assert_allclose(W.sum(axis=1), 1.0)
    assert (W > 1e-3).sum() > (model.weights > 1e-3).sum()
    moved = outside.skinning.joints - model.J_regress(outside.template)
    np.testing.assert_allclose(moved[1], moved[2] * [-1, 1, 1], atol=1e-12)
    assert moved[0].tolist() == [0, 0, 0] and moved[3, 0] == 0 and 0.001 < np.abs(moved).max() < 0.05


def test_in_model_skinning_is_the_model_lbs():
    model = load_model("test")
    rng = np.random.default_rng(0)
    subject = make_subject(model, "00001", "female", rng)
    pose = rng.normal(0, 0.3, (24, 3))
    v, j = Skinning().pose(model, pose, np.ones(3), subject.beta, subject.template)
    posed = pose_body(model, pose, np.ones(3), beta=subject.beta, template=subject.template)
    np.testing.assert_array_equal(v, posed.vertices)
    np.testing.assert_array_equal(j, posed.joints)


def test_dual_quaternion_blend_is_rigid_for_one_joint_and_keeps_volume_of_a_twist():
    rng = np.random.default_rng(2)
    R = Rotation.random(2, random_state=3).as_matrix()
    A = np.concatenate([R, rng.normal(size=(2, 3, 1))], axis=2)
    P = rng.normal(size=(50, 3))
    one = dual_quaternion_blend(A, np.tile([1.0, 0.0], (50, 1)), P)
    np.testing.assert_allclose(one, P @ R[0].T + A[0, :, 3], atol=1e-12)
    twist = np.zeros((2, 3, 4))
    twist[0, :, :3] = np.eye(3)
    twist[1, :, :3] = Rotation.from_rotvec([np.pi * 0.9, 0, 0]).as_matrix()
    ring = np.stack([np.zeros(16), np.cos(np.linspace(0, 2 * np.pi, 16)), np.sin(np.linspace(0, 2 * np.pi, 16))], 1)
    half = np.full((16, 2), 0.5)
    dq = dual_quaternion_blend(twist, half, ring)
    lbs = np.einsum("nj,jab->nab", half, twist)[:, :, :3] @ ring[:, :, None]
    np.testing.assert_allclose(np.linalg.norm(dq, axis=1), 1.0, atol=1e-12)
    assert np.linalg.norm(lbs[:, :, 0], axis=1).max() < 0.2


def test_minimal_and_underwear_datasets(tmp_path: Path):
    cfg = SynthConfig(out=tmp_path, garments=["minimal", "underwear"], actions=["hips"], frames=1, resolution=6000,
                      seed=1, models=TEST_MODELS, subject_model="out_of_model")
    generate(cfg, progress=False)
    meta = json.loads((tmp_path / "dataset.json").read_text())
    assert meta["subject_model"] == "out_of_model"
    naked = np.load(tmp_path / "ground_truth/00001/minimal_hips/labels.000001.npy")
    under = np.load(tmp_path / "ground_truth/00001/underwear_hips/labels.000001.npy")
    assert naked.size > 1000 and np.all(naked == 0)
    cloth = np.mean(under != 0)
    assert 0.05 < cloth < 0.3 and set(np.unique(under)) == {0, 1, 2, 3}
    with pytest.raises(UnderclothError, match="subject model"):
        generate(SynthConfig(out=tmp_path / "x", subject_model="elsewhere"), progress=False)
