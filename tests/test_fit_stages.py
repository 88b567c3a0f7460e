"""The paper's stages on one frame (toolkit.fit.stages) on small synthetic scans of the test model:
registration (naked, clothed with labels, warm start, given joints), fusion mesh, refinement; FrameFit I/O."""

import copy

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from eval.bench.bm_fit import point_distances, sample_surface, synthetic_frame
from toolkit.body.lbs import pose_body
from toolkit.body.model import MODELS_DIR, load_model
from toolkit.errors import UnderclothError
from toolkit.fit.frame import FrameFit
from toolkit.fit.stages import fit_fusion_mesh, refine_frame, register_frame
from toolkit.geometry import face_normals
from toolkit.scan import Scan, read_mesh
from toolkit.fit.objective import pose_sigma
from toolkit.specs import load_spec

pytestmark = pytest.mark.skipif(not (MODELS_DIR / "test.npz").exists(), reason="shipped test model not built")

BUFF = load_spec("buff")
W, S = BUFF["weights"], BUFF["solver"]


@pytest.fixture(scope="module")
def model():
    return load_model("test")


def test_naked_scan_is_recovered(model):
    frame = synthetic_frame(model, np.random.default_rng(2), 6000, yaw=0.7)
    fit = register_frame(frame.scan, model, W, S)
    err = point_distances(frame.body, fit.vertices, model.f)
    assert err.mean() < 2e-3
    assert fit.energies["total"] > 0 and fit.iterations > 0
    assert np.isclose(fit.pose[0, 1], 0.7, atol=0.1)
    assert set(fit.timings) == {"setup", "init", "globals", "free_form", "total", "cpu"}


def test_clothed_scan_with_labels_beats_naive_fit(model):
    frame = synthetic_frame(model, np.random.default_rng(7), 8000, clothed=True, yaw=-0.3, pose_scale=0.1)
    fit = register_frame(frame.scan, model, W, S, frame.labels)
    naive = register_frame(frame.scan, model, W, dict(S, iterations_free=0))
    e_fit = point_distances(frame.body, fit.vertices, model.f).mean()
    e_naive = point_distances(frame.body, naive.vertices, model.f).mean()
    assert e_fit < 0.8 * e_naive
    assert fit.energies["outside"] >= 0 and fit.energies["fit"] > 0


def test_warm_start_and_save_load(model, tmp_path):
    frame = synthetic_frame(model, np.random.default_rng(4), 4000)
    first = register_frame(frame.scan, model, W, S)
    again = register_frame(frame.scan, model, W, S, previous=first)
    assert again.iterations < first.iterations
    assert point_distances(frame.body, again.vertices, model.f).mean() < 3e-3
    path = tmp_path / "fit.npz"
    again.save(path, units="mm")
    assert path.with_suffix(".ply").exists()
    back = FrameFit.load(path)
    assert np.allclose(back.vertices, again.vertices) and np.allclose(back.T_Est, again.T_Est)
    assert back.energies == pytest.approx(again.energies) and back.iterations == again.iterations
    V, F = read_mesh(path.with_suffix(".ply"))
    assert np.allclose(V, again.vertices * 1000, atol=1e-2) and (F == model.f).all()


def test_warm_start_does_not_carry_pose_taken_up_by_the_template(model):
    """Tracking drift (issue 13): a previous fit whose T_Est holds part of the pose (the left arm bent 0.3 rad
    in the template, the shoulder's rotation short by as much) explains the scan as well as the right one;
    a warm start from it starts from T(beta), so the shoulder's rotation comes back (it stayed 0.24 rad off
    when the template was carried)."""
    frame = synthetic_frame(model, np.random.default_rng(4), 4000)
    first = register_frame(frame.scan, model, W, S)
    j = model.joint_names.index("left_shoulder")
    bend = np.zeros((model.n_joints, 3))
    bend[j, 2] = 0.3
    bent = pose_body(model, bend, None, first.beta, first.T_Est).vertices
    pose = first.pose.copy()
    pose[j] = (Rotation.from_rotvec(first.pose[j]) * Rotation.from_rotvec(bend[j]).inv()).as_rotvec()
    posed = pose_body(model, pose, first.trans, first.beta, bent).vertices
    assert point_distances(frame.body, posed, model.f).mean() < 2e-3  # the bent template explains the scan
    previous = FrameFit(pose=pose, trans=first.trans, beta=first.beta, T_Est=bent, vertices=posed, faces=model.f)
    again = register_frame(frame.scan, model, W, S, previous=previous)

    def off(p):
        return (Rotation.from_rotvec(p[j]) * Rotation.from_rotvec(frame.pose[j]).inv()).magnitude()

    assert off(pose) > 0.2 and off(first.pose) < 0.1
    assert off(again.pose) < 0.1


def test_more_skin_points_keep_the_scan_noise_out_of_the_template(model):
    """E_skin fits T_Est to a random subset of at most solver.max_skin_points skin points: with a warm start
    from the true pose (T_Est reset to T(beta), as every warm start now is) a larger subset of the same noisy
    scan gives a template closer to the body (issue 14: with 20000 of a 100k-point scan the out-of-model
    naked registration was 1.01 mm, with 40000 0.94)."""
    frame = synthetic_frame(model, np.random.default_rng(5), 12000, noise_m=0.002)
    body = pose_body(model, frame.pose, frame.trans, frame.beta).vertices
    previous = FrameFit(pose=frame.pose, trans=frame.trans, beta=frame.beta, T_Est=model.rest_shape(frame.beta),
                        vertices=body, faces=model.f)

    def error(n_points):
        fit = register_frame(frame.scan, model, W, dict(S, max_skin_points=n_points), previous=previous)
        return point_distances(frame.body, fit.vertices, model.f).mean()

    assert error(12000) < 0.8 * error(3000)


def test_fusion_mesh_fits_shape_in_the_zero_pose(model):
    rng = np.random.default_rng(5)
    beta = rng.normal(size=model.n_betas) * 0.8
    V = pose_body(model, None, None, beta).vertices
    pts, face, _ = sample_surface(V, model.f, 5000, rng)
    scan = Scan(points=pts, faces=None, normals=face_normals(V, model.f)[face])
    fit = fit_fusion_mesh(scan, model, np.zeros(len(pts), dtype=int), W, S, beta=np.zeros(model.n_betas))
    assert np.allclose(fit.pose, 0) and np.allclose(fit.trans, 0)
    assert point_distances(V, fit.vertices, model.f).mean() < 2e-3


def test_bad_labels_raise(model):
    frame = synthetic_frame(model, np.random.default_rng(6), 500)
    with pytest.raises(UnderclothError, match="labels"):
        register_frame(frame.scan, model, W, S, np.zeros(10, dtype=int))
    with pytest.raises(UnderclothError, match="not a frame fit|cannot read"):
        FrameFit.load(__file__)


def test_refinement_keeps_pose_and_shape(model):
    frame = synthetic_frame(model, np.random.default_rng(8), 5000, clothed=True, yaw=0.2, pose_scale=0.1)
    first = register_frame(frame.scan, model, W, S)
    again = refine_frame(frame.scan, model, frame.labels, W, S, first, first.T_Est, first.beta)
    assert np.array_equal(again.pose, first.pose) and np.array_equal(again.trans, first.trans)
    assert np.array_equal(again.beta, first.beta) and not np.allclose(again.T_Est, first.T_Est)
    # the clothed registration is too fat; the labelled refinement moves it towards the body
    e_first = point_distances(frame.body, first.vertices, model.f).mean()
    assert point_distances(frame.body, again.vertices, model.f).mean() < e_first
    free = refine_frame(frame.scan, model, frame.labels, W, S, first, first.T_Est, first.beta, free_pose=True)
    assert not np.array_equal(free.pose, first.pose) and np.array_equal(free.beta, first.beta)


def test_given_joints_term(model):
    frame = synthetic_frame(model, np.random.default_rng(9), 4000, yaw=0.4, pose_scale=0.1)
    joints = pose_body(model, frame.pose, frame.trans, frame.beta).joints
    joints[5] = np.nan
    fit = register_frame(frame.scan, model, {**W, "joints": 10.0}, S, joints=joints)
    assert fit.energies["joints"] > 0
    got = pose_body(model, fit.pose, fit.trans, fit.beta).joints
    assert np.nanmean(np.linalg.norm(got - joints, axis=1)) < 0.01
    plain = register_frame(frame.scan, model, W, S, joints=joints)
    assert plain.energies["joints"] == 0


def test_pose_prior_per_axis_overrides_the_joint_default(model):
    s = copy.deepcopy(BUFF["solver"])
    s["pose_prior_sigma"] = {"default": 0.3, "left_knee": 0.2}
    s["pose_prior_axis_sigma"] = {"right_knee": [0.3, 0.02, 0.05]}
    sig = pose_sigma(model, s)
    names = list(model.joint_names)
    assert np.allclose(sig[names.index("left_knee")], 0.2) and np.allclose(sig[names.index("pelvis")], 0.3)
    assert np.allclose(sig[names.index("right_knee")], [0.3, 0.02, 0.05])
    inria = pose_sigma(model, load_spec("synthetic_inria")["solver"])
    assert inria[names.index("left_knee"), 0] > 5 * inria[names.index("left_knee"), 1]
    s["pose_prior_axis_sigma"] = {"right_knee": [0.3, 0.02]}
    with pytest.raises(UnderclothError, match="3 values"):
        pose_sigma(model, s)


def test_only_a_labelled_cold_start_widens_the_pose_prior(model, monkeypatch):
    """solver.cold_pose_prior_scale multiplies the pose prior's sigmas of a cold start on skin- and
    cloth-labelled points (its all-skin alignment too); a warm start, a start from given joints and a cold
    start with every point skin keep solver.pose_prior_sigma."""
    import toolkit.fit.objective as objective_module
    import toolkit.fit.stages as stages

    built = []

    def recording(*args, **kwargs):
        obj = objective_module.objective(*args, **kwargs)
        built.append(obj)
        return obj

    monkeypatch.setattr(stages, "objective", recording)
    all_skin = objective_module.all_skin_objective
    monkeypatch.setattr("toolkit.fit.init.all_skin_objective",
                        lambda obj, scan: built.append(all_skin(obj, scan)) or built[-1])
    s = dict(S, cold_pose_prior_scale=2.0)
    frame = synthetic_frame(model, np.random.default_rng(4), 3000, clothed=True)
    cold = register_frame(frame.scan, model, W, s, frame.labels)
    register_frame(frame.scan, model, W, s, frame.labels, previous=cold)
    register_frame(frame.scan, model, W, s, joints=pose_body(model, frame.pose, frame.trans, frame.beta).joints)
    register_frame(frame.scan, model, W, s)
    base = pose_sigma(model, s)
    # the labelled cold start, its all-skin alignment, the warm start, the start from joints, the all-skin cold start
    assert len(built) == 5
    assert np.allclose(built[0].pose_sigma, 2 * base) and np.allclose(built[1].pose_sigma, 2 * base)
    assert all(np.allclose(obj.pose_sigma, base) for obj in built[2:])


def test_cloth_facing_the_body_does_not_pull_it(model):
    """Below the waist the scan shows only the inside of a wide skirt 4 cm off the body, its normals facing
    the legs: by the tangent-plane test the legs are outside that cloth, so E_outside drags them towards
    it, unless solver.cloth_normal_min_dot leaves cloth facing away from a vertex out."""
    rng = np.random.default_rng(11)
    beta = 0.5 * rng.normal(size=model.n_betas)
    pose, trans = np.zeros((model.n_joints, 3)), np.zeros(3)
    body = pose_body(model, pose, trans, beta).vertices
    pts, face, _ = sample_surface(body, model.f, 8000, rng)
    normals = face_normals(body, model.f)[face]
    low = pts[:, 1] < np.quantile(body[:, 1], 0.45)
    pts[low] += 0.04 * normals[low]
    normals[low] *= -1.0
    labels = low.astype(np.int64)
    scan = Scan(points=pts, faces=None, normals=normals)
    truth = FrameFit(pose=pose, trans=trans, beta=beta, T_Est=model.rest_shape(beta), vertices=body, faces=model.f)
    legs = body[:, 1] < np.quantile(body[:, 1], 0.35)
    errors = {}
    for gate in (None, 0.0):
        fit = refine_frame(scan, model, labels, W, dict(S, cloth_normal_min_dot=gate), truth, truth.T_Est, beta)
        errors[gate] = np.linalg.norm(fit.vertices - body, axis=1)[legs].mean()
    assert errors[None] > 0.01 and errors[0.0] < 0.005, errors


def test_fit_weight_floor_holds_tight_cloth_far_from_skin(model):
    """E_fit's weight is exp(-d_geo / tau) from the skin, at least the part's floor: with skin on the head
    only, the feet get the floor, other parts far from the head stay near 0, and unknown parts are refused."""
    from toolkit.body.parts import semantic_groups
    from toolkit.fit.objective import cloth_weights, objective, skin_distance

    frame = synthetic_frame(model, np.random.default_rng(4), 3000, yaw=0.0, pose_scale=0.0)
    some_skin = np.arange(frame.scan.n_points) % 2 == 0
    groups = semantic_groups(model)
    head, feet = groups["head"], groups["feet"]

    def weights(floor):
        obj = objective(frame.scan, model, some_skin, W, dict(S, fit_weight_floor=floor), hold_pose=True,
                        hold_beta=True)
        return cloth_weights(obj, skin_distance(obj, head))

    plain, floored = weights({}), weights({"feet": 0.5})
    assert plain[feet].max() < 0.01 and plain[head].min() > 0.99
    assert np.allclose(floored[feet], 0.5)
    assert np.array_equal(floored[~feet], plain[~feet])
    with pytest.raises(UnderclothError, match="fit_weight_floor: unknown body part 'toes'"):
        weights({"toes": 1.0})


def test_fusion_mesh_keeps_the_start_of_lowest_energy(model):
    """A person far from the mean shape under clothing: fitted from the mean shape alone the fusion mesh ends
    in a worse minimum (higher energy, larger error) than from a start near them; of both starts the fit of
    lower energy is kept."""
    from eval.bench.bm_fit import cloth_thickness
    from toolkit.geometry import vertex_normals
    from toolkit.tasks import fusion_mesh_from

    rng = np.random.default_rng(3)
    beta = rng.normal(size=model.n_betas) * 1.2
    body = pose_body(model, None, None, beta).vertices
    vlabel, thick = cloth_thickness(model)
    outer = body + vertex_normals(body, model.f) * thick[:, None]
    pts, face, bary = sample_surface(outer, model.f, 6000, rng)
    labels = vlabel[model.f[face]][np.arange(len(pts)), np.argmax(bary, axis=1)]
    scan = Scan(points=pts, faces=None, normals=face_normals(outer, model.f)[face])
    near = 0.8 * beta
    fits = [fit_fusion_mesh(scan, model, labels, W, S, beta=b) for b in (np.zeros(model.n_betas), near)]
    errors = [point_distances(body, f.vertices, model.f).mean() for f in fits]
    assert fits[0].energies["total"] > fits[1].energies["total"] and errors[0] > errors[1]
    kept = fusion_mesh_from(scan, model, labels, W, S, [np.zeros(model.n_betas), near])
    assert np.array_equal(kept.T_Est, fits[1].T_Est)
