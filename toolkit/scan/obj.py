"""Wavefront OBJ reading and writing that keeps the file's vertex order."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from toolkit.errors import UnderclothError
from toolkit.io_atomic import atomic_path
from toolkit.scan.ply import triangulate_polygons


def _floats(path, rows: list[bytes], what: str) -> np.ndarray:
    """Parse rows of numbers after the keyword into a 2-D float array (rows may differ in length)."""
    if not rows:
        return np.zeros((0, 3))
    first = len(rows[0].split())
    try:
        flat = np.array(b" ".join(rows).split(), dtype=np.float64)
        if flat.size == first * len(rows):
            return flat.reshape(len(rows), first)
        width = min(len(r.split()) for r in rows)
        return np.array([r.split()[:width] for r in rows], dtype=np.float64)
    except ValueError as exc:
        raise UnderclothError(f"{path}: an OBJ '{what}' line holds a value that is not a number") from exc


def _face_indices(path, rows: list[bytes], n_vertices: int) -> np.ndarray:
    """Triangles (F, 3) from OBJ 'f' rows (1-based, negative = relative, 'v/vt/vn' tokens, polygons fanned)."""
    if not rows:
        return np.zeros((0, 3), np.int64)
    text = re.sub(rb"/\S*", b"", b"\n".join(rows))
    char = np.frombuffer(text, dtype=np.uint8)
    is_tok = ~np.isin(char, np.frombuffer(b" \t\r\n", dtype=np.uint8))
    starts = is_tok & ~np.concatenate([[False], is_tok[:-1]])
    line = np.cumsum(char == ord("\n"))
    lengths = np.bincount(line[starts], minlength=len(rows))
    try:
        flat = np.array(text.split(), dtype=np.int64)
    except (ValueError, OverflowError) as exc:
        raise UnderclothError(f"{path}: an OBJ 'f' line holds an index that is not an integer") from exc
    flat = np.where(flat < 0, flat + n_vertices, flat - 1)
    if flat.size and (flat.min() < 0 or flat.max() >= n_vertices):
        raise UnderclothError(f"{path}: OBJ faces refer to vertices that do not exist; the file is damaged")
    return triangulate_polygons(lengths, flat)


def read_obj(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Read an OBJ file: vertices (N, 3), triangles (F, 3), per-vertex colours (N, 3) or None
    (from 'v x y z r g b' lines) and per-vertex normals (N, 3) or None (only when there is one
    'vn' per 'v'). Vertex order is the file's."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise UnderclothError(f"{path}: cannot read the file ({exc.strerror})") from exc
    if not raw.strip():
        raise UnderclothError(f"{path}: the file is empty; re-export the scan")
    groups: dict[bytes, list[bytes]] = {b"v": [], b"vn": [], b"f": []}
    for line in raw.splitlines():
        key, _, rest = line.strip().partition(b" ")
        if key in groups:
            groups[key].append(rest)
    v = _floats(path, groups[b"v"], "v")
    if len(v) == 0:
        raise UnderclothError(f"{path}: the OBJ file has no vertices ('v' lines)")
    if v.shape[1] < 3:
        raise UnderclothError(f"{path}: OBJ 'v' lines need three coordinates")
    colors = v[:, 3:6] if v.shape[1] >= 6 else None
    if colors is not None and not ((colors >= 0) & (colors <= 255)).all():
        raise UnderclothError(f"{path}: OBJ vertex colours must lie in 0..1 (or 0..255); the file is damaged")
    vn = _floats(path, groups[b"vn"], "vn")
    normals = vn[:, :3] if len(vn) == len(v) and vn.shape[1] >= 3 else None
    faces = _face_indices(path, groups[b"f"], len(v))
    return v[:, :3].copy(), faces, colors, normals


def write_obj(path: str | Path, V, F=None, colors=None) -> None:
    """Write vertices V (N, 3), optional triangles F (F, 3) and colours (N, 3) in [0, 1] as OBJ, atomically."""
    V = np.asarray(V, dtype=np.float64)
    cols = V if colors is None else np.column_stack([V, np.asarray(colors, dtype=np.float64)])
    with atomic_path(path) as tmp, open(tmp, "w") as fh:
        np.savetxt(fh, cols, fmt="v" + " %.17g" * cols.shape[1])
        if F is not None:
            np.savetxt(fh, np.asarray(F, dtype=np.int64).reshape(-1, 3) + 1, fmt="f %d %d %d")
