"""Part segmentation of the body model: coverage and anatomical sanity."""

import dataclasses

import numpy as np
import pytest

from toolkit.body.model import load_model
from toolkit.body.parts import GROUPS, part_labels, semantic_groups


@pytest.fixture(scope="module", params=["test", "neutral"])
def model(request):
    return load_model(request.param)


def test_every_vertex_in_one_of_the_24_parts(model):
    labels = part_labels(model)
    assert labels.shape == (model.n_vertices,)
    assert labels.min() >= 0 and labels.max() < 24
    assert np.all(np.bincount(labels, minlength=24) > 0)


def test_groups_partition_the_vertices(model):
    groups = semantic_groups(model)
    assert tuple(groups) == GROUPS
    stacked = np.stack(list(groups.values()))
    assert stacked.dtype == bool
    np.testing.assert_array_equal(stacked.sum(0), 1)
    assert all(mask.sum() > 0 for mask in groups.values())


def test_groups_are_where_anatomy_puts_them(model):
    g = semantic_groups(model)
    V = model.v_template
    height = {k: V[m, 1].mean() for k, m in g.items()}
    reach = {k: np.abs(V[m, 0]).mean() for k, m in g.items()}
    assert max(height, key=height.get) == "head"
    assert g["head"][np.argmax(V[:, 1])] and g["feet"][np.argmin(V[:, 1])]
    assert height["feet"] < height["calves"] < height["thighs"] < height["torso"] < height["head"]
    assert reach["hands"] > reach["forearms"] > reach["upper_arms"] > reach["torso"]
    assert g["hands"][np.argmax(V[:, 0])] and g["hands"][np.argmin(V[:, 0])]


def test_left_right_parts_are_symmetric(model):
    counts = np.bincount(part_labels(model), minlength=24)
    V = model.v_template
    labels = part_labels(model)
    for j, name in enumerate(model.joint_names):
        if name.startswith("left_"):
            k = model.joint_names.index("right_" + name[5:])
            assert abs(counts[j] - counts[k]) <= 0.05 * max(counts[j], counts[k]) + 2
            assert V[labels == j, 0].mean() > 0 > V[labels == k, 0].mean()


def test_unknown_joints_follow_their_ancestor():
    m = load_model("test")
    head = m.joint_names.index("head")
    top = m.v_template[:, 1] > np.percentile(m.v_template[:, 1], 97)
    weights = np.zeros((m.n_vertices, 25))
    weights[:, :24] = m.weights
    weights[top] = 0
    weights[top, 24] = 1
    jaw = dataclasses.replace(
        m, weights=weights, parents=np.append(m.parents, head), joint_names=m.joint_names + ("jaw",),
        J_regressor=np.vstack([m.J_regressor, m.J_regressor[head:head + 1]]), _cache={})
    assert np.all(part_labels(jaw)[top] == 24)
    assert np.all(semantic_groups(jaw)["head"][top])
