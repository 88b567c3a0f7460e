"""PLY reading and writing: ascii and binary (both byte orders), meshes and point clouds.

Fixed-size records (vertices; triangle faces whose count lists are all 3) are
read with one `np.frombuffer` over a structured dtype. Other layouts (polygons,
mixed list lengths, extra list properties) go through a general path.

A file that does not hold what its header declares is refused (UnderclothError naming the file):
short data, data left over after the last element (other than whitespace or NUL padding), ascii
values outside their declared integer type (a colour of 300 in a uchar), non-integer or negative
list lengths, face index types too small for the vertex count, and index lists in an element not
named 'face' (which would otherwise turn a mesh into a point cloud).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from toolkit.errors import UnderclothError
from toolkit.io_atomic import atomic_path

PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
FACE_LIST_NAMES = ("vertex_indices", "vertex_index")
MAX_HEADER_BYTES = 1 << 20


@dataclass
class PlyProperty:
    """One property of an element: scalar (`count_type` None) or list."""

    name: str
    dtype: str
    count_type: str | None = None


@dataclass
class PlyElement:
    """One element declared in the header (name, record count, properties)."""

    name: str
    count: int
    properties: list[PlyProperty] = field(default_factory=list)


@dataclass
class PlyData:
    """The parts of a PLY file the project uses.

    vertex: dict property name -> (N,) array in the file's type;
    faces: (F, 3) int64 triangles (polygons fan-triangulated) or None when the
    file has no face element.
    """

    vertex: dict[str, np.ndarray]
    faces: np.ndarray | None
    n_vertices: int


def _fail(path, problem: str):
    raise UnderclothError(f"{path}: {problem}")


def _parse_header(path, raw: bytes) -> tuple[str, list[PlyElement], int]:
    """Return (format, elements, byte offset of the body) from the start of a PLY file."""
    if not raw:
        _fail(path, "the file is empty; re-export the scan")
    if not raw.startswith(b"ply"):
        _fail(path, "not a PLY file (it does not start with 'ply')")
    end = raw.find(b"end_header", 0, MAX_HEADER_BYTES)
    if end < 0:
        _fail(path, "PLY header has no 'end_header' line: the file is truncated or not a PLY file")
    nl = raw.find(b"\n", end)
    body = len(raw) if nl < 0 else nl + 1
    lines = raw[:end].decode("ascii", errors="replace").splitlines()
    fmt = None
    elements: list[PlyElement] = []
    for line in lines[1:]:
        tok = line.split()
        if not tok or tok[0] in ("comment", "obj_info"):
            continue
        if tok[0] == "format" and len(tok) >= 2:
            fmt = tok[1]
        elif tok[0] == "element" and len(tok) == 3 and tok[2].isdigit():
            elements.append(PlyElement(tok[1], int(tok[2])))
        elif tok[0] == "property" and elements and len(tok) == 3 and tok[1] in PLY_TYPES:
            elements[-1].properties.append(PlyProperty(tok[2], PLY_TYPES[tok[1]]))
        elif (tok[0] == "property" and elements and len(tok) == 5 and tok[1] == "list"
              and tok[2] in PLY_TYPES and tok[3] in PLY_TYPES):
            if PLY_TYPES[tok[2]][0] == "f":
                _fail(path, f"PLY list property '{tok[4]}' has a {tok[2]} length; lengths must be integers")
            elements[-1].properties.append(PlyProperty(tok[4], PLY_TYPES[tok[3]], PLY_TYPES[tok[2]]))
        else:
            _fail(path, f"unreadable PLY header line {line!r}")
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        _fail(path, f"unknown PLY format {fmt!r} (expected ascii, binary_little_endian or binary_big_endian)")
    return fmt, elements, body


def _check_elements(path, elements: list[PlyElement]) -> tuple[PlyElement, PlyElement | None]:
    """Find the vertex and face elements and check their property types."""
    by_name = {e.name: e for e in elements}
    vertex = by_name.get("vertex")
    if vertex is None or vertex.count == 0:
        _fail(path, "the PLY file has no vertices")
    names = {p.name: p for p in vertex.properties}
    for axis in "xyz":
        if axis not in names:
            _fail(path, f"PLY vertex element has no '{axis}' property")
    for element in elements:
        seen = [p.name for p in element.properties]
        if len(set(seen)) != len(seen):
            _fail(path, f"PLY element '{element.name}' declares a property twice")
    for p in vertex.properties:
        if p.count_type is not None:
            _fail(path, f"PLY vertex property '{p.name}' is a list; vertex properties must be scalars")
    for element in elements:
        if element.name != "face" and any(p.name in FACE_LIST_NAMES for p in element.properties):
            _fail(path, f"PLY element '{element.name}' lists vertex indices, but only an element named 'face' "
                        "is read as faces; rename it 'face' or re-export the scan")
    face = by_name.get("face")
    if face is not None:
        lists = [p for p in face.properties if p.name in FACE_LIST_NAMES]
        if not lists:
            _fail(path, "PLY face element has no 'vertex_indices' property")
        if lists[0].count_type is None or lists[0].dtype[0] == "f":
            _fail(path, "PLY face property 'vertex_indices' must be a list of integers")
        if np.iinfo(lists[0].dtype).max < vertex.count - 1:
            _fail(path, f"PLY face indices of type {_type_name(lists[0].dtype)} cannot address {vertex.count} "
                        "vertices; the header is damaged")
    return vertex, face


def _type_name(dtype: str) -> str:
    return next(name for name, code in PLY_TYPES.items() if code == dtype)


def _scalar_dtype(element: PlyElement, order: str) -> np.dtype:
    return np.dtype([(p.name, order + p.dtype) for p in element.properties])


def _fan(polys: np.ndarray) -> np.ndarray:
    """Fan-triangulate (F, k) polygons into (F (k - 2), 3) triangles."""
    k = polys.shape[1]
    if k == 3:
        return polys
    if k < 3:
        return np.zeros((0, 3), dtype=polys.dtype)
    tri = [np.stack([polys[:, 0], polys[:, i], polys[:, i + 1]], axis=1) for i in range(1, k - 1)]
    return np.stack(tri, axis=1).reshape(-1, 3)


def triangulate_polygons(lengths: np.ndarray, flat: np.ndarray) -> np.ndarray:
    """Fan-triangulate polygons given their lengths (F,) and concatenated indices, keeping polygon order."""
    lengths = np.asarray(lengths, dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
    n_tri = np.maximum(lengths - 2, 0)
    poly = np.repeat(np.arange(len(lengths)), n_tri)
    fan = np.arange(len(poly)) - np.repeat(np.cumsum(n_tri) - n_tri, n_tri) + 1
    base = starts[poly]
    return np.column_stack([flat[base], flat[base + fan], flat[base + fan + 1]]).astype(np.int64)


def _binary_length(path, buf: bytes, dtype: np.dtype, offset: int, element: PlyElement) -> int:
    """The list length stored at `offset`; the file ending there or a negative length is an error."""
    if offset + dtype.itemsize > len(buf):
        _fail(path, f"the PLY file is truncated (it ends inside element '{element.name}'); re-export or "
                    "re-copy the scan")
    k = int(np.frombuffer(buf, dtype, 1, offset)[0])
    if k < 0:
        _fail(path, f"PLY element '{element.name}' has a list of negative length {k}; the file is damaged")
    return k


def _read_binary_list_element(path, buf: bytes, offset: int, element: PlyElement, order: str):
    """Read an element with list properties; return ({name: array or (lengths, flat)}, bytes used)."""
    props = element.properties
    n = element.count
    if n == 0:
        return {}, 0
    if props[0].count_type is not None:
        k = _binary_length(path, buf, np.dtype(order + props[0].count_type), offset, element)
        fields = []
        for p in props:
            if p.count_type is None:
                fields.append((p.name, order + p.dtype))
            else:
                fields.append((p.name + "#n", order + p.count_type))
                fields.append((p.name, order + p.dtype, (k,)))
        dt = np.dtype(fields)
        if offset + dt.itemsize * n <= len(buf):
            rec = np.frombuffer(buf, dt, n, offset)
            if all((rec[p.name + "#n"] == k).all() for p in props if p.count_type is not None):
                out = {p.name: (np.full(n, k), rec[p.name].reshape(n, -1)) if p.count_type else rec[p.name]
                       for p in props}
                return out, dt.itemsize * n
    return _read_binary_list_general(path, buf, offset, element, order)


def _read_binary_list_general(path, buf: bytes, offset: int, element: PlyElement, order: str):
    """Record-by-record reader for list elements of varying length (odd files only)."""
    start = offset
    values = {p.name: [] for p in element.properties}
    lengths = {p.name: [] for p in element.properties if p.count_type}
    scalars = {p.name: np.dtype(order + p.dtype) for p in element.properties}
    counts = {p.name: np.dtype(order + p.count_type) for p in element.properties if p.count_type}
    try:
        for _ in range(element.count):
            for p in element.properties:
                if p.count_type is None:
                    values[p.name].append(np.frombuffer(buf, scalars[p.name], 1, offset)[0])
                    offset += scalars[p.name].itemsize
                else:
                    k = _binary_length(path, buf, counts[p.name], offset, element)
                    offset += counts[p.name].itemsize
                    values[p.name].append(np.frombuffer(buf, scalars[p.name], k, offset))
                    lengths[p.name].append(k)
                    offset += k * scalars[p.name].itemsize
    except ValueError:
        _fail(path, f"the PLY file is truncated (it ends inside element '{element.name}')")
    out = {}
    for p in element.properties:
        if p.count_type is None:
            out[p.name] = np.asarray(values[p.name])
        else:
            flat = np.concatenate(values[p.name]) if values[p.name] else np.zeros(0)
            out[p.name] = (np.asarray(lengths[p.name]), flat)
    return out, offset - start


def _read_binary(path, buf: bytes, body: int, fmt: str, elements: list[PlyElement]) -> dict:
    """Read every element of a binary PLY body; return {element name: {property: values}}."""
    order = "<" if fmt == "binary_little_endian" else ">"
    offset = body
    data = {}
    for element in elements:
        if all(p.count_type is None for p in element.properties):
            dt = _scalar_dtype(element, order)
            need = dt.itemsize * element.count
            if offset + need > len(buf):
                _fail(path, f"the PLY file is truncated: element '{element.name}' needs {need} bytes, "
                            f"{max(len(buf) - offset, 0)} are left; re-export or re-copy the scan")
            rec = np.frombuffer(buf, dt, element.count, offset)
            data[element.name] = {p.name: rec[p.name] for p in element.properties}
            offset += need
        else:
            data[element.name], used = _read_binary_list_element(path, buf, offset, element, order)
            offset += used
    if buf[offset:].strip(b" \t\r\n\x00"):
        _fail(path, f"{len(buf) - offset} bytes follow the last element: the header's counts do not match "
                    "the data; the file is damaged")
    return data


def _read_ascii(path, buf: bytes, body: int, elements: list[PlyElement]) -> dict:
    """Read every element of an ascii PLY body; return {element name: {property: values}}."""
    lines = buf[body:].split(b"\n")
    row = 0
    data = {}
    for element in elements:
        chunk = lines[row:row + element.count]
        row += element.count
        if len(chunk) < element.count or (chunk and not chunk[-1].strip()):
            _fail(path, f"the PLY file is truncated: element '{element.name}' has fewer than "
                        f"{element.count} lines; re-export or re-copy the scan")
        if element.count == 0:
            data[element.name] = {}
            continue
        if all(p.count_type is None for p in element.properties):
            table = _ascii_table(path, chunk, len(element.properties), element.name)
            data[element.name] = {p.name: _typed(path, table[:, i], p.dtype, element.name, p.name)
                                  for i, p in enumerate(element.properties)}
        else:
            data[element.name] = _ascii_list_element(path, chunk, element)
    extra = sum(1 for ln in lines[row:] if ln.strip())
    if extra:
        _fail(path, f"{extra} lines follow the last element: the header's counts do not match the data; "
                    "the file is damaged")
    return data


def _typed(path, values: np.ndarray, dtype: str, element: str, prop: str) -> np.ndarray:
    """ascii values (float64) as the declared type; for integer types each must be whole and in range."""
    if dtype[0] in "iu":
        info = np.iinfo(dtype)
        with np.errstate(invalid="ignore"):
            bad = ~((values == np.round(values)) & (values >= info.min) & (values <= info.max))
        if bad.any():
            _fail(path, f"PLY element '{element}' property '{prop}' holds {values[bad][0]:g}, which is not a "
                        f"{_type_name(dtype)} ({info.min}..{info.max}); the file is damaged")
    return values.astype(dtype)


def _ascii_table(path, chunk: list[bytes], width: int, name: str) -> np.ndarray:
    """Parse equally long ascii rows into a (rows, width) float64 array."""
    try:
        flat = np.array(b" ".join(chunk).split(), dtype=np.float64)
    except ValueError:
        _fail(path, f"PLY element '{name}' holds a value that is not a number")
    if flat.size != width * len(chunk):
        _fail(path, f"PLY element '{name}': rows do not have {width} values each; the file is damaged")
    return flat.reshape(len(chunk), width)


def _ascii_list_element(path, chunk: list[bytes], element: PlyElement) -> dict:
    """Parse ascii rows of an element with list properties (one table when all rows match the first)."""
    props = element.properties
    first = chunk[0].split()
    if props[0].count_type is not None and first:
        try:
            flat = np.array(b" ".join(chunk).split(), dtype=np.float64)
        except ValueError:
            _fail(path, f"PLY element '{element.name}' holds a value that is not a number")
        if flat.size == len(first) * len(chunk):
            table = flat.reshape(len(chunk), len(first))
            out, col = {}, 0
            for p in props:
                if p.count_type is None:
                    out[p.name] = _typed(path, table[:, col], p.dtype, element.name, p.name)
                    col += 1
                    continue
                if col >= table.shape[1] or not (table[:, col] == table[0, col]).all():
                    break
                k = _ascii_length(path, table[0, col], p.count_type, element.name)
                indices = _typed(path, table[:, col + 1:col + 1 + k], p.dtype, element.name, p.name)
                out[p.name] = (np.full(len(table), k), indices)
                col += 1 + k
            else:
                if col == table.shape[1]:
                    return out
    return _ascii_list_general(path, chunk, element)


def _ascii_length(path, value: float, count_type: str, element: str) -> int:
    """A list length read as text: a whole, non-negative number of the declared type."""
    k = _typed(path, np.array([value]), count_type, element, "list length")[0]
    if k < 0:
        _fail(path, f"PLY element '{element}' has a list of negative length {k}; the file is damaged")
    return int(k)


def _ascii_list_general(path, chunk: list[bytes], element: PlyElement) -> dict:
    """Row-by-row parser for ascii list elements of varying length (odd files only)."""
    props = element.properties
    out = {p.name: [] for p in props}
    lens = {p.name: [] for p in props}
    try:
        for ln in chunk:
            tok = ln.split()
            col = 0
            for p in props:
                if p.count_type is None:
                    out[p.name].append(float(tok[col]))
                    col += 1
                else:
                    k = _ascii_length(path, float(tok[col]), p.count_type, element.name)
                    if col + 1 + k > len(tok):
                        raise IndexError
                    out[p.name].extend(float(t) for t in tok[col + 1:col + 1 + k])
                    lens[p.name].append(k)
                    col += 1 + k
    except (IndexError, ValueError):
        _fail(path, f"PLY element '{element.name}' has a short or non-numeric row; the file is damaged")
    return {p.name: ((np.asarray(lens[p.name], dtype=np.int64),
                      _typed(path, np.asarray(out[p.name], dtype=np.float64), p.dtype, element.name, p.name))
                     if p.count_type else _typed(path, np.asarray(out[p.name]), p.dtype, element.name, p.name))
            for p in props}


def read_ply(path: str | Path) -> PlyData:
    """Read a PLY file's vertex properties and triangulated faces, values as stored."""
    path = Path(path)
    try:
        buf = path.read_bytes()
    except OSError as exc:
        raise UnderclothError(f"{path}: cannot read the file ({exc.strerror})") from exc
    fmt, elements, body = _parse_header(path, buf)
    vertex, face = _check_elements(path, elements)
    try:
        data = (_read_ascii(path, buf, body, elements) if fmt == "ascii"
                else _read_binary(path, buf, body, fmt, elements))
    except (ValueError, IndexError, TypeError, OverflowError, MemoryError) as exc:  # none known; a safety net
        raise UnderclothError(f"{path}: damaged PLY file ({type(exc).__name__}: {exc}); re-export or re-copy "
                              "the scan") from exc
    faces = None
    if face is not None:
        name = next(p.name for p in face.properties if p.name in FACE_LIST_NAMES)
        lists = data["face"].get(name)
        if lists is None:
            faces = np.zeros((0, 3), np.int64)
        else:
            lengths, idx = lists
            idx = np.asarray(idx, dtype=np.int64)
            faces = _fan(idx) if idx.ndim == 2 else triangulate_polygons(np.asarray(lengths), idx)
        if faces.size and (faces.min() < 0 or faces.max() >= vertex.count):
            _fail(path, f"PLY faces refer to vertices outside 0..{vertex.count - 1}; the file is damaged")
    return PlyData(vertex=data["vertex"], faces=faces, n_vertices=vertex.count)


def write_ply(path: str | Path, points, faces=None, colors=None, normals=None, binary: bool = True) -> None:
    """Write a point cloud or triangle mesh as PLY, atomically.

    points (P, 3) written as given (float32 stays `float`, anything else is
    written as `double`); faces (F, 3) int or None; colors (P, 3) floats in
    [0, 1] or uint8, written as uint8; normals (P, 3) or None.
    """
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must be (P, 3), got {points.shape}")
    ftype = "f4" if points.dtype == np.float32 else "f8"
    fields = [("x", ftype), ("y", ftype), ("z", ftype)]
    if normals is not None:
        fields += [("nx", ftype), ("ny", ftype), ("nz", ftype)]
    if colors is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    rec = np.empty(len(points), dtype=np.dtype([(n, "<" + t) for n, t in fields]))
    rec["x"], rec["y"], rec["z"] = points.T
    if normals is not None:
        normals = np.asarray(normals)
        rec["nx"], rec["ny"], rec["nz"] = normals.T
    if colors is not None:
        colors = np.asarray(colors)
        if colors.dtype != np.uint8:
            colors = np.clip(np.rint(colors * 255.0), 0, 255).astype(np.uint8)
        rec["red"], rec["green"], rec["blue"] = colors.T
    names = {"f4": "float", "f8": "double", "u1": "uchar"}
    header = ["ply", f"format {'binary_little_endian' if binary else 'ascii'} 1.0",
              f"element vertex {len(points)}"]
    header += [f"property {names[t]} {n}" for n, t in fields]
    if faces is not None:
        faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
        header += [f"element face {len(faces)}", "property list uchar int vertex_indices"]
    header.append("end_header")
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(("\n".join(header) + "\n").encode("ascii"))
        if binary:
            fh.write(rec.tobytes())
            if faces is not None:
                frec = np.empty(len(faces), dtype=[("n", "u1"), ("idx", "<i4", (3,))])
                frec["n"] = 3
                frec["idx"] = faces
                fh.write(frec.tobytes())
        else:
            fmts = ["%.9g" if t == "f4" else ("%.17g" if t == "f8" else "%d") for _, t in fields]
            cols = np.column_stack([rec[n].astype(np.float64) for n, _ in fields])
            np.savetxt(fh, cols, fmt=fmts)
            if faces is not None:
                np.savetxt(fh, np.column_stack([np.full(len(faces), 3), faces]), fmt="%d")
