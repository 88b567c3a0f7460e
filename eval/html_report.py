"""`report.html`: the report in one self-contained page, with an interactive 3D viewer per sequence.

The page holds `report.md` rendered to HTML (tables, and the plots and heat
maps embedded as PNG data), and for each sequence with ground-truth bodies a
plotly figure: the scan (thinned to `SCAN_POINTS` points), the ground-truth
body and every method's body at full resolution, the methods coloured by each
vertex's distance to the ground-truth surface on the report's fixed colour
scale (values above it in the overflow colour), a frame slider and a legend
that shows or hides each layer. plotly's JavaScript is embedded once, so the
file opens offline, from any copy of the report folder.
"""

from __future__ import annotations

import base64
import html
import re
from pathlib import Path

import markdown
import numpy as np
import plotly.graph_objects as go
from matplotlib import colormaps

from eval.buff import SequenceErrors, read_body
from eval.layout import MethodSource
from eval.metrics import MM_PER_M, surface_error
from eval.render import HEAT_CMAP, OVER_COLOR, error_scale
from toolkit.datasets import Dataset
from toolkit.io_atomic import atomic_path

SCAN_POINTS = 12_000
VIEWER_FRAMES = 20
COLOUR_LEVELS = 6
GT_COLOR = "rgb(190, 190, 190)"
OVERFLOW_SHARE = 0.04
STYLE = """
body { font-family: system-ui, sans-serif; max-width: 1100px; margin: 1em auto; padding: 0 1em; color: #222; }
table { border-collapse: collapse; margin: 0.6em 0; font-size: 0.92em; }
th, td { border: 1px solid #ccc; padding: 0.2em 0.6em; }
td { text-align: right; } td:first-child, th:first-child { text-align: left; }
img { max-width: 100%; }
nav { background: #f4f4f4; padding: 0.5em 1em; border-radius: 4px; }
.viewer-note { color: #555; font-size: 0.9em; }
"""


def plotly_colorscale(vmax_mm: float) -> tuple[list, float]:
    """(colorscale, cmax): the heat maps' colour map on [0, vmax_mm] and the overflow colour above it up to cmax."""
    cmap = colormaps[HEAT_CMAP]
    top = 1.0 - OVERFLOW_SHARE
    scale = [[top * t, "rgb({:.0f}, {:.0f}, {:.0f})".format(*(255 * np.asarray(cmap(t)[:3])))]
             for t in np.linspace(0.0, 1.0, 11)]
    over = "rgb({:.0f}, {:.0f}, {:.0f})".format(*(255 * np.asarray(OVER_COLOR)))
    return scale + [[top, over], [1.0, over]], vmax_mm / top


def viewer_frames(records: list[SequenceErrors]) -> list[int]:
    """Ground-truth frames every method has a body for, at most VIEWER_FRAMES of them evenly spaced."""
    common = [f for f in records[0].frames if all(f not in r.missing for r in records)]
    step = -(-len(common) // VIEWER_FRAMES) if common else 1
    return common[::step]


def _mm(V: np.ndarray, origin: np.ndarray) -> dict:
    """x, y, z (N,) uint16 in whole mm from origin (3,) plus 2**15, of vertices V (N, 3) in metres: half the size of
    float32, a millimetre is far below what the viewer shows, and (unlike small signed numbers) their base64 has few
    '/', which plotly's HTML escapes to six characters."""
    P = np.round((np.asarray(V) - origin) * MM_PER_M) + 2**15
    return dict(zip("xyz", np.clip(P, 0, 2**16 - 1).astype(np.uint16).T))


def scan_marker(colors: np.ndarray | None) -> dict:
    """Marker of the scan's points: their colours (P, 3) in [0, 1] quantised to COLOUR_LEVELS per channel, as one
    byte per point into a discrete colour scale, or one grey when the scan has none."""
    if colors is None:
        return {"color": "#8c8c8c", "size": 1.5}
    n = COLOUR_LEVELS
    q = np.clip(np.round(np.asarray(colors) * (n - 1)), 0, n - 1).astype(np.uint8)
    levels = np.linspace(0, 255, n)
    palette = [[k / (n**3 - 1), "rgb({:.0f}, {:.0f}, {:.0f})".format(*levels[[k // n**2, k // n % n, k % n]])]
               for k in range(n**3)]
    return {"color": (q[:, 0] * n**2 + q[:, 1] * n + q[:, 2]).astype(np.uint8), "colorscale": palette,
            "cmin": 0, "cmax": n**3 - 1, "size": 1.5}


def frame_layers(ds: Dataset, by_name: dict[str, MethodSource], records: list[SequenceErrors], frame: int,
                 origin: np.ndarray) -> list[dict]:
    """One frame's layer data (coordinates from origin (3,) in metres): the thinned scan, the ground truth, then per
    method its vertices and per-vertex distance to the ground-truth surface (mm)."""
    subject, seq = records[0].subject, records[0].seq
    sequence = ds.sequence(subject, seq)
    scan = sequence.load_scan(frame)
    keep = np.sort(np.random.default_rng(frame).permutation(len(scan.points))[:SCAN_POINTS])
    layers = [dict(_mm(scan.points[keep], origin),
                   marker=scan_marker(None if scan.colors is None else scan.colors[keep]))]
    gt_V, gt_F = sequence.gt_body(frame)
    layers.append(dict(_mm(gt_V, origin), F=gt_F))
    for r in records:
        V, F = read_body(by_name[r.method].frame_path(subject, seq, frame), ds.scale)
        err = surface_error(gt_V, gt_F, V, F).est_to_gt * MM_PER_M
        layers.append(dict(_mm(V, origin), F=F, intensity=err.astype(np.float32)))
    return layers


def _traces(layers: list[dict], records: list[SequenceErrors], colorscale: list, cmax: float,
            vmax_mm: float) -> list:
    """The first frame's plotly traces: scan points, ground-truth mesh, one error-coloured mesh per method."""
    scan, gt, bodies = layers[0], layers[1], layers[2:]
    traces = [go.Scatter3d(x=scan["x"], y=scan["y"], z=scan["z"], mode="markers", marker=scan["marker"],
                           name="scan (thinned)", hoverinfo="skip", visible="legendonly"),
              go.Mesh3d(x=gt["x"], y=gt["y"], z=gt["z"], i=gt["F"][:, 0], j=gt["F"][:, 1], k=gt["F"][:, 2],
                        color=GT_COLOR, name="ground truth", showlegend=True, hoverinfo="skip",
                        visible="legendonly")]
    ticks = list(np.linspace(0.0, vmax_mm, 6))
    for n, (r, b) in enumerate(zip(records, bodies)):
        last = n == len(bodies) - 1
        traces.append(go.Mesh3d(
            x=b["x"], y=b["y"], z=b["z"], i=b["F"][:, 0], j=b["F"][:, 1], k=b["F"][:, 2], intensity=b["intensity"],
            colorscale=colorscale, cmin=0.0, cmax=cmax, showscale=last, name=r.method, showlegend=True,
            visible=True if last else "legendonly", hovertemplate=f"{r.method}<br>%{{intensity:.1f}} mm<extra></extra>",
            colorbar={"title": {"text": "distance to the ground-truth surface (mm)", "side": "right"},
                      "tickvals": ticks + [cmax], "ticktext": [f"{t:g}" for t in ticks] + [f"> {vmax_mm:g}"]}))
    return traces


def _frame_update(layers: list[dict]) -> list[dict]:
    """Per trace, what changes from frame to frame (coordinates, scan colours, errors)."""
    return [go.Scatter3d(**layers[0])] + [go.Mesh3d(**{k: v for k, v in layer.items() if k != "F"})
                                          for layer in layers[1:]]


def sequence_viewer(ds: Dataset, methods: list[MethodSource], records: list[SequenceErrors],
                    vmax_mm: float | None) -> go.Figure | None:
    """The 3D viewer of one sequence (None when no frame has a body from every method), its colour scale on
    [0, vmax_mm] (None: from the errors shown)."""
    frames = viewer_frames(records)
    if not frames:
        return None
    by_name = {m.name: m for m in methods}
    origin = ds.sequence(records[0].subject, records[0].seq).gt_body(frames[0])[0].mean(axis=0)
    layers = {f: frame_layers(ds, by_name, records, f, origin) for f in frames}
    errors = [b["intensity"] for f in frames for b in layers[f][2:]]
    vmax_mm = error_scale(errors) if vmax_mm is None else float(vmax_mm)
    colorscale, cmax = plotly_colorscale(vmax_mm)
    for err in errors:
        np.minimum(err, cmax, out=err)
    fig = go.Figure(data=_traces(layers[frames[0]], records, colorscale, cmax, vmax_mm),
                    frames=[go.Frame(name=str(f), data=_frame_update(layers[f]), traces=list(range(2 + len(records))))
                            for f in frames])
    step = {"mode": "immediate", "frame": {"duration": 0, "redraw": True}, "transition": {"duration": 0}}
    fig.update_layout(
        height=800, margin={"l": 0, "r": 0, "t": 40, "b": 0}, uirevision="viewer",
        title={"text": f"{records[0].subject} {records[0].seq}: bodies coloured by error, frame slider below",
               "font": {"size": 14}},
        legend={"title": {"text": "click to show / hide"}, "x": 0.0, "y": 0.98},
        scene={"aspectmode": "data", "camera": {"up": {"x": 0, "y": 1, "z": 0}, "eye": {"x": 0, "y": 0, "z": 2.1}},
               **{a: {"visible": False} for a in ("xaxis", "yaxis", "zaxis")}},
        sliders=[{"active": 0, "currentvalue": {"prefix": "frame "}, "pad": {"t": 10},
                  "steps": [{"label": str(f), "method": "animate", "args": [[str(f)], step]} for f in frames]}])
    return fig


def _inline_images(body: str, report_dir: Path) -> str:
    """The HTML with every `<img src="relative.png">` replaced by the PNG's data so the page stands alone."""
    def embed(m: re.Match) -> str:
        path = report_dir / html.unescape(m.group(1))
        if not path.is_file():
            return m.group(0)
        return f'src="data:image/png;base64,{base64.b64encode(path.read_bytes()).decode("ascii")}"'

    return re.sub(r'src="([^":]+\.png)"', embed, body)


def viewer_section(figures: list[tuple[str, go.Figure]]) -> str:
    """The HTML of the 3D viewer section; plotly's JavaScript goes in with the first figure."""
    parts = ['<h2 id="viewer">3D viewer</h2>',
             '<p class="viewer-note">Per sequence: the scan (a thinned copy, hidden at first), the ground truth (grey, '
             "hidden at first) and each method's body at full resolution, coloured by each vertex's distance to the "
             "ground-truth surface on the heat maps' scale (beyond its end, in magenta). Click a legend entry to show "
             "or hide it, drag to turn, scroll to zoom, move the slider to change frame.</p>"]
    for n, (name, fig) in enumerate(figures):
        parts.append(fig.to_html(full_html=False, include_plotlyjs=n == 0, div_id=f"viewer-{name}",
                                 auto_play=False, config={"displaylogo": False, "responsive": True}))
    return "\n".join(parts)


def write_html_report(report_dir: Path, ds: Dataset, methods: list[MethodSource], sequences: list[SequenceErrors],
                      vmax_mm: float | None) -> Path:
    """Write `report.html` from the report folder's `report.md` and its PNGs, with a viewer per sequence of
    `sequences` (every method's errors on each sequence); returns its path."""
    text = (report_dir / "report.md").read_text()
    body = _inline_images(markdown.markdown(text, extensions=["tables"]), report_dir)
    groups: dict[tuple[str, str], list[SequenceErrors]] = {}
    for r in sequences:
        groups.setdefault((r.subject, r.seq), []).append(r)
    figures = [(f"{s}-{q}", fig) for (s, q), recs in sorted(groups.items())
               if (fig := sequence_viewer(ds, methods, recs, vmax_mm)) is not None]
    title = html.escape(text.splitlines()[0].lstrip("# ")) if text else "undercloth report"
    nav = '<nav>The report with its pictures; <a href="#viewer">3D viewer</a> per sequence after the tables.</nav>'
    split = body.find("<h2", body.find("<h2") + 1)
    split = len(body) if split < 0 else split
    page = (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><title>{title}</title>'
            f"<style>{STYLE}</style></head><body>\n{nav if figures else ''}\n{body[:split]}\n"
            f"{viewer_section(figures) if figures else ''}\n{body[split:]}\n</body></html>\n")
    path = report_dir / "report.html"
    with atomic_path(path) as tmp:
        tmp.write_text(page, encoding="utf-8")
    return path
