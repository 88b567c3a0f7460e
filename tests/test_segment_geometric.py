"""toolkit.segment.geometric: skin from how tightly an untextured scan hugs the registered body, over time."""

import numpy as np
import pytest

from toolkit.geometry import mesh_edges, vertex_normals
from toolkit.scan import Scan
from toolkit.segment.geometric import (SequenceGeometry, combine_frames, frame_geometry, segment_geometric,
                                       skin_probability)
from toolkit.specs import load_spec

SPEC = load_spec("synthetic_inria")["segmentation"]


def tube_scan(model, rng, swing: float) -> tuple[Scan, np.ndarray]:
    """Points (P, 3) on the side of a tube body: its lower half bare (noise 1 mm), its upper half under a
    loose sleeve standing 20 mm + swing off the body; and the true skin mask (P,)."""
    V, F = model.v_template, model.f
    n = vertex_normals(V, F)
    idx = rng.choice(np.flatnonzero(np.abs(V[:, 1]) < 0.45), 6000)
    skin = V[idx, 1] < 0.0
    off = np.where(skin, rng.normal(0, 0.001, len(idx)), 0.02 + swing)
    pts = V[idx] + off[:, None] * n[idx] + rng.normal(0, 0.0005, (len(idx), 3))
    return Scan(points=pts, faces=None, normals=n[idx], colors=None, path="tube"), skin


def test_skin_probability_is_logistic_in_the_gap():
    geo = SPEC["geometric"]
    p = skin_probability(np.array([0.0, geo["hug_m"], 0.05]), geo)
    assert p[0] > 0.95 and p[1] == pytest.approx(0.5) and p[2] < 1e-6


def test_defaults_come_from_the_schema():
    assert load_spec("buff")["segmentation"]["geometric"]["frames"] == 10
    assert load_spec("buff")["refine"]["free_pose"] is False
    assert load_spec("synthetic_inria")["refine"]["free_pose"] is True


def test_bare_part_is_skin_and_loose_sleeve_is_cloth(toy_model):
    model, rng = toy_model(), np.random.default_rng(0)
    frames = [tube_scan(model, rng, swing) for swing in (0.0, 0.01, 0.025)]
    geo = [frame_geometry(s.points, model.v_template, model.f, SPEC["geometric"]) for s, _ in frames]
    seq = combine_frames(geo, [0, 1, 2], model.n_vertices)
    upper = model.v_template[:, 1] > 0.1
    assert np.nanmedian(seq.hug[upper]) < 0.01 and np.median(seq.slide[upper]) > 0.005
    scan, skin = frames[0]
    seg, conf = segment_geometric(scan, model.v_template, model.f, seq, None, SPEC, mesh_edges(model.f))
    got = seg.point_labels == 0
    assert (got & skin).sum() / got.sum() > 0.98  # precision
    assert (got & skin).sum() / skin.sum() > 0.9  # recall
    assert conf[skin].mean() > 0.9 and conf[~skin].mean() < 0.1


def test_a_region_that_hugs_only_in_one_frame_is_not_skin(toy_model):
    """Cloth that touches the body in the segmented frame but swings off it in the others slides: cloth."""
    model, rng = toy_model(), np.random.default_rng(1)
    frames = [tube_scan(model, rng, swing) for swing in (-0.02, 0.01, 0.03)]
    geo = [frame_geometry(s.points, model.v_template, model.f, SPEC["geometric"]) for s, _ in frames]
    scan, _ = frames[0]
    upper_points = scan.points[:, 1] > 0.05
    alone, _ = segment_geometric(scan, model.v_template, model.f, None, None, SPEC, mesh_edges(model.f))
    assert (alone.point_labels[upper_points] == 0).mean() > 0.9  # one frame alone: it hugs, so skin
    seq = combine_frames(geo, [0, 1, 2], model.n_vertices)
    seg, _ = segment_geometric(scan, model.v_template, model.f, seq, None, SPEC, mesh_edges(model.f))
    assert (seg.point_labels[upper_points] == 0).mean() < 0.05


def test_sequence_geometry_round_trips(tmp_path):
    seq = SequenceGeometry(np.array([0.5, np.nan]), np.array([0.01, 0.0]), np.array([3, 6]))
    seq.save(tmp_path / "g.npz")
    back = SequenceGeometry.load(tmp_path / "g.npz")
    np.testing.assert_array_equal(back.hug, seq.hug)
    np.testing.assert_array_equal(back.frames, seq.frames)
