"""`fit --ablations all_cloth`: fusion and refinement again on the main run's registrations with every point
cloth, into all_cloth/; the same bodies as a separate --all-cloth run, seen by eval, kept while its settings
hold and redone (or removed) when they change; the ablation's weights put the body on bare skin labelled
cloth without drawing it into loose cloth."""

import shutil

import numpy as np
import pytest

from eval.bench.bm_fit import cloth_thickness, sample_surface
from eval.buff import evaluate_buff
from eval.layout import discover_methods, select_methods
from toolkit.body.model import load_model
from toolkit.body.parts import semantic_groups
from toolkit.datasets import Dataset
from toolkit.fit.frame import FrameFit
from toolkit.fit.stages import refine_frame
from toolkit.geometry import face_normals, vertex_normals
from toolkit.pipeline import FitOptions, fit_path
from toolkit.results import ResultsLayout
from toolkit.scan import Scan, read_mesh
from toolkit.specs import load_spec
from toolkit.tasks import stage_settings, stage_weights
from toolkit.tracking import invalidate

pytestmark = pytest.mark.slow

SEQ = "shortlong_hips"
BASE = dict(model="test", frames="0:3")


@pytest.fixture(scope="module")
def dataset(small_buff):
    return small_buff(3)


@pytest.fixture(scope="module")
def ablated(dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("ablated")
    return out, fit_path(dataset, out, FitOptions(ablations=("all_cloth",), **BASE))[0]


def _mtimes(folder):
    return {str(p.relative_to(folder)): p.stat().st_mtime_ns for p in folder.rglob("*.np[zy]")}


def test_bodies_equal_a_separate_all_cloth_run(dataset, ablated, tmp_path):
    out, run = ablated
    fit_path(dataset, tmp_path, FitOptions(all_cloth=True, **BASE))
    mine, theirs = ResultsLayout.of(out, "00001", SEQ).ablated("all_cloth"), ResultsLayout.of(tmp_path, "00001", SEQ)
    assert mine.method_dir("detailed") == out / "00001" / SEQ / "all_cloth" / "detailed"
    for frame in run["registered"]:
        for path in (mine.detailed(frame, "ply"), mine.posed_fusion(frame)):
            V, F = read_mesh(path)
            W, G = read_mesh(theirs.folder / path.relative_to(mine.folder / "all_cloth"))
            assert np.array_equal(F, G) and np.abs(V - W).max() < 1e-3  # mm
    main = ResultsLayout.of(out, "00001", SEQ)
    assert not np.allclose(read_mesh(main.detailed(run["registered"][0], "ply"))[0],
                           read_mesh(mine.detailed(run["registered"][0], "ply"))[0], atol=1e-3), \
        "the main run's bodies are the segmented ones"
    assert run["fitted"]["all_cloth/fusion"] == 1 and run["fitted"]["all_cloth/refinement"] == 3
    assert {"all_cloth/fusion", "all_cloth/refinement"} <= set(run["timings"])


def test_eval_sees_the_ablation_as_methods(ablated):
    out, _ = ablated
    names = [m.name for m in discover_methods(out)]
    assert names == ["all_cloth/fusion", "all_cloth/detailed", "fusion", "detailed"]


def test_eval_of_the_ablation_alone_finds_its_sequence(dataset, ablated):
    out, _ = ablated
    only = select_methods(discover_methods(out), ["all_cloth/detailed"])
    res = evaluate_buff(Dataset(dataset), only, progress=False)
    assert [(s.subject, s.seq, s.method) for s in res.sequences] == [("00001", SEQ, "all_cloth/detailed")]


def test_ablation_is_kept_while_its_settings_hold_and_redone_when_they_change(dataset, ablated, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(ablated[0], out)
    seq_dir, before = out / "00001" / SEQ, _mtimes(out / "00001" / SEQ)
    again = fit_path(dataset, out, FitOptions(ablations=("all_cloth",), **BASE))[0]
    assert again["fitted"]["all_cloth/fusion"] == 0 and again["reused"]["all_cloth/refinement"] == 3
    fit_path(dataset, out, FitOptions(**BASE))  # without the ablation: its outputs stay
    assert _mtimes(seq_dir) == before
    fit_path(dataset, out, FitOptions(ablations=("all_cloth",), max_fusion_points=5000, **BASE))
    after = _mtimes(seq_dir)
    for name, mtime in before.items():
        redone = name.startswith(("all_cloth/", "fusion/", "detailed/"))
        assert (after[name] != mtime) == redone, name
    frame = again["registered"][1]
    layout = ResultsLayout.of(out, "00001", SEQ)
    invalidate(layout, [frame])  # a re-fitted registration: what was made from the old one goes
    ablation = layout.ablated("all_cloth")
    assert not ablation.detailed(frame).exists() and not ablation.fusion_mesh.exists()
    assert ablation.detailed(again["registered"][0]).exists()


def _clothed_scan(model, skin: np.ndarray, rng: np.random.Generator) -> tuple[Scan, np.ndarray, np.ndarray]:
    """A scan of skin (N, 3) in cloth_thickness's cloth (3-20 mm thick, bare head, hands, arms and feet), 20000
    points with 1 mm noise: (scan, garment label (N,) per vertex, cloth thickness (N,) m)."""
    bare_label, thick = cloth_thickness(model)
    outer = skin + vertex_normals(skin, model.f) * thick[:, None]
    points, face, _ = sample_surface(outer, model.f, 20000, rng)
    normals = face_normals(outer, model.f)[face]
    scan = Scan(points=points + normals * rng.normal(scale=0.001, size=(len(points), 1)), faces=None,
                normals=normals)
    return scan, bare_label, thick


def test_all_cloth_weights_put_the_body_on_bare_skin_and_not_into_loose_cloth():
    """A scan bare on head, hands, arms and feet and in cloth 3-20 mm thick elsewhere, with 1 mm noise, every
    point labelled cloth, the body refined from 5 mm inside it: with the spec's all-cloth weights (E_outside
    as strong as E_fit, E_fit's robust scale near the noise) the bare parts end in the middle of the noise;
    with E_outside 100 times E_fit (E_fit's scale 5 mm) they stay over twice as far inside. The body under
    the cloth is not drawn out into it. (Both coupled to M(beta, 0), the true body here: the ablation's
    refinement coupled to the template it starts from would keep the start's 5 mm.)"""
    model, spec, rng = load_model("test"), load_spec("buff"), np.random.default_rng(0)
    beta = 0.5 * rng.normal(size=model.n_betas)
    body = model.rest_shape(beta)
    n = vertex_normals(body, model.f)
    scan, bare_label, thick = _clothed_scan(model, body, rng)
    inside = body - 0.005 * n
    start = FrameFit(pose=np.zeros((model.n_joints, 3)), trans=np.zeros(3), beta=beta, T_Est=inside,
                     vertices=inside, faces=model.f)
    bare, labels = bare_label == 0, np.ones(scan.n_points, dtype=np.int64)
    offsets = {}
    ablation = {**stage_settings(spec, True), "refine_cpl_template": False}
    for rule, weights, settings in (("ablation", stage_weights(spec, True), ablation),
                                    ("outside x100", {**spec["weights"], "fit": 1}, spec["solver"])):
        weights = {**weights, "detail": spec["refine"]["detail"]}
        fit = refine_frame(scan, model, labels, weights, settings, start, inside, beta)
        offsets[rule] = np.einsum("ic,ic->i", fit.vertices - body, n)  # outwards of the true body, m
    on_bare = {rule: abs(d[bare].mean()) for rule, d in offsets.items()}
    assert on_bare["ablation"] < 0.6e-3 and on_bare["ablation"] < 0.5 * on_bare["outside x100"], on_bare
    assert offsets["ablation"][~bare].mean() < 1e-3 < thick[~bare].mean() / 5


def _thicker_subject(model, rng: np.random.Generator, parts: list[str], mm: float):
    """A subject mm thicker than its shape M(beta, 0) on the semantic parts, in _clothed_scan's cloth: (beta
    (B,), M(beta, 0) (N, 3), its normals (N, 3), the parts (N,) bool, the subject's skin (N, 3), the scan, the
    garment label (N,))."""
    beta = 0.5 * rng.normal(size=model.n_betas)
    body = model.rest_shape(beta)
    n = vertex_normals(body, model.f)
    groups = semantic_groups(model)
    thicker = np.logical_or.reduce([groups[p] for p in parts])
    skin = body + n * (mm * 1e-3 * thicker)[:, None]
    scan, bare_label, _ = _clothed_scan(model, skin, rng)
    return beta, body, n, thicker, skin, scan, bare_label


def _refined_all_cloth(model, spec: dict, scan: Scan, template: np.ndarray, beta: np.ndarray,
                       settings: dict) -> np.ndarray:
    """Vertices (N, 3) of the zero-pose refinement from template (N, 3) with every point cloth, the ablation's
    refinement weights and the given solver settings."""
    start = FrameFit(pose=np.zeros((model.n_joints, 3)), trans=np.zeros(3), beta=beta, T_Est=template,
                     vertices=template, faces=model.f)
    weights = stage_weights(spec, True, refinement=True)
    labels = np.ones(scan.n_points, dtype=np.int64)
    return refine_frame(scan, model, labels, weights, settings, start, template, beta).vertices


def test_all_cloth_part_scales_bring_bare_forearms_and_hands_out_to_the_scan():
    """Forearms and hands 7 mm thicker than the body the refinement starts from (a subject the model's shapes do
    not fit), bare, every point labelled cloth, cloth 3-20 mm thick elsewhere, 1 mm noise: with the spec's
    all-cloth scales (E_fit's robust scale longer on forearms and hands) they come out over a third of the way
    to the skin; with the 2 mm scale everywhere they stay where they started. The body under the shirt and
    trousers stays within 2 mm of where it was (the upper arms, under a sleeve next to the thicker forearm,
    follow the forearm)."""
    model, spec, rng = load_model("test"), load_spec("buff"), np.random.default_rng(1)
    beta, body, n, limbs, _, scan, bare_label = _thicker_subject(model, rng, ["forearms", "hands"], 7.0)
    ablation = stage_settings(spec, True)
    under = (bare_label > 0) & ~semantic_groups(model)["upper_arms"]
    inside = {}
    for rule, settings in (("parts", ablation), ("2 mm everywhere", {**ablation, "fit_sigma_part_m": {}})):
        vertices = _refined_all_cloth(model, spec, scan, body, beta, settings)
        offsets = np.einsum("ic,ic->i", vertices - body, n)  # outwards of the start, m
        inside[rule] = 0.007 - offsets[limbs].mean()
        assert offsets[under].mean() < 2e-3, (rule, offsets[under].mean())
    assert inside["parts"] < 4.5e-3 and inside["2 mm everywhere"] > 6e-3, inside


def test_all_cloth_part_scales_bring_bare_feet_out_to_the_scan():
    """Feet 6 mm thicker than the body the refinement starts from, bare, every point labelled cloth, cloth 3-20
    mm thick elsewhere, 1 mm noise: with the spec's all-cloth scales (E_fit's robust scale longer on the feet
    too) they come out over two fifths of the way to the skin; with the feet at the 2 mm scale under a fifth.
    The body under the cloth stays within 2 mm of where it was."""
    model, spec, rng = load_model("test"), load_spec("buff"), np.random.default_rng(3)
    beta, body, n, feet, _, scan, bare_label = _thicker_subject(model, rng, ["feet"], 6.0)
    ablation = stage_settings(spec, True)
    parts = ablation["fit_sigma_part_m"]
    assert parts["feet"] > ablation["fit_sigma_m"]
    inside = {}
    for rule, settings in (("parts", ablation),
                           ("feet at 2 mm", {**ablation, "fit_sigma_part_m": {k: v for k, v in parts.items()
                                                                              if k != "feet"}})):
        vertices = _refined_all_cloth(model, spec, scan, body, beta, settings)
        offsets = np.einsum("ic,ic->i", vertices - body, n)  # outwards of the start, m
        inside[rule] = 0.006 - offsets[feet].mean()
        assert offsets[bare_label > 0].mean() < 2e-3, (rule, offsets[bare_label > 0].mean())
    assert inside["parts"] < 3.5e-3 and inside["feet at 2 mm"] > 4.8e-3, inside


def test_all_cloth_refinement_keeps_the_fusion_shape_under_loose_cloth():
    """A subject 6 mm thicker than the model's shape on the torso and thighs (a personal shape, under cloth
    3-20 mm thick), bare elsewhere, every point labelled cloth, 1 mm noise, refined from the true body as
    the fusion mesh: coupled to the fusion mesh (the ablation's refine_cpl_template) the body keeps that shape
    (within 2 mm: 1.5 mm outside since E_detail's band and smoothing scale are measured in metres, within 1 mm
    before); coupled to the model's shape M(beta, 0), as the method's refinement is, it sinks back over 2 mm
    further towards it where no cloth holds it."""
    model, spec, rng = load_model("test"), load_spec("buff"), np.random.default_rng(2)
    beta, _, n, bump, skin, scan, _ = _thicker_subject(model, rng, ["torso", "thighs"], 6.0)
    ablation = stage_settings(spec, True)
    assert ablation["refine_cpl_template"] and not spec["solver"]["refine_cpl_template"]
    sunk = {}
    for rule, settings in (("fusion mesh", ablation), ("M(beta, 0)", {**ablation, "refine_cpl_template": False})):
        vertices = _refined_all_cloth(model, spec, scan, skin, beta, settings)
        sunk[rule] = -np.einsum("ic,ic->i", vertices - skin, n)[bump].mean()  # inwards of the truth, m
    assert abs(sunk["fusion mesh"]) < 2e-3 and sunk["M(beta, 0)"] - sunk["fusion mesh"] > 2e-3, sunk
