"""report.html in a real browser: headless Chromium opens a copy of the page, alone in an empty folder, and the
page itself reports that its images loaded, the 3D viewer built its traces and frames, the slider moves bodies,
and nothing went to the console; a screenshot shows the viewer's error-coloured body."""

import shutil

import pytest
from matplotlib.image import imread

import chromium
from toolkit.cli import main

pytestmark = pytest.mark.skipif(chromium.binary() is None,
                                reason=f"needs Debian's chromium (`make test` installs it as root: {chromium.INSTALL})")

CHECK = """
const plots = [...document.querySelectorAll(".js-plotly-plot")];
const external = [...document.querySelectorAll("script[src], link[href], img")]
  .map(el => el.getAttribute("src") || el.getAttribute("href")).filter(u => !u.startsWith("data:"));
const images = [...document.querySelectorAll("img")].map(im => [im.alt, im.complete && im.naturalWidth > 0]);
const out = [];
for (const gd of plots) {
  const traces = gd._fullData.map(t => ({type: t.type, name: t.name, visible: t.visible, points: t.x.length,
                                         faces: t.i ? t.i.length : 0, intensity: t.intensity ? t.intensity.length : 0}));
  const frames = gd._transitionData._frames.map(f => f.name);
  const last = gd._fullData.length - 1;
  const before = gd._fullData[last].x[0];
  await Plotly.animate(gd, [frames[frames.length - 1]],
                       {mode: "immediate", frame: {duration: 0, redraw: true}, transition: {duration: 0}});
  const moved = gd._fullData[last].x[0] !== before;
  await Plotly.restyle(gd, {visible: true});
  const box = gd.getBoundingClientRect();
  out.push({traces, frames, moved, legend: gd.querySelectorAll(".legend .traces").length,
            canvases: gd.querySelectorAll("canvas").length,
            box: [box.left, box.top + window.scrollY, box.width, box.height]});
}
return {plots: out, external, images, height: document.body.scrollHeight};
"""


@pytest.mark.slow
def test_report_html_draws_the_viewer_in_chromium(tmp_path, perturbed_copies):
    from toolkit.synth.generate import SynthConfig, generate

    root, out, rep = tmp_path / "data", tmp_path / "out", tmp_path / "report"
    generate(SynthConfig(out=root, kind="buff", subjects=1, garments=["shortlong"], actions=["hips"], frames=3,
                         resolution=15000), progress=False)
    perturbed_copies(root, out, {"detailed": 1.0, "naive": 6.0})
    assert main(["eval", str(out), "--gt", str(root), "--out", str(rep)]) == 0
    alone = tmp_path / "copied"
    alone.mkdir()
    page = shutil.copy(rep / "report.html", alone / "report.html")

    found = chromium.inspect_page(alone / "report.html", CHECK, tmp_path)
    assert found["errors"] == [], found["errors"]
    res = found["result"]
    assert "exception" not in res, res
    assert res["external"] == [], "the page loads nothing from outside itself"
    assert res["images"] and all(ok for _, ok in res["images"]), res["images"]
    (viewer,) = res["plots"]
    names = [t["name"] for t in viewer["traces"]]
    assert names == ["scan (thinned)", "ground truth", "naive", "detailed"]
    scan, gt, *bodies = viewer["traces"]
    assert scan["type"] == "scatter3d" and 1000 < scan["points"] <= 12000
    assert gt["type"] == "mesh3d" and gt["faces"] > 10000, "bodies at full resolution"
    assert all(b["intensity"] == b["points"] == gt["points"] for b in bodies), "one error per body vertex"
    assert len(viewer["frames"]) == 3 and viewer["moved"], "the slider's frames move the bodies"
    assert viewer["legend"] == 4 and viewer["canvases"] >= 1

    shot = chromium.screenshot(page.as_uri(), tmp_path / "report.png", size=(1200, min(res["height"], 12000)))
    left, top, width, height = (int(v) for v in viewer["box"])
    image = imread(shot)[top:top + height, left:left + width, :3]
    assert image.shape[0] > 300 and image.shape[1] > 300
    ink = image.min(axis=2) < 0.9
    assert ink.mean() > 0.05, "the viewer is not blank"
    blue = (image[..., 2] > 0.45) & (image[..., 0] < 0.3) & (image[..., 1] < 0.3)
    assert blue.mean() > 0.01, "the detailed body (1 mm everywhere) shows in the colour scale's blue"
