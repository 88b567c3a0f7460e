"""The `Scan` type, reading scans and meshes (PLY, OBJ) and the unit conventions."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from toolkit.errors import UnderclothError
from toolkit.scan.extent import within_extent
from toolkit.scan.normals import scan_normals
from toolkit.scan.obj import read_obj
from toolkit.scan.ply import read_ply

log = logging.getLogger(__name__)

UNIT_SCALE = {"m": 1.0, "cm": 0.01, "mm": 0.001}
PERSON_HEIGHT_M = (0.5, 3.0)
COLOR_NAMES = (("red", "green", "blue"), ("r", "g", "b"), ("diffuse_red", "diffuse_green", "diffuse_blue"))


@dataclass
class Scan:
    """One scan in metres.

    points (P, 3) float64 metres; faces (F, 3) int64 or None (point cloud);
    normals (P, 3) unit, outward; colors (P, 3) float in [0, 1] or None;
    path the source file; units the file's units; source_index (P,) int64
    index of each point in the file (labels files index the file's vertices:
    `labels[scan.source_index]` follows cleaning and downsampling); source_points
    the number of vertices in the file (the length of its labels files);
    cleaning the number of points removed per kind by `clean_scan` (empty before).
    """

    points: np.ndarray
    faces: np.ndarray | None
    normals: np.ndarray
    colors: np.ndarray | None = None
    path: str = ""
    units: str = "m"
    source_index: np.ndarray = field(default=None)
    source_points: int | None = None
    cleaning: dict = field(default_factory=dict)

    def __post_init__(self):
        self.points = np.asarray(self.points, dtype=np.float64)
        if self.faces is not None:
            self.faces = np.asarray(self.faces, dtype=np.int64).reshape(-1, 3)
        self.normals = np.asarray(self.normals, dtype=np.float64)
        if self.colors is not None:
            self.colors = np.asarray(self.colors, dtype=np.float64)
        if self.source_index is None:
            self.source_index = np.arange(len(self.points), dtype=np.int64)
        if self.source_points is None:
            self.source_points = len(self.points)

    @property
    def n_points(self) -> int:
        return len(self.points)

    def subset(self, keep: np.ndarray, faces: np.ndarray | None = None) -> "Scan":
        """The scan restricted to points `keep` ((P,) bool or indices); faces remapped, or replaced by `faces`
        (given in the old numbering) when passed. Faces touching a dropped point are dropped."""
        keep = np.asarray(keep)
        idx = np.flatnonzero(keep) if keep.dtype == bool else np.asarray(keep, dtype=np.int64)
        new_faces = None
        src_faces = self.faces if faces is None else faces
        if src_faces is not None:
            remap = np.full(len(self.points), -1, dtype=np.int64)
            remap[idx] = np.arange(len(idx))
            f = remap[src_faces]
            new_faces = f[(f >= 0).all(axis=1)]
        return replace(self, points=self.points[idx], faces=new_faces, normals=self.normals[idx],
                       colors=None if self.colors is None else self.colors[idx],
                       source_index=self.source_index[idx])


def _suffix(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix not in (".ply", ".obj"):
        raise UnderclothError(f"{path}: unknown scan format '{path.suffix}'; use .ply or .obj")
    if not path.is_file():
        what = "a directory, not a scan file" if path.is_dir() else "no such file"
        raise UnderclothError(f"{path}: {what}")
    return suffix


def _read_raw(path: Path):
    """(points (P, 3) float64, faces or None, colours (P, 3) in [0, 1] or None, normals or None) as stored."""
    if _suffix(path) == ".obj":
        v, f, colors, normals = read_obj(path)
        if colors is not None and colors.max(initial=0) > 1.0:
            colors = colors / 255.0
        return v, (f if len(f) else None), colors, normals
    ply = read_ply(path)
    vx = ply.vertex
    pts = np.column_stack([vx["x"], vx["y"], vx["z"]]).astype(np.float64)
    colors = None
    for names in COLOR_NAMES:
        if all(n in vx for n in names):
            c = np.column_stack([vx[n] for n in names])
            if c.dtype.kind in "ui":
                colors = c.astype(np.float64) / float(np.iinfo(c.dtype).max)
            else:
                c = c.astype(np.float64)
                colors = c / 255.0 if c.max(initial=0) > 1.0 else c
                if not ((colors >= 0) & (colors <= 1)).all():
                    raise UnderclothError(f"{path}: PLY vertex colours '{names[0]}'.. must lie in 0..1 (or 0..255) "
                                          "as floats; the file is damaged")
            break
    normals = None
    if all(n in vx for n in ("nx", "ny", "nz")):
        normals = np.column_stack([vx["nx"], vx["ny"], vx["nz"]]).astype(np.float64)
    faces = ply.faces if ply.faces is not None and len(ply.faces) else None
    return pts, faces, colors, normals


def read_mesh(path: str | Path, require_faces: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (N, 3) float64 and triangles (F, 3) int64 of a PLY/OBJ file, raw values, file order kept.

    With require_faces, a file without faces is an error; otherwise F is (0, 3).
    """
    path = Path(path)
    v, f, _, _ = _read_raw(path)
    if f is None:
        if require_faces:
            raise UnderclothError(f"{path}: expected a triangle mesh but the file has no faces")
        f = np.zeros((0, 3), np.int64)
    return v, f


def person_extent(points: np.ndarray) -> float:
    """Robust largest bounding-box side (0.5-99.5 percentiles) of the finite points (P, 3) within the
    scan's robust extent (far outliers left out), in their units."""
    p = points[within_extent(points)]
    if len(p) == 0:
        return 0.0
    lo, hi = np.percentile(p, [0.5, 99.5], axis=0)
    return float((hi - lo).max())


def infer_units(points: np.ndarray, path: str | Path = "scan") -> str:
    """'mm' or 'm' from the size of a person scan (points (P, 3) in file units); implausible size is an error."""
    extent = person_extent(points)
    lo, hi = PERSON_HEIGHT_M
    for units in ("m", "mm"):
        metres = extent * UNIT_SCALE[units]
        if lo <= metres <= hi:
            log.info("%s: units not given, inferred '%s' from the scan's extent %.4g", path, units, extent)
            return units
    raise UnderclothError(
        f"{path}: cannot infer units: the scan's largest extent is {extent:.4g}, which is neither a person "
        f"in metres nor in millimetres ({lo}-{hi} m); set \"units\" in dataset.json or pass units explicitly")


def check_units(points: np.ndarray, units: str, path: str | Path = "scan") -> float:
    """Scale factor to metres for `units`, after checking the scan's size is plausible for a person."""
    if units not in UNIT_SCALE:
        raise UnderclothError(f"{path}: unknown units {units!r}; use one of {', '.join(UNIT_SCALE)}")
    extent = person_extent(points) * UNIT_SCALE[units]
    if extent > 10 * PERSON_HEIGHT_M[1] or 0 < extent < 0.01:
        other = [u for u in UNIT_SCALE if 0.2 <= person_extent(points) * UNIT_SCALE[u] <= 5]
        hint = f"; the size fits units '{other[0]}'" if other else ""
        raise UnderclothError(f"{path}: in units '{units}' the scan is {extent:.4g} m across, not a person{hint}")
    return UNIT_SCALE[units]


def read_scan(path: str | Path, units: str | None = None, estimate_normals: bool = True) -> Scan:
    """Read a PLY/OBJ scan into a `Scan` in metres (units 'mm' | 'm' | 'cm', or None to infer).

    Points are kept as stored (no cleaning; see `clean_scan`), so indices match
    the file's vertices. Normals: the file's, else from faces, else estimated
    (left zero when not estimate_normals, for `clean_scan` to estimate after
    cleaning); oriented outward.
    """
    path = Path(path)
    pts, faces, colors, normals = _read_raw(path)
    if not np.isfinite(pts).all(axis=1).any():
        raise UnderclothError(f"{path}: the scan has no finite points (all NaN or inf); re-export it")
    if units is None:
        units = infer_units(pts, path)
    scale = check_units(pts, units, path)
    pts = pts * scale
    return Scan(points=pts, faces=faces, normals=scan_normals(pts, faces, normals, estimate_normals),
                colors=colors, path=str(path), units=units)
