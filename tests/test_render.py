"""The headless ray-cast renderer: framing, colours, views, PNG output."""

from __future__ import annotations

import numpy as np

from toolkit.render import label_colors, label_legend, render_mesh, save_panels, scalar_colors


def _box(lo, hi):
    """An axis-aligned box mesh (8 vertices, 12 outward triangles)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    V = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    F = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    return V, F


def test_render_frames_the_mesh_and_uses_colours():
    V, F = _box([-0.3, 0.0, -0.1], [0.3, 1.8, 0.1])
    red = np.tile([1.0, 0.0, 0.0], (8, 1))
    img = render_mesh(V * 1000, F, red, size=(120, 200), view="front")
    assert img.shape == (200, 120, 3) and img.dtype == np.uint8
    assert np.all(img[0, 0] == 255) and np.all(img[-1, -1] == 255), "corners show the background"
    centre = img[100, 60].astype(int)
    assert centre[0] > 100 and centre[1] < 30 and centre[2] < 30, "the box is red in the middle"
    assert (img.min(axis=2) < 250).mean() > 0.2, "the mesh fills a good part of the frame"


def test_views_differ_and_back_shows_other_side():
    V, F = _box([-0.2, 0.0, -0.1], [0.2, 1.7, 0.1])
    colors = np.where(V[:, 2:3] > 0, [0.0, 0.0, 1.0], [0.0, 1.0, 0.0])
    front = render_mesh(V, F, colors, 100, "front")
    back = render_mesh(V, F, colors, 100, "back")
    side = render_mesh(V, F, colors, 100, "side")
    c = (50, 37)
    assert front[c][2] > front[c][1] and back[c][1] > back[c][2]
    assert (side.min(axis=2) < 250).sum() < (front.min(axis=2) < 250).sum(), "the box is thinner from the side"


def test_colour_maps_and_labelled_panels(tmp_path):
    c = scalar_colors(np.array([0.0, 0.5, 1.0, np.nan, 2.0]), 0, 1, over_color=(1.0, 0.0, 1.0))
    assert c.shape == (5, 3) and not np.allclose(c[0], c[2]) and np.allclose(c[3], 0.6)
    assert np.allclose(c[4], [1, 0, 1]) and not np.allclose(c[2], [1, 0, 1]), "only values above vmax overflow"
    assert label_colors(np.array([0, 1, 2, 3])).shape == (4, 3)
    V, F = _box([-0.2, 0.0, -0.1], [0.2, 1.7, 0.1])
    image = render_mesh(V, F, None, 100)
    legend = label_legend(["skin", "upper"])
    assert [n for n, _ in legend] == ["skin", "upper"] and np.allclose(legend[1][1], label_colors(np.array([1]))[0])
    from matplotlib.image import imread

    png = imread(save_panels(tmp_path / "x.png", [("a", image), ("b", image)], "title", legend))[..., :3]
    assert png.shape[0] > 100 and png.shape[1] > 150
    skin = np.all(np.abs(png - legend[0][1]) < 0.02, axis=2)
    assert skin.any() and np.flatnonzero(skin.any(axis=1)).min() > 0.8 * png.shape[0], "the legend is at the bottom"
    assert not list(tmp_path.glob(".*part"))
