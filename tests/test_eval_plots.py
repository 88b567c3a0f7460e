"""eval.plots and eval.render: figures are written without a display and show what they should."""

import numpy as np
import pytest
from matplotlib.image import imread

from eval.buff import SequenceErrors, Table
from eval.plots import plot_frame_errors, plot_landmark_curves, plot_landmark_frames, plot_table_bars
from eval.render import HeatPanel, colour_scale, heatmap_figure, render_panel


def summary(mean):
    s = {"mean": mean, "median": mean, "rms": mean, "p95": mean, "max": mean, "n": 1}
    return {"forward": s, "reverse": s, "symmetric": s}


def read_png(path):
    img = imread(path)
    assert img.ndim == 3 and img.shape[0] > 50 and img.shape[1] > 50
    return img


def test_line_and_bar_plots(tmp_path):
    recs = [SequenceErrors("00005", "shortlong_hips", m, [1, 2, 3], [summary(v), None, summary(v + 1)],
                           [None] * 3) for m, v in (("naive", 5.0), ("detailed", 2.0))]
    read_png(plot_frame_errors(recs, tmp_path / "frames.png", "x"))
    d = np.linspace(0, 50, 11)
    read_png(plot_landmark_curves({"a": (d, d / 50), "b": (d, np.sqrt(d / 50))}, tmp_path / "curves.png"))
    read_png(plot_landmark_frames({"a": ([1, 2, 3], np.array([3.0, np.nan, 4.0]))}, tmp_path / "lm.png"))
    table = Table(columns=[("shortlong", "00005"), ("shortshort", "00005")],
                  blocks={"hips": {"naive": [5.0, np.nan], "detailed": [2.0, 2.5]}})
    read_png(plot_table_bars(table, tmp_path / "bars.png", {"shortlong": "t-shirt"}))
    assert not list(tmp_path.glob(".*part"))


def test_colour_scale_rounds_the_95th_percentile_up(sphere):
    V, F = sphere(0.1, 10)
    panels = [HeatPanel("gt", V, F, None), HeatPanel("a", V, F, np.linspace(0, 10, len(V)))]
    assert colour_scale(panels) == pytest.approx(np.ceil(np.percentile(np.linspace(0, 10, len(V)), 95)))
    assert colour_scale(panels[:1]) == 1.0


def test_heat_panels_are_coloured_by_error(sphere):
    V, F = sphere(0.1, 20)
    grey = render_panel(HeatPanel("gt", V, F, None), 10.0, "front", 120).astype(float)
    hot = render_panel(HeatPanel("a", V, F, np.full(len(V), 10.0)), 10.0, "front", 120).astype(float)
    cold = render_panel(HeatPanel("b", V, F, np.zeros(len(V))), 10.0, "front", 120).astype(float)
    body = np.any(grey < 250, axis=2)
    assert body.mean() > 0.2
    assert np.abs(grey[body, 0] - grey[body, 2]).max() < 2
    assert np.all(hot[body, 0] > hot[body, 2]) and np.all(cold[body, 2] > cold[body, 0])


def test_heatmap_figure(tmp_path, sphere):
    V, F = sphere(0.1, 20)
    err = np.where(V[:, 1] > 0, 8.0, 1.0)
    p = heatmap_figure([HeatPanel("ground truth", V, F, None), HeatPanel("detailed", V, F, err)],
                       tmp_path / "hm.png", title="s q")
    img = read_png(p)
    assert img.shape[1] > img.shape[0] * 0.6


def test_landmark_frames_draw_frames_measured_apart(tmp_path):
    """Landmark errors measured on every third frame (NaN between, as eval gives them) are drawn as a line
    through those frames, not left as isolated points that draw nothing: the method's colour covers many
    more pixels than the legend's sample alone (a series with no finite value)."""
    frames = list(range(30))
    sparse = np.full(30, np.nan)
    sparse[1::3] = np.linspace(10.0, 30.0, 10)

    def blue_pixels(err, name):
        img = read_png(plot_landmark_frames({"a": (frames, err)}, tmp_path / name))[..., :3]
        return int((np.abs(img - np.array([0.12, 0.47, 0.71])).max(axis=2) < 0.08).sum())

    assert blue_pixels(sparse, "sparse.png") > 3 * blue_pixels(np.full(30, np.nan), "none.png")
