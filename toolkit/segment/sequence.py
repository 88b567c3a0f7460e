"""Segment every frame of a sequence from its registered templates; write labels, the appearance model, a preview.

Registrations are read from, and labels written to, results layouts (toolkit.results; the same one in
`undercloth fit`). Outputs under `<out>/labels/`: `labels.<NNNNNN>.npy` (one int8 label per scan
vertex, file order), `vertex_labels.<NNNNNN>.npy` (one per template vertex),
`appearance.npz` + `appearance.json` (the fitted colour model),
`labels.<NNNNNN>.png` (the first frame's labelled template, front and back,
and the scan in colour and labelled),
`segment.json` (settings, per-frame label counts and timings). Untextured scans
(no colour) are segmented from geometry and time instead (toolkit.segment.geometric):
`geometry.npz` (the sequence's hug and slide per template vertex) and
`skin_confidence.<NNNNNN>.npy` (P(skin) per scan vertex, float16) in place of
the appearance files.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from toolkit.body.parts import semantic_groups
from toolkit.errors import UnderclothError
from toolkit.geometry import mesh_edges
from toolkit.io_atomic import write_json, write_npy
from toolkit.render import label_colors, label_legend, render_mesh, save_panels
from toolkit.results import REGISTRATION, ResultsLayout
from toolkit.scan import read_mesh
from toolkit.segment.appearance import CLASS_NAMES, Appearance, fit_appearance, load_appearance
from toolkit.segment.frame import segment_frame
from toolkit.segment.geometric import SequenceGeometry, combine_frames, frame_geometry, segment_geometric
from toolkit.segment.prior import semantic_prior

log = logging.getLogger(__name__)


def registered_template(fits: ResultsLayout, frame: int, n_vertices: int, scale: float) -> np.ndarray:
    """Vertices (N, 3) in metres of the frame's registered template (its registration .ply)."""
    path = fits.registration(frame, "ply")
    if not path.is_file():
        raise UnderclothError(f"{path}: no registered template for frame {frame:06d}; run the registration stage "
                              "(`undercloth fit`) first or point --fits at its results folder")
    V, _ = read_mesh(path, require_faces=False)
    if V.shape[0] != n_vertices:
        raise UnderclothError(f"{path}: {V.shape[0]} vertices, but the body model has {n_vertices}; "
                              "pass the model the registration used (--model)")
    return V * scale


def preview(path: Path, V: np.ndarray, F: np.ndarray, vertex_labels: np.ndarray, title: str, scan=None,
            point_labels: np.ndarray | None = None) -> None:
    """Write a PNG of the template V (N, 3), F coloured by vertex_labels (N,), front and back, and beside it
    the scan (when it is a mesh) in its own colours and coloured by point_labels (P,), with a label legend."""
    panels = [(f"registered template\nlabels, {v}", render_mesh(V, F, label_colors(vertex_labels), size=480, view=v))
              for v in ("front", "back")]
    if scan is not None and scan.faces is not None and point_labels is not None:
        panels += [("scan\nits colours", render_mesh(scan.points, scan.faces, scan.colors, size=480)),
                   ("scan\nlabels", render_mesh(scan.points, scan.faces, label_colors(point_labels), size=480))]
    save_panels(path, panels, title, label_legend(CLASS_NAMES))


def sequence_appearance(seq, fits: ResultsLayout, out: ResultsLayout, model, spec: dict,
                        frame: int) -> Appearance | None:
    """The colour model of a sequence: `out`'s appearance.npz if it exists, else fitted on `frame`
    (the first frame) and saved there; None when the scans have no colour."""
    path = out.appearance
    if path.is_file():
        return load_appearance(path)
    scan = seq.load_scan(frame)
    if scan.colors is None:
        log.info("%s: scans have no colour; skin is found from geometry and time", seq.path)
        return None
    V = registered_template(fits, frame, model.n_vertices, seq.dataset.scale)
    appearance = fit_appearance(scan, V, semantic_groups(model), spec)
    appearance.save(path)
    return appearance


def sequence_geometry(seq, fits: ResultsLayout, out: ResultsLayout, model, spec: dict,
                      frames: list[int]) -> SequenceGeometry:
    """The hug and slide of an untextured sequence: `out`'s geometry.npz if it exists, else
    measured on up to `segmentation.geometric.frames` registered frames spread over `frames` and saved."""
    path = out.geometry
    if path.is_file():
        return SequenceGeometry.load(path)
    geo = spec["geometric"]
    pick = np.unique(np.round(np.linspace(0, len(frames) - 1, min(int(geo["frames"]), len(frames)))).astype(int))
    used = [frames[i] for i in pick]
    per_frame = [frame_geometry(seq.load_scan(f).points, registered_template(
        fits, f, model.n_vertices, seq.dataset.scale), model.f, geo) for f in used]
    result = combine_frames(per_frame, used, model.n_vertices)
    result.save(path)
    return result


def segment_and_write(seq, frame: int, fits: ResultsLayout, out: ResultsLayout, model, spec: dict,
                      appearance: Appearance | None, prior: np.ndarray | None, edges: np.ndarray,
                      all_cloth: bool = False, with_preview: bool = False,
                      geometry: SequenceGeometry | None = None) -> dict:
    """Segment one frame from its registered template and write its labels (scan vertices, template
    vertices) and, with_preview, the labelled PNG; returns the frame's summary (seconds, label counts).
    Without an appearance model, a sequence geometry segments the frame from geometry and time (and
    writes the frame's skin confidence)."""
    t0 = time.perf_counter()
    scan = seq.load_scan(frame)
    V = registered_template(fits, frame, model.n_vertices, seq.dataset.scale)
    if appearance is None and geometry is not None and not all_cloth:
        seg, confidence = segment_geometric(scan, V, model.f, geometry, prior, spec, edges)
        write_npy(out.skin_confidence(frame), confidence.astype(np.float16))
    else:
        seg = segment_frame(scan, V, model.f, appearance, prior, spec, all_cloth=all_cloth, edges=edges)
    write_npy(out.vertex_labels(frame), seg.vertex_labels.astype(np.int8))
    if with_preview:
        title = (f"{seq.subject}/{seq.name} frame {frame}: skin / cloth segmentation"
                 + (" (all cloth)" if all_cloth else ""))
        preview(out.labels_preview(frame), V, model.f, seg.vertex_labels, title, scan, seg.point_labels)
    write_npy(out.labels(frame), seg.point_labels.astype(np.int8))  # last: it marks the frame done
    counts = np.bincount(seg.point_labels, minlength=len(CLASS_NAMES))
    return {"seconds": time.perf_counter() - t0, "points": dict(zip(CLASS_NAMES, map(int, counts)))}


def segment_sequence(seq, fits: ResultsLayout, out: ResultsLayout, model, spec: dict, all_cloth: bool = False,
                     use_prior: bool = True, frames: list[int] | None = None) -> dict:
    """Segment the scans of a `toolkit.datasets.Sequence` (all frames, or `frames`) and write `out`'s labels.

    fits: the results holding the sequence's registration; model:
    the BodyModel the registration used; spec: the data spec's `segmentation`
    section. Frames without a registered template are skipped with a
    warning (an error when none has one). The appearance model is fitted on
    the first frame segmented. Returns the summary written to `segment.json`.
    """
    frames = list(seq.frames if frames is None else frames)
    have = [f for f in frames if fits.registration(f, "ply").is_file()]
    if not have:
        registered_template(fits, frames[0], model.n_vertices, seq.dataset.scale)
    if len(have) < len(frames):
        log.warning("%s: %d of %d frames have no registered template in %s; segmenting the other %d",
                    seq.path, len(frames) - len(have), len(frames), fits.method_dir(REGISTRATION), len(have))
    frames = have
    edges = mesh_edges(model.f)
    prior = semantic_prior(model, spec) if use_prior else None
    appearance = None if all_cloth else sequence_appearance(seq, fits, out, model, spec, frames[0])
    geometry = None if all_cloth or appearance is not None else sequence_geometry(seq, fits, out, model, spec,
                                                                                   frames)
    summary = {"sequence": f"{seq.subject}/{seq.name}", "all_cloth": all_cloth, "prior": use_prior,
               "settings": spec, "frames": {}}
    if appearance is not None:
        summary["appearance"] = appearance.to_dict()
    for k, frame in enumerate(tqdm(frames, desc=f"segment {seq.name}", unit="frame")):
        summary["frames"][f"{frame:06d}"] = segment_and_write(seq, frame, fits, out, model, spec, appearance,
                                                              prior, edges, all_cloth, with_preview=k == 0,
                                                              geometry=geometry)
    write_json(out.segment_summary, summary)
    log.info("%s/%s: %d frames labelled (%s) in %s", seq.subject, seq.name, len(frames),
             "all cloth" if all_cloth or appearance is None else "segmented", out.labels_dir)
    return summary
