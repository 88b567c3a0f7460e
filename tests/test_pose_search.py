"""Cold starts in any pose: limb geometry, the pose library, and every pose family cold-started on the
small test model from a point cloud without faces or normals."""

import numpy as np
import pytest

from toolkit.body.lbs import pose_body
from toolkit.body.limbs import limb_rotations, make_limb, twisted_hinges, unit
from toolkit.body.model import load_model
from toolkit.fit import pose_search as ps
from toolkit.specs import load_spec
from toolkit.synth.poses import FAMILIES, SMPL_PARENTS, family_pose, trajectory


@pytest.fixture(scope="module")
def model():
    return load_model("test")


@pytest.fixture(scope="module")
def spec():
    return load_spec("buff")


def _cloud(model, pose, n, rng, beta=None):
    """Points (n, 3) on the posed body standing on y = 0, and its vertices (N, 3)."""
    from eval.bench.bm_fit import sample_surface

    V = pose_body(model, pose, np.zeros(3), beta).vertices
    V[:, 1] -= V[:, 1].min()
    return sample_surface(V, model.f, n, rng)[0], V


def test_limb_rotations_point_the_bones(model):
    """The posed upper bone follows u, the lower bone lies at bend phi about the hinge h."""
    J0 = model.rest_joints()
    limb = make_limb("arm", list(model.joint_names), model.parents, J0,
                     ("left_shoulder", "left_elbow", "left_wrist"), np.array([0.0, 0.0, 1.0]))
    rng = np.random.default_rng(0)
    u = unit(rng.normal(size=(5, 3)))
    h = twisted_hinges(limb, u, rng.uniform(-np.pi, np.pi, 5))
    phi = rng.uniform(0, 2.5, 5)
    Rr, Rm = limb_rotations(limb, u, h, phi)
    assert np.allclose(np.einsum("ka,ka->k", h, u), 0, atol=1e-9)
    for k in range(5):
        pose = np.zeros((model.n_joints, 3))
        from scipy.spatial.transform import Rotation

        pose[limb.root] = Rotation.from_matrix(Rr[k]).as_rotvec()
        pose[limb.mid] = Rotation.from_matrix(Rm[k]).as_rotvec()
        j = pose_body(model, pose).joints
        upper, lower = unit(j[limb.mid] - j[limb.root]), unit(j[limb.end] - j[limb.mid])
        assert np.allclose(upper, u[k], atol=1e-6)
        assert np.isclose(np.arctan2(np.cross(upper, lower) @ h[k], upper @ lower), phi[k], atol=1e-6)


def test_pose_library_is_distinct_and_reproducible(model):
    J0 = model.rest_joints()
    for family in FAMILIES:
        pose, trans = trajectory(family, 4, 60.0, np.random.default_rng(1), J0)
        assert pose.shape == (4, 24, 3) and trans.shape == (4, 3)
        assert min(np.abs(pose[a] - pose[b]).max() for a in range(4) for b in range(a)) > 0.05
        again, _ = trajectory(family, 4, 60.0, np.random.default_rng(1), J0)
        assert np.array_equal(pose, again)
    assert len(SMPL_PARENTS) == model.n_joints and np.array_equal(SMPL_PARENTS, model.parents)


def test_random_poses_lie_within_the_joint_limits(model, spec):
    """The `random` family's limbs cost nothing in the fit's joint-limit penalty, and reach over most of
    the bend range."""
    from toolkit.body.limbs import joint_limits
    from toolkit.fit import terms as T

    J0 = model.rest_joints()
    lim = joint_limits(list(model.joint_names), model.parents, J0, spec["solver"]["pose_search"]["limbs"])
    pose, _ = trajectory("random", 40, 60.0, np.random.default_rng(5), J0)
    free = np.ones(model.n_joints, dtype=bool)
    bends = []
    for p in pose:
        state = T.BodyState(p, np.zeros(3), np.zeros(model.n_betas), np.zeros((model.n_vertices, 3)))
        assert T.limit_term(state, lim, 1.0, 1.0, free).energy < 1e-18
        bends.extend(l.phi0 + p[l.mid] @ l.h0 for l in lim.limbs)
    assert np.ptp(bends) > 0.8 * (lim.hi - lim.lo).max()


def test_search_keeps_elbows_and_knees_within_limits(model, spec):
    """Every candidate bends elbows and knees the anatomical way only, within the spec's range."""
    rng = np.random.default_rng(3)
    points, _ = _cloud(model, family_pose("random", rng, model.rest_joints()), 6000, rng)
    s = spec["solver"]["pose_search"]
    body = ps.part_body(model, np.zeros(model.n_betas), s)
    from scipy.spatial.transform import Rotation

    for cand in ps.search(points, model, np.zeros(model.n_betas), s):
        R = Rotation.from_rotvec(cand.pose).as_matrix()
        for kind, _, limb in body.limbs:
            lo, hi = np.deg2rad(s["limbs"][kind]["bend_range_deg"])
            assert lo - 1e-9 <= ps._bend_of(R, limb) <= hi + 1e-9


def _cold_error(model, spec, family, rng):
    """One pose of a family (facing a random way, a random shape) cold-started from a point cloud of 8000
    points (no faces, normals estimated from the points): mean ground-truth-to-estimate error in mm."""
    from eval.bench.bm_fit import point_distances
    from toolkit.fit.stages import register_frame
    from toolkit.scan import Scan
    from toolkit.scan.normals import estimate_point_normals

    beta = 0.6 * rng.normal(size=model.n_betas)
    points, V = _cloud(model, family_pose(family, rng, model.rest_joints(beta)), 8000, rng, beta)
    scan = Scan(points=points, faces=None, normals=estimate_point_normals(points), path="cloud")
    fit = register_frame(scan, model, spec["weights"], spec["solver"])
    return 1e3 * float(point_distances(V, fit.vertices, model.f).mean())


@pytest.fixture(scope="module")
def family_errors(model, spec):
    """Each pose family cold-started once: error in mm per family."""
    return {family: _cold_error(model, spec, family, np.random.default_rng(100 + i)) for i, family in enumerate(FAMILIES)}


def test_every_pose_family_cold_starts(family_errors):
    """At most one family misses 5 mm, none by far, and the typical frame is fitted to about a millimetre."""
    errors = np.array(list(family_errors.values()))
    assert np.sum(errors >= 5.0) <= 1, family_errors
    assert np.median(errors) < 2.0, family_errors


def test_squats_cold_start(model, spec):
    """Crouching bodies leaning forward, which the pelvis and lower spine alone fit in many wrong places
    (the root is found with the whole trunk): every one of six squats cold-started within 5 mm."""
    errors = [_cold_error(model, spec, "squat", np.random.default_rng(200 + i)) for i in range(6)]
    assert max(errors) < 5.0, errors


def test_runner_up_trunk_reaches_the_globals_stage(model, spec):
    """The trunk iterations that rank the candidates hold the arms: on this random pose the lowest-energy
    candidate after them carries the right arm 60 degrees off (3.05 mm, hands 19 mm, when only it and the
    search's first went on), the runner-up the right arm; both go on to the globals stage, which keeps
    the right one."""
    assert _cold_error(model, spec, "random", np.random.default_rng(317)) < 1.5


def test_hands_on_hips_cold_starts(family_errors):
    """Hands on hips: the palms pressed on the hips hide body surface that the scan cannot show; the
    cold start still puts the hands on the hips."""
    assert family_errors["hands_on_hips"] < 5.0, family_errors


def test_distance_grid_frees_surface_hidden_behind_the_scan():
    """Points a few cm inside a closed surface cost nothing given its outward normals; points outside,
    just under the surface or deep inside keep their distance; without normals (or with zero normals:
    cloth) nothing is hidden."""
    rng = np.random.default_rng(0)
    n = unit(rng.normal(size=(20000, 3)))
    points = 0.2 * n
    depth = {"outside": -0.1, "surface": 0.005, "hidden": 0.03, "deep": 0.1}
    x = {k: np.array([[0.0, 0.0, 0.2 - d]]) for k, d in depth.items()}
    hidden = ps.DistanceGrid(points, 0.02, 0.3, n, (0.015, 0.04))
    assert hidden.distance(x["hidden"])[0] == 0.0
    for grid in (hidden, ps.DistanceGrid(points, 0.02, 0.3), ps.DistanceGrid(points, 0.02, 0.3, 0 * n, (0.015, 0.04))):
        for k in ("outside", "surface", "deep") if grid is hidden else depth:
            assert abs(grid.distance(x[k])[0] - abs(depth[k])) < 0.025, (k, grid.distance(x[k]))


def test_candidates_are_compared_without_the_reverse_term():
    """Fits from different first states are compared by their energy without E_skin's reverse part."""
    from toolkit.fit.objective import comparable_energy
    from toolkit.fit.terms import TermLin

    terms = [TermLin("skin", np.zeros(1), energy=1.0), TermLin("skin_reverse", np.zeros(1), energy=5.0),
             TermLin("pose_prior", np.zeros(1), energy=0.25)]
    assert comparable_energy(terms) == 1.25


LIMB_ENDS = ("left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_knee", "right_knee", "left_ankle",
             "right_ankle")


def _random_scene(model):
    """A random pose (J, 3) of the mean shape, 6000 points on it standing on y = 0, its translation (3,)."""
    rng = np.random.default_rng(5)
    pose = family_pose("random", rng, model.rest_joints())
    points, _ = _cloud(model, pose, 6000, rng)
    return pose, points, np.array([0.0, -pose_body(model, pose, np.zeros(3)).vertices[:, 1].min(), 0.0])


def _limb_ends(model, pose, trans):
    """(8, 3) the LIMB_ENDS joints of the mean shape posed by pose (J, 3), trans (3,)."""
    return pose_body(model, pose, trans).joints[[model.joint_names.index(n) for n in LIMB_ENDS]]


def _turned(pose, joint, rotvec):
    """pose (J, 3) with one joint's rotation turned by rotvec (3,) (in its parent's frame)."""
    from scipy.spatial.transform import Rotation

    out = pose.copy()
    out[joint] = (Rotation.from_rotvec(rotvec) * Rotation.from_rotvec(pose[joint])).as_rotvec()
    return out


def test_search_limbs_finds_the_limbs_on_a_fitted_trunk(model, spec):
    """A cold start's second look: a state with the true trunk but every limb turned far off (a wrong
    basin) gets its limbs back from search_limbs: elbows, wrists, knees and ankles within 5 cm."""
    from toolkit.fit.terms import BodyState

    pose, points, trans = _random_scene(model)
    beta = np.zeros(model.n_betas)
    s = spec["solver"]["pose_search"]
    wrong = pose
    for _, _, limb in ps.part_body(model, beta, s).limbs:
        wrong = _turned(wrong, limb.root, [0.0, 0.0, 2.0])
    found = ps.search_limbs(points, model, BodyState(wrong, trans, beta, np.zeros((model.n_vertices, 3))), s)[0]
    truth = _limb_ends(model, pose, trans)
    assert np.linalg.norm(_limb_ends(model, wrong, trans) - truth, axis=1).max() > 0.2
    after = np.linalg.norm(_limb_ends(model, found.pose, found.trans) - truth, axis=1)
    assert after.max() < 0.05, after


def test_limb_pass_keeps_the_right_limbs_and_takes_the_runner_up_trunk(model, spec):
    """The second look's limb pass: a fit with the pelvis turned 140 degrees (a wrong trunk) and a
    runner-up with the true trunk but one arm turned far off: one of the states search_limbs returns (the
    last) is the runner-up's trunk with that arm found again (elbows, wrists, knees and ankles within
    5 cm)."""
    from toolkit.fit.terms import BodyState

    pose, points, trans = _random_scene(model)
    beta, zero = np.zeros(model.n_betas), np.zeros((model.n_vertices, 3))
    one_arm = _turned(pose, model.joint_names.index("right_shoulder"), [0.0, 0.0, 2.0])
    turned = _turned(pose, 0, [0.0, np.deg2rad(140), 0.0])
    found = ps.search_limbs(points, model, BodyState(turned, trans, beta, zero), spec["solver"]["pose_search"],
                            others=[BodyState(one_arm, trans, beta, zero)])
    assert [np.allclose(f.pose[0], pose[0]) for f in found] == [False] * (len(found) - 1) + [True]
    truth = _limb_ends(model, pose, trans)
    assert np.linalg.norm(_limb_ends(model, one_arm, trans) - truth, axis=1).max() > 0.2
    off = np.linalg.norm(_limb_ends(model, found[-1].pose, found[-1].trans) - truth, axis=1)
    assert off.max() < 0.05, off


def test_second_look_trunks(model, spec):
    """The second look's trunks: the fit's own and the same to have its spine searched again; a spine
    twisting the chest 120 degrees round against the hips adds the hips turned under the chest (the chest's
    world rotation kept, no twist left between them); a twist of 30 degrees adds nothing."""
    from scipy.spatial.transform import Rotation

    body = ps.part_body(model, np.zeros(model.n_betas), spec["solver"]["pose_search"])
    spine = [body.names.index(n) for n in ps.SPINE]
    R = np.tile(np.eye(3), (len(body.names), 1, 1))
    R[0] = Rotation.from_rotvec([0.0, 0.5, 0.0]).as_matrix()

    def chest(R):
        return R[0] @ R[spine[0]] @ R[spine[1]] @ R[spine[2]]

    for j in spine:
        R[j] = Rotation.from_rotvec([0.0, np.deg2rad(10), 0.0]).as_matrix()
    same, again = ps._trunks(body, R)
    assert np.allclose(same, R) and np.allclose(again, R) and again is not R
    for j in spine:
        R[j] = Rotation.from_rotvec([0.05, np.deg2rad(40), 0.0]).as_matrix()
    same, again, hips = ps._trunks(body, R)
    assert np.allclose(same, R) and np.allclose(again, R)
    assert np.allclose(chest(hips), chest(R))
    rel = Rotation.from_matrix(hips[0].T @ chest(hips)).as_quat()
    assert abs(2 * np.degrees(np.arctan2(rel[1], rel[3]))) < 1.0


def test_second_look_keeps_the_lower_energy(model, spec):
    """With the second look on every cold start (threshold 0) the fit ends at an energy no higher than
    without it (threshold inf), after more LM evaluations (both fits ran)."""
    import copy

    from toolkit.fit.objective import comparable_fit_energy
    from toolkit.fit.stages import register_frame
    from toolkit.scan import Scan
    from toolkit.scan.normals import estimate_point_normals

    rng = np.random.default_rng(11)
    points, _ = _cloud(model, family_pose("random", rng, model.rest_joints()), 6000, rng)
    scan = Scan(points=points, faces=None, normals=estimate_point_normals(points), path="cloud")
    fits = {}
    for threshold in (np.inf, 0.0):
        settings = copy.deepcopy(spec["solver"])
        settings["pose_search"]["second_look_energy"] = threshold
        fits[threshold] = register_frame(scan, model, spec["weights"], settings)
    assert comparable_fit_energy(fits[0.0]) <= comparable_fit_energy(fits[np.inf]) + 1e-12
    assert fits[0.0].iterations > fits[np.inf].iterations


def test_second_look_tries_its_starts_in_turn(model, spec, monkeypatch):
    """The second look fits its starts one at a time while the energy stays above second_look_energy:
    the first start's fit is kept when lower, a limb pass's only when lower by second_look_margin."""
    import copy

    from toolkit.fit import stages
    from toolkit.fit.frame import FrameFit
    from toolkit.scan import Scan
    from toolkit.scan.normals import estimate_point_normals

    rng = np.random.default_rng(11)
    points, V = _cloud(model, np.zeros((model.n_joints, 3)), 2000, rng)
    scan = Scan(points=points, faces=None, normals=estimate_point_normals(points), path="cloud")
    settings = copy.deepcopy(spec["solver"])
    settings["pose_search"].update(second_look_energy=0.9, second_look_margin=0.05)

    def run(energies, looks=3):
        """The energy register_frame ends at and the fits it ran, fits ending at `energies` in turn."""
        left = list(energies)

        def fake_solve(*args, **kwargs):
            return FrameFit(pose=np.zeros((model.n_joints, 3)), trans=np.zeros(3), beta=np.zeros(model.n_betas),
                            T_Est=V, vertices=V, faces=model.f, energies={"total": left.pop(0), "skin_reverse": 0.0},
                            iterations=1)

        monkeypatch.setattr(stages, "registration_start", lambda obj, *a: ([None], obj, False, 0))
        monkeypatch.setattr(stages, "second_look", lambda obj, scan, fit: [None] * looks)
        monkeypatch.setattr(stages, "solve", fake_solve)
        fit = stages.register_frame(scan, model, spec["weights"], settings)
        return fit.energies["total"], fit.iterations

    assert run([0.8]) == (0.8, 1)  # good enough: no second look
    assert run([2.0, 1.5, 1.45], looks=2) == (1.5, 3)  # a limb pass 3% lower is not kept
    assert run([2.0, 1.5, 1.45, 1.0]) == (1.0, 4)  # the runner-up's pass, far lower, is
    assert run([2.0, 1.99, 3.0, 3.0]) == (1.99, 4)  # the first start's fit is kept when lower at all
    assert run([2.0, 0.85, 0.1]) == (0.85, 2)  # below the threshold after the first start: done
    assert run([2.0, 2.1, 1.95, 0.5]) == (0.5, 4)
