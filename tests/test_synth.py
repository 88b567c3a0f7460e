"""The synthetic generator: layout, determinism, labels, garments enclosing the body, holes, noise."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from toolkit.body import load_model
from toolkit.geometry import MeshQuery, RayScene
from toolkit.scan import read_ply
from toolkit.synth import SynthConfig, generate
from toolkit.synth.garments import clothed_surface, make_outfit
from toolkit.synth.generate import _posed_track, prepare_subject
from toolkit.synth.mesh import NormalOperator, adjacency, cluster_vertices, independent_set
from toolkit.synth.motion import J, action_trajectory
from toolkit.synth.scanner import ScannerSettings, hole_model, ring_cameras, scan, visible

TEST_MODELS = {"female": "test", "male": "test"}
FPS = 60.0


def _cfg(out, **kw) -> SynthConfig:
    base = dict(out=Path(out), kind="buff", subjects=1, garments=["shortlong"], actions=["hips"], frames=3,
                resolution=6000, seed=3, models=TEST_MODELS)
    base.update(kw)
    return SynthConfig(**base)


def _xyz(ply) -> np.ndarray:
    return np.stack([ply.vertex[a].astype(np.float64) for a in "xyz"], axis=1)


@pytest.fixture(scope="module")
def buff_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth_buff")
    generate(_cfg(root), progress=False)
    return root


@pytest.fixture(scope="module")
def inria_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth_inria")
    generate(_cfg(root, kind="inria", garments=["wide"], actions=["walk"], frames=4, subjects=2), progress=False)
    return root


def test_buff_layout(buff_root):
    meta = json.loads((buff_root / "dataset.json").read_text())
    assert meta == {"kind": "buff", "units": "mm", "fps": 60, "subjects": {"00001": {"gender": "female"}}}
    seq = buff_root / "sequences" / "00001" / "shortlong_hips"
    gt = buff_root / "ground_truth" / "00001" / "shortlong_hips"
    scans = sorted(seq.glob("shortlong_hips.*.ply"))
    assert [p.name for p in scans] == [f"shortlong_hips.{k:06d}.ply" for k in (1, 2, 3)]
    assert (buff_root / "ground_truth" / "00001" / "00001_minimal.ply").is_file()
    counts = []
    for p in scans:
        num = p.name.split(".")[1]
        ply = read_ply(p)
        V = _xyz(ply)
        height = V[:, 1].max() - V[:, 1].min()
        assert 1000 < height < 2300, "scan coordinates must be millimetres, Y up"
        assert ply.faces is not None and len(ply.faces) > 0
        assert ply.vertex["red"].dtype == np.uint8
        labels = np.load(gt / f"labels.{num}.npy")
        assert labels.shape == (ply.n_vertices,)
        assert set(np.unique(labels)) == {0, 1, 2}
        body = read_ply(gt / f"shortlong_hips.{num}.ply")
        assert body.faces is not None and body.n_vertices == load_model("test").n_vertices
        counts.append(ply.n_vertices)
    assert len(set(counts)) > 1, "the vertex count must change from frame to frame"
    assert not (seq / "init_joints.npz").exists() and not (gt / "markers.npz").exists()


def test_inria_layout(inria_root):
    meta = json.loads((inria_root / "dataset.json").read_text())
    assert meta["kind"] == "inria" and meta["subjects"] == {"00001": {"gender": "female"}, "00002": {"gender": "male"}}
    for sid in ("00001", "00002"):
        seq = inria_root / "sequences" / sid / "wide_walk"
        gt = inria_root / "ground_truth" / sid / "wide_walk"
        ply = read_ply(seq / "wide_walk.000001.ply")
        assert "red" not in ply.vertex
        markers = np.load(gt / "markers.npz")
        pos, names = markers["positions"], markers["names"]
        assert pos.shape == (4, names.shape[0], 3) and names.shape[0] >= 20
        body = _xyz(read_ply(gt / "wide_walk.000002.ply"))
        seen = np.isfinite(pos[1]).all(axis=1)
        d = np.linalg.norm(body[None] - pos[1][seen][:, None], axis=2).min(axis=1)
        assert np.all(d < 1e-3), "markers lie on the ground-truth body (mm)"
        joints = np.load(seq / "init_joints.npz")["positions"]
        assert joints.shape == (4, 24, 3)
        labels = np.load(gt / "labels.000001.npy")
        assert labels.shape == (ply.n_vertices,)


def test_same_seed_same_bytes_with_any_workers(tmp_path):
    cfg = dict(frames=3, resolution=3000)
    generate(_cfg(tmp_path / "a", workers=1, **cfg), progress=False)
    generate(_cfg(tmp_path / "b", workers=2, **cfg), progress=False)
    generate(_cfg(tmp_path / "c", seed=4, workers=1, **cfg), progress=False)
    files = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*") if p.is_file())
    assert len(files) >= 11
    for rel in files:
        assert (tmp_path / "a" / rel).read_bytes() == (tmp_path / "b" / rel).read_bytes(), rel
    scan_rel = Path("sequences/00001/shortlong_hips/shortlong_hips.000001.ply")
    assert (tmp_path / "a" / scan_rel).read_bytes() != (tmp_path / "c" / scan_rel).read_bytes()


def _frame(code, action, noise_mm, resolution=20000, kind_colour=True, frame=1, holes=True):
    """One frame made through the library: (rig, outfit, gt base body (N, 3), scan frame, clothed
    surface); holes=False leaves out the armpit, crotch and random holes (soles and top of head stay)."""
    cfg = _cfg("/unused", resolution=resolution)
    cache = {}
    subject, rig, model = prepare_subject(cfg, 0, cache)
    rng = np.random.default_rng(11)
    outfit = make_outfit(code, rig, subject, rng)
    pose, trans = action_trajectory(action, frame + 1, FPS, rng, rig.joints)
    verts, joints, lag_v, lag_j = _posed_track(model, subject, pose, trans, FPS)
    surf = clothed_surface(rig, outfit, verts[frame], lag_v[frame], pose[frame], joints[frame, J["pelvis"]],
                           lag_j[frame, J["pelvis"]], frame / FPS, 0.0)
    settings = ScannerSettings(noise_m=noise_mm / 1000, colour=kind_colour, cameras=ring_cameras(8),
                               n_patches=6 if holes else 0)
    hole = hole_model(rig, rng)
    if not holes:
        hole.static[:] = False
    return rig, outfit, verts[frame], scan(surf, rig, hole, settings, rng, frame / FPS), surf


def _base_corner_rows(rig) -> np.ndarray:
    """For each base vertex, the fine vertex at the same place (subdivision corners)."""
    S = rig.sub.S.tocsr()
    corner = np.flatnonzero(np.isclose(S.max(axis=1).toarray().ravel(), 1.0))
    out = np.empty(S.shape[1], np.int64)
    out[S[corner].indices] = corner
    return out


@pytest.mark.parametrize("code,action", [("shortlong", "hips"), ("shortshort", "shoulders_mill"),
                                         ("wide", "walk"), ("layered", "knee")])
def test_no_body_shows_through_garments(code, action):
    rig, outfit, body, frame, surf = _frame(code, action, noise_mm=0.0, holes=False)
    fine = _base_corner_rows(rig)
    g = rig.graph.tocoo()
    dressed = outfit.label > 0
    near_edge = np.zeros(rig.n_fine, bool)
    near_edge[g.row[dressed[g.row] != dressed[g.col]]] = True
    for _ in range(4):
        near_edge[g.col[near_edge[g.row]]] = True
    under = dressed[fine] & ~near_edge[fine]
    assert under.sum() > 100
    # the clothed surface encloses the covered body: a ray along the body normal meets cloth >= 2 mm out
    # (downward normals excepted: a skirt is open below)
    n = NormalOperator(load_model("test").f, body.shape[0])(body)[under]
    up = n[:, 1] > -0.7
    hits = RayScene(surf.vertices, surf.faces).cast(body[under][up] + 1e-4 * n[up], n[up])
    covered = np.isfinite(hits.t_hit)
    assert np.mean(covered) > 0.995, f"{np.mean(~covered):.4f} of covered body points not under cloth"
    assert np.mean(hits.t_hit > 0.002) > 0.98, "cloth at least 2 mm out (less only where body parts touch)"
    # no scan point lies on a covered part of the body, and covered scan points carry garment labels
    c = MeshQuery(body, load_model("test").f).closest(frame.vertices)
    corner = np.argmax(c.bary, axis=1)
    on_covered = under[load_model("test").f[c.face, corner]] & (c.dist < 0.06)
    assert on_covered.sum() > 100
    assert np.mean(c.dist[on_covered] > 0.002) > 0.995
    assert np.mean(frame.labels[on_covered] > 0) > 0.99


def test_holes_present():
    rig, outfit, body, frame, _ = _frame("shortlong", "hips", noise_mm=0.0)
    fine = _base_corner_rows(rig)
    model = load_model("test")
    n = NormalOperator(model.f, model.n_vertices)(body)
    q = MeshQuery(frame.vertices, frame.faces)
    soles = rig.feet[fine] & (n[:, 1] < -0.7)
    top = rig.head[fine] & (n[:, 1] > 0.85)
    for region in (soles, top):
        assert region.sum() > 3
        assert np.median(q.closest(body[region]).dist) > 0.008
    e = np.sort(np.concatenate([frame.faces[:, [0, 1]], frame.faces[:, [1, 2]], frame.faces[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    assert np.sum(counts == 1) > 100, "the scan must have open boundaries (holes)"


@pytest.mark.parametrize("noise_mm", [0.0, 1.0])
def test_noise_level(noise_mm):
    rig, outfit, body, frame, _ = _frame("shortlong", "hips", noise_mm=noise_mm)
    model = load_model("test")
    q = MeshQuery(body, model.f)
    skin = frame.labels == 0
    c = q.closest(frame.vertices[skin])
    signed = np.einsum("pk,pk->p", frame.vertices[skin] - c.points, c.normal)
    robust_sigma = 1.4826 * np.median(np.abs(signed - np.median(signed)))
    if noise_mm == 0:
        assert robust_sigma < 2e-4
    else:
        assert 0.7e-3 < robust_sigma < 1.4e-3


def test_independent_set_is_maximal():
    model = load_model("test")
    A = adjacency(model.f, model.n_vertices)
    member = independent_set(A)
    neighbours = A @ member.astype(np.float64)
    assert 0.15 < member.mean() < 0.4
    assert np.all(neighbours[member] == 0), "no two members are neighbours"
    assert np.all(neighbours[~member] > 0), "every other vertex has a member neighbour"
    assert np.array_equal(member, independent_set(A)) and not np.array_equal(member, independent_set(A, seed=1))


def test_visibility_matches_casting_every_vertex_on_the_full_surface():
    _, _, _, _, surf = _frame("shortlong", "hips", noise_mm=0.0)
    cams = ring_cameras(8)
    seen = visible(surf, cams, ~surf.hidden)
    V, n = surf.vertices, surf.normals
    d = V[:, None, :] - cams[None]
    dist = np.linalg.norm(d, axis=2)
    cos = -np.einsum("nck,nk->nc", d, n) / dist
    ref = np.zeros(V.shape[0], bool)
    scene = RayScene(V, surf.faces)
    for _ in range(3):
        cam = np.argmax(cos, axis=1)
        ok = cos[np.arange(V.shape[0]), cam] > 0.12
        hits = scene.cast(cams[cam], d[np.arange(V.shape[0]), cam] / dist[np.arange(V.shape[0]), cam, None])
        ref |= ok & (hits.t_hit >= dist[np.arange(V.shape[0]), cam] - 0.003)
        cos[np.arange(V.shape[0]), cam] = -1
    ref &= ~surf.hidden
    assert 0.6 < ref.mean() < 0.95
    assert np.mean(seen != ref) < 0.02, "coarse occluder and voting agree with per-vertex casting on the surface"


def test_clustering_merges_cells_and_keeps_a_clean_mesh():
    model = load_model("test")
    from toolkit.synth.mesh import subdivide

    sub = subdivide(model.f, model.n_vertices, 3)
    V = sub.S @ model.v_template
    level = np.where(V[:, 1] > np.median(V[:, 1]), 1, 0)
    level[:50] = -1
    size = np.array([0.01, 0.03])
    c = cluster_vertices(V, sub.faces, size, level)
    cell = np.floor(V / size[np.maximum(level, 0)][:, None]).astype(np.int64)
    same = c.cluster[:, None] == c.cluster[None, :]
    key_same = (cell[:, None] == cell[None, :]).all(axis=2) & (level[:, None] == level[None, :]) & (level[:, None] >= 0)
    assert np.array_equal(same, key_same | np.eye(V.shape[0], dtype=bool)), "merged exactly when cell and grid coincide"
    f = c.faces
    assert np.all((f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])), "no degenerate faces"
    assert np.unique(np.sort(f, axis=1), axis=0).shape[0] == f.shape[0], "no repeated faces"
    values = np.random.default_rng(0).normal(size=(V.shape[0], 2))
    mean = c.mean(values)
    ref = np.stack([np.bincount(c.cluster, weights=values[:, k]) for k in range(2)], 1) / np.bincount(c.cluster)[:, None]
    assert np.allclose(mean, ref)
    labels = (V[:, 0] > 0).astype(np.int64)
    maj = c.majority(labels, 2)
    assert np.array_equal(maj[c.cluster[:50]], labels[:50]), "a lone vertex keeps its label"
