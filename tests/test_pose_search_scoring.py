"""The pose search's batched scoring (toolkit.fit.pose_search) against straightforward versions: capsule
distances, the distance grid (distances and nearest points), the body-on-scan term of rigidly moved parts
and the kept coverage of the fixed parts."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from toolkit.body.model import load_model
from toolkit.fit import pose_search as ps
from toolkit.specs import load_spec


@pytest.fixture(scope="module")
def body():
    model = load_model("test")
    return ps.part_body(model, np.zeros(model.n_betas), load_spec("buff")["solver"]["pose_search"])


def _random_rotations(rng, shape):
    from scipy.spatial.transform import Rotation

    n = int(np.prod(shape))
    return Rotation.from_rotvec(rng.normal(size=(n, 3))).as_matrix().reshape(*shape, 3, 3)


def test_capsule_distance_matches_point_to_segment(monkeypatch):
    """Every capsule at once, in several blocks of hypotheses, equals the per-point, per-capsule distance."""
    rng = np.random.default_rng(0)
    K, C, Q = 7, 5, 40
    q = rng.normal(size=(Q, 3))
    a, b = rng.normal(size=(K, C, 3)), rng.normal(size=(K, C, 3))
    b[0, 0] = a[0, 0]  # a capsule of zero length is a ball
    r = rng.uniform(0.0, 0.5, C)
    monkeypatch.setattr(ps, "CAPSULE_BLOCK", 2 * C * Q)  # blocks of 2 hypotheses, the last one short
    got = ps._capsule_distance(q, a, b, r)
    ab = b - a
    t = np.clip(np.einsum("kcqd,kcd->kcq", q[None, None] - a[:, :, None], ab)
                / np.maximum(np.einsum("kcd,kcd->kc", ab, ab), 1e-12)[..., None], 0.0, 1.0)
    nearest = a[:, :, None] + t[..., None] * ab[:, :, None]
    want = np.maximum((np.linalg.norm(q[None, None] - nearest, axis=-1) - r[None, :, None]).min(axis=1), 0.0)
    assert got.shape == (K, Q)
    assert np.allclose(got, want, atol=1e-12)
    assert (got == 0).any() and (got > 0).any()


def test_distance_grid_is_near_the_true_distance_and_point_and_far_outside():
    rng = np.random.default_rng(1)
    points = rng.uniform(0.0, 0.5, size=(2000, 3))
    cell, pad = 0.02, 0.1
    grid = ps.DistanceGrid(points, cell, pad)
    inside = rng.uniform(-pad + 1e-3, 0.5 + pad - 1e-3, size=(3000, 3))
    outside = np.concatenate([rng.uniform(0.7, 2.0, size=(50, 3)), rng.uniform(-2.0, -0.2, size=(50, 3)),
                              [[0.25, 0.25, 5.0], [-1e6, 0.25, 0.25]]])
    true = cKDTree(points).query(inside)[0]
    got = grid.distance(inside.reshape(30, 100, 3)).reshape(-1)
    assert np.all(np.abs(got - true) <= np.sqrt(3) * cell + 1e-9)
    assert np.all(grid.distance(outside) == grid.far)
    near = grid.nearest(inside)
    assert np.all(np.linalg.norm(near - inside, axis=1) - true <= 2 * np.sqrt(3) * cell + 1e-9)
    assert np.all(cKDTree(points).query(near)[0] <= np.sqrt(3) * cell)  # a mean of one cell's points


def test_body_term_matches_the_gathered_rotations(body):
    """Each moving part's points turned by its world rotation, moved to its joint and scored on the grid."""
    rng = np.random.default_rng(2)
    grid = ps.DistanceGrid(rng.normal(size=(500, 3)) * 0.4, 0.02, 0.3)
    sc = ps._Scorer(body, grid, np.zeros((1, 3)), load_spec("buff")["solver"]["pose_search"])
    K, nj = 4, len(body.names)
    Rw, pos = _random_rotations(rng, (K, nj)), rng.normal(size=(K, nj, 3)) * 0.1
    moving = body.subtree(body.names.index("left_shoulder"))
    sel = moving[body.part]
    owner = body.part[sel]
    x = np.einsum("kmab,mb->kma", Rw[:, owner], body.points[sel] - body.joints[owner]) + pos[:, owner]
    want = ps._rho(grid.distance(x), 0.03).sum(1) / len(body.points)
    assert 0 < sel.sum() < len(body.points) and np.all(want > 0)
    assert np.allclose(sc.forward(Rw, pos, moving, 0.03), want, rtol=1e-12, atol=0)


def test_fixed_parts_distance_follows_the_hypothesis(body):
    """The kept coverage distance of the fixed parts is that of the hypothesis asked for, not a stale one."""
    rng = np.random.default_rng(3)
    q = rng.normal(size=(30, 3)) * 0.3
    sc = ps._Scorer(body, None, q, load_spec("buff")["solver"]["pose_search"])
    nj = len(body.names)
    fixed = ~body.subtree(body.names.index("left_shoulder"))
    hyp = [(_random_rotations(rng, (nj,)), rng.normal(size=(nj, 3)) * 0.2) for _ in range(2)]
    for Rw, pos in hyp + hyp[::-1] + [(hyp[0][0], hyp[0][1] + 0.1)]:
        want = sc.capsule_distance(Rw[None], pos[None], fixed, q)[0]
        assert np.array_equal(sc.fixed_distance(Rw, pos, fixed), want)
