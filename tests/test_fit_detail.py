"""E_detail (toolkit.fit.detail): the gap along the normals, its smooth part, a belly under cloth that the
refinement recovers with the term and misses without it, and on an all-cloth scan the band left out by bare
skin and tight cloth."""
import numpy as np
import pytest

from eval.bench.bm_fit import cloth_thickness, point_distances, sample_surface
from toolkit.body.model import MODELS_DIR, load_model
from toolkit.fit.detail import near_tight, normal_gaps, smooth_part
from toolkit.fit.frame import FrameFit
from toolkit.fit.stages import refine_frame
from toolkit.fit.objective import objective
from toolkit.geometry import GeodesicField, PointIndex, face_normals, vertex_normals
from toolkit.scan import Scan
from toolkit.specs import load_spec

pytestmark = pytest.mark.skipif(not (MODELS_DIR / "test.npz").exists(), reason="shipped test model not built")

BUFF = load_spec("buff")


@pytest.fixture(scope="module")
def model():
    return load_model("test")


def test_normal_gaps_measure_the_distance_along_the_normal():
    rng = np.random.default_rng(0)
    plane = np.column_stack([rng.uniform(-1, 1, 4000), rng.uniform(-1, 1, 4000), np.full(4000, 0.02)])
    plane[:20, 2] = 0.5  # a few stray points do not move the median
    vertices = np.column_stack([rng.uniform(-0.5, 0.5, (50, 2)), rng.uniform(-0.01, 0.01, 50)])
    up = np.tile([0.0, 0.0, 1.0], (50, 1))
    index, point_up = PointIndex(plane), np.tile([0.0, 0.0, 1.0], (4000, 1))
    gaps, ok = normal_gaps(index, point_up, vertices, up, 16, 0.3)
    assert ok.all() and np.allclose(gaps, 0.02 - vertices[:, 2], atol=1e-6)
    # points facing the other way are not measured (a sole over the floor sees the foot's sides)
    gaps, ok = normal_gaps(index, point_up, vertices, -up, 16, 0.3)
    assert not ok.any() and np.all(gaps == 0)
    gaps, ok = normal_gaps(index, -point_up, vertices, -up, 16, 0.3)
    assert ok.all() and np.allclose(gaps, vertices[:, 2] - 0.02, atol=1e-6)


def test_smooth_part_keeps_slow_changes_and_leaves_out_bumps(model):
    y = model.v_template[:, 1]
    known = np.arange(model.n_vertices) % 3 != 0
    const = smooth_part(model, np.full(model.n_vertices, 0.02), known, 0.2)
    assert np.allclose(const, 0.02, atol=1e-6)  # a constant gap is all smooth, also where not known
    slope = 0.01 * (y - y.mean()) / np.ptp(y)
    bump = np.zeros(model.n_vertices)
    centre = np.argmax(model.v_template[:, 2] * (np.abs(y - np.median(y)) < 0.1))
    bump[centre] = 0.01
    s = smooth_part(model, slope + bump, np.ones(model.n_vertices, bool), 0.2)
    assert abs((slope + bump - s)[centre]) > 0.7 * 0.01  # the bump is detail
    assert np.abs(slope + bump - s)[np.arange(model.n_vertices) != centre].max() < 0.3 * 0.01


def _grid(n: int, x0: float) -> tuple[np.ndarray, np.ndarray]:
    """A 1 m square grid of n x n vertices at x offset x0 (V (n n, 3), F)."""
    x, y = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n))
    V = np.column_stack([x.ravel() + x0, y.ravel(), np.zeros(n * n)])
    idx = np.arange(n * n).reshape(n, n)
    F = np.vstack([np.stack([idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:]], -1).reshape(-1, 3),
                   np.stack([idx[:-1, :-1], idx[1:, 1:], idx[1:, :-1]], -1).reshape(-1, 3)])
    return V, F


def test_smooth_part_scale_is_metres_on_fine_and_coarse_meshes():
    """The same 5 cm bump on a fine (1 cm edges) and a coarse (2.5 cm edges) patch of one mesh leaves the
    same share of it to E_detail at a 5 cm scale (by edge count it left the coarse patch's bump to the
    smooth part: a body's legs have edges 2.5 times as long as its face's); a longer scale on one patch
    (a per-part scale, solver.detail_smooth_part_m) leaves more of its bump to E_detail."""
    from types import SimpleNamespace

    (Vf, Ff), (Vc, Fc) = _grid(101, 0.0), _grid(41, 2.0)
    V, F = np.vstack([Vf, Vc]), np.vstack([Ff, Fc + len(Vf)])
    mesh = SimpleNamespace(v_template=V, f=F, n_vertices=len(V), _cache={})
    centre = np.where(np.arange(len(V)) < len(Vf), 0.5, 2.5)
    bump = 0.01 * np.exp(-((V[:, 0] - centre) ** 2 + (V[:, 1] - 0.5) ** 2) / (2 * 0.05**2))
    peak = [np.argmax(np.where(np.arange(len(V)) < len(Vf), bump, 0)), np.argmax(np.where(np.arange(len(V)) >= len(Vf), bump, 0))]
    detail = bump - smooth_part(mesh, bump, np.ones(len(V), bool), 0.05)
    share = detail[peak] / bump[peak]
    assert 0.2 < share[0] < 0.8 and abs(share[0] - share[1]) < 0.1
    longer = np.where(np.arange(len(V)) < len(Vf), 0.05, 0.2)
    detail = bump - smooth_part(mesh, bump, np.ones(len(V), bool), longer)
    assert abs(detail[peak[0]] / bump[peak[0]] - share[0]) < 0.02 and detail[peak[1]] / bump[peak[1]] > share[1] + 0.2


def test_detail_scales_per_body_part(model):
    from toolkit.body.parts import semantic_groups
    from toolkit.errors import UnderclothError
    from toolkit.fit.objective import detail_scales

    torso = semantic_groups(model)["torso"]
    scales = detail_scales(model, {"detail_smooth_m": 0.05, "detail_smooth_part_m": {"torso": 0.1}})
    assert np.all(scales[torso] == 0.1) and np.all(scales[~torso] == 0.05)
    with pytest.raises(UnderclothError, match="detail_smooth_part_m"):
        detail_scales(model, {"detail_smooth_m": 0.05, "detail_smooth_part_m": {"belly": 0.1}})


def _belly_scan(model):
    """A body with a 15 mm belly the shape space cannot express (its part in the shape space taken out) in
    the zero pose, under cloth 3-20 mm thick (bm_fit.cloth_thickness), the belly 15 cm from any skin: (beta,
    the shape space's body M(beta, 0), the true body, the belly's height (N,) m, vertex labels, the scan's
    point labels, the scan of the cloth)."""
    rng = np.random.default_rng(1)
    beta = 0.5 * rng.normal(size=model.n_betas)
    rest = model.rest_shape(beta)
    n = vertex_normals(rest, model.f)
    pelvis, spine = model.rest_joints(beta)[[0, model.joint_names.index("spine2")]]
    y = 0.5 * (pelvis[1] + spine[1])
    front = (np.abs(rest[:, 0] - pelvis[0]) < 0.05) & (np.abs(rest[:, 1] - y) < 0.05)
    centre = np.array([pelvis[0], y, rest[front, 2].max()])
    blob = 0.015 * np.exp(-np.sum((rest - centre) ** 2, axis=1) / (2 * 0.08**2))
    D = (n * blob[:, None]).reshape(-1)
    S = model.shapedirs.reshape(-1, model.n_betas)
    body = rest + (D - S @ np.linalg.lstsq(S, D, rcond=None)[0]).reshape(-1, 3)
    vlabel, thick = cloth_thickness(model)
    outer = body + vertex_normals(body, model.f) * thick[:, None]
    pts, face, bary = sample_surface(outer, model.f, 8000, rng)
    labels = vlabel[model.f[face]][np.arange(len(pts)), np.argmax(bary, axis=1)]
    scan = Scan(points=pts, faces=None, normals=face_normals(outer, model.f)[face])
    return beta, rest, body, blob, vlabel, labels, scan


def test_fusion_mesh_takes_the_cloths_shape_with_e_detail(model):
    """The method's fusion mesh has E_detail (fusion.detail; README, "E_detail per body part"): fitted from
    the true shape coefficients to cloth 3-20 mm thick over a body with a belly the shape space cannot
    express, its vertices under the cloth end 3.1 mm from the true body without the term (along the
    normals, mean), 1.4 mm with it; the all-cloth ablation keeps its own weight (all_cloth_weights.detail)."""
    from toolkit.fit.stages import fit_fusion_mesh
    from toolkit.tasks import fusion_weights, stage_settings

    weights = fusion_weights(BUFF, False)
    assert weights["detail"] == BUFF["fusion"]["detail"] > 0
    assert fusion_weights(BUFF, True)["detail"] == BUFF["all_cloth_weights"]["detail"]
    assert "detail" not in BUFF["weights"]  # the registration has none
    beta, rest, body, blob, vlabel, labels, scan = _belly_scan(model)
    n, cloth = vertex_normals(body, model.f), vlabel > 0
    settings = dict(stage_settings(BUFF, False), detail_smooth_m=0.15)  # the test model is coarse
    missed = {}
    for weight in (0.0, weights["detail"]):
        fit = fit_fusion_mesh(scan, model, labels, {**weights, "detail": weight}, settings, beta=beta)
        missed[weight] = np.abs(np.einsum("ic,ic->i", fit.vertices - body, n))[cloth].mean()
        assert (fit.energies["detail"] > 0) == (weight > 0)
    assert missed[weights["detail"]] < 0.6 * missed[0.0], missed


def test_detail_term_carries_a_belly_through_the_cloth(model):
    """A body with a 15 mm belly the shape space cannot express, under cloth 3-20 mm thick whose belly
    is 15 cm from any skin: refined from the shape space's body without E_detail the body keeps its flat
    front; with it the belly shows through the cloth and is recovered, the body as a whole about as near the
    truth (the fast change of this cloth's thickness near skin comes through a little: E_detail's 2 cm band,
    solver.detail_skin_m, is under one edge of this coarse mesh, 4-6 cm: 1.16 times the error without the
    term, under 1.1 with a 4 cm band)."""
    beta, rest, body, blob, vlabel, labels, scan = _belly_scan(model)
    start = FrameFit(pose=np.zeros((model.n_joints, 3)), trans=np.zeros(3), beta=beta, T_Est=rest, vertices=rest,
                     faces=model.f)
    belly = (blob > 0.5 * blob.max()) & (vlabel > 0)
    errors = {}
    for weight in (0.0, 1.0):
        fit = refine_frame(scan, model, labels, {**BUFF["weights"], "detail": weight},
                           dict(BUFF["solver"], detail_smooth_m=0.15), start, rest, beta)
        d = np.linalg.norm(fit.vertices - body, axis=1)
        errors[weight] = (d[belly].mean(), point_distances(body, fit.vertices, model.f).mean())
        assert (fit.energies["detail"] > 0) == (weight > 0)
    assert errors[1.0][0] < 0.3 * errors[0.0][0], errors
    assert errors[1.0][1] < 1.25 * errors[0.0][1], errors


def test_all_cloth_detail_band_by_bare_skin_and_tight_cloth(model):
    """Every point cloth, the body bare on head, hands, arms and feet and under cloth 3-20 mm thick elsewhere:
    with solver.detail_tight_m 5 mm the vertices whose smooth gap is under it (bare skin, the cloth's tight
    edges) and those within detail_skin_m of them along the body are E_detail's band, the loose cloth
    farther away is not; without the setting, or on a scan with skin, there is no band."""
    rng = np.random.default_rng(3)
    rest = model.rest_shape(0.5 * rng.normal(size=model.n_betas))
    vlabel, thick = cloth_thickness(model)
    outer = rest + vertex_normals(rest, model.f) * thick[:, None]
    pts, face, _ = sample_surface(outer, model.f, 8000, rng)
    scan = Scan(points=pts, faces=None, normals=face_normals(outer, model.f)[face])
    settings = {**BUFF["solver"], **BUFF["all_cloth_solver"], "detail_skin_m": 0.3}  # the test model is coarse
    assert settings["detail_tight_m"] == 0.005 and BUFF["solver"]["detail_tight_m"] is None
    measured = np.ones(model.n_vertices, bool)
    cloth = np.zeros(len(pts), bool)
    obj = objective(scan, model, cloth, BUFF["weights"], settings, hold_pose=True, hold_beta=True)
    band = near_tight(obj, thick, measured)
    near = GeodesicField(model.v_template, model.f).distance(thick < 0.005) <= settings["detail_skin_m"]
    assert np.array_equal(band, near) and band[vlabel == 0].all()
    assert 0.2 < (~band[vlabel > 0]).mean() < 0.9  # the loose cloth far from the edges keeps E_detail
    off = objective(scan, model, cloth, BUFF["weights"], {**settings, "detail_tight_m": None}, hold_pose=True,
                    hold_beta=True)
    skin = objective(scan, model, np.arange(len(pts)) % 2 == 0, BUFF["weights"], settings, hold_pose=True,
                     hold_beta=True)
    assert not near_tight(off, thick, measured).any() and not near_tight(skin, thick, measured).any()
