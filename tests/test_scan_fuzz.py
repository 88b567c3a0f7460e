"""Fuzz the scan readers: seeded mutations (byte flips, truncations, inserted and deleted bytes,
header and line edits) of small valid PLY and OBJ files. Reading one gives a scan or an
UnderclothError naming the file; any other exception fails."""

import numpy as np
import pytest

from toolkit.errors import UnderclothError
from toolkit.scan import read_scan, write_obj, write_ply

CASES_PER_FILE = 60
PLY_EDITS = [b"nan", b"-1", b"99999999999", b"0", b"3.5", b"1e3", b"uchar", b"char", b"float", b"double",
             b"faces", b"vertices", b"list uchar uchar", b"list int int", b"list float int", b"ascii",
             b"binary_big_endian", b"binary_little_endian", b"property", b"element", b"", b"x", b"red"]
OBJ_EDITS = [b"nan", b"inf", b"-inf", b"1e308", b"-0", b"abc", b"99999999999", b"-99999999999", b"0", b"1//2",
             b"1/2/3", b"f", b"v", b"vn", b"", b"1e-320", b"300", b"-1"]


def _body(n_lat=20, n_lon=22):
    """A small closed ellipsoid mesh of a person's size (metres): (V (N, 3), F (F, 3))."""
    lat = np.linspace(0, np.pi, n_lat + 1)[1:-1]
    lon = np.linspace(0, 2 * np.pi, n_lon, endpoint=False)
    la, lo = np.meshgrid(lat, lon, indexing="ij")
    ring = np.stack([np.sin(la) * np.cos(lo), np.cos(la), np.sin(la) * np.sin(lo)], -1).reshape(-1, 3)
    V = np.vstack([[0, 1, 0], ring, [0, -1, 0]]) * (0.2, 0.85, 0.15)
    idx = 1 + np.arange((n_lat - 1) * n_lon).reshape(n_lat - 1, n_lon)
    nxt = np.roll(idx, -1, axis=1)
    F = np.vstack([np.column_stack([np.zeros(n_lon, int), nxt[0], idx[0]]),
                   np.stack([idx[:-1], nxt[:-1], nxt[1:]], -1).reshape(-1, 3),
                   np.stack([idx[:-1], nxt[1:], idx[1:]], -1).reshape(-1, 3),
                   np.column_stack([np.full(n_lon, len(V) - 1), idx[-1], nxt[-1]])])
    return V, F


def _valid_files(folder):
    """Small valid scans: binary/ascii PLY meshes and point clouds, a quad PLY, OBJ meshes;
    {name: (bytes, byte offsets where the body and each element after the first start)}."""
    V, F = _body()
    rng = np.random.default_rng(0)
    C = rng.integers(0, 256, size=(len(V), 3)).astype(np.uint8)
    out = {}
    write_ply(folder / "mesh_bin.ply", V * 1000, F, colors=C, normals=V)
    write_ply(folder / "mesh_ascii.ply", V, F, colors=C, binary=False)
    write_ply(folder / "cloud_bin.ply", V.astype(np.float32), colors=C)
    write_ply(folder / "cloud_ascii.ply", V, normals=V, binary=False)
    write_obj(folder / "mesh.obj", V, F, colors=C / 255.0)
    for path in sorted(folder.iterdir()):
        out[path.name] = path.read_bytes()
        path.unlink()
    quads = (f"ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n"
             f"element face 2\nproperty list uchar int vertex_indices\nend_header\n"
             f"0 0 0\n0.3 0 0\n0.3 1.7 0\n0 1.7 0.1\n4 0 1 2 3\n3 0 2 3\n").encode()
    out["quads.ply"] = quads
    obj_slash = b"".join(b"v %r %r %r\nvn 0 1 0\n" % tuple(map(float, v)) for v in V * 1000) + b"".join(
        b"f %d/1/%d %d//%d -%d\n" % (a + 1, a + 1, b + 1, b + 1, len(V) - c) for a, b, c in F)
    out["slashes.obj"] = obj_slash
    return {name: (blob, _boundaries(blob, len(V))) for name, blob in out.items()}


def _boundaries(blob: bytes, n_vertices: int) -> list[int]:
    """Where the body starts and where the element after the vertices starts (ascii: a line count)."""
    body = blob.find(b"end_header\n") + len(b"end_header\n")
    if body < len(b"end_header\n"):
        return [0]
    if b"binary" in blob[:body]:
        head = blob[:body]
        per_vertex = head.count(b"property float ") * 4 + head.count(b"property double ") * 8 \
            + head.count(b"property uchar ")
        return [body, body + n_vertices * per_vertex]
    lines = blob[body:].split(b"\n")
    return [body, body + sum(len(ln) + 1 for ln in lines[:n_vertices])]


def _edit_token(rng, blob, edits, header_only):
    """Replace one whitespace-separated token (of the header, for PLY) by one of `edits`."""
    end = blob.find(b"end_header") if header_only else len(blob)
    head = blob[:end] if end > 0 else blob
    starts = [i for i in range(len(head)) if head[i:i + 1].strip() and (i == 0 or not head[i - 1:i].strip())]
    i = starts[rng.integers(len(starts))]
    j = i
    while j < len(head) and head[j:j + 1].strip():
        j += 1
    return blob[:i] + edits[rng.integers(len(edits))] + blob[j:]


def mutate(rng, blob: bytes, name: str, boundaries: list[int]) -> bytes:
    """One seeded mutation of a valid file."""
    kind = rng.integers(9)
    n = len(blob)
    if kind == 0:  # flip a few bytes
        b = bytearray(blob)
        for i in rng.integers(0, n, size=rng.integers(1, 5)):
            b[i] = rng.integers(256)
        return bytes(b)
    if kind == 1:  # truncate
        return blob[:rng.integers(n)]
    if kind == 2:  # delete a run of bytes
        i = rng.integers(n)
        return blob[:i] + blob[i + rng.integers(1, 16):]
    if kind == 3:  # insert random bytes
        i = rng.integers(n)
        return blob[:i] + rng.integers(0, 256, size=rng.integers(1, 16)).astype(np.uint8).tobytes() + blob[i:]
    if kind == 4:  # trailing bytes after the last element
        return blob + rng.choice([b"\n", b"0 0 0\n", b"\x00" * 7, b"3 0 1 2\n"])
    if kind == 5:  # truncate at or next to where an element starts
        return blob[:max(0, rng.choice(boundaries) + rng.integers(-2, 3))]
    if kind == 6 and b"binary" in blob[:boundaries[0]]:  # an extreme value over a binary vertex's field
        i = rng.integers(boundaries[0], max(boundaries[-1] - 8, boundaries[0] + 1))
        value = np.array(rng.choice([np.nan, np.inf, -np.inf, 1e20, -1e15, 3e38, 1e-40]), "<f4").tobytes()
        return blob[:i] + value + blob[i + 4:]
    if kind == 7:  # a body token (ascii) or any token edited
        edits = OBJ_EDITS if name.endswith(".obj") else PLY_EDITS[:6] + OBJ_EDITS
        return _edit_token(rng, blob, edits, header_only=False)
    edits = PLY_EDITS if name.endswith(".ply") else OBJ_EDITS
    return _edit_token(rng, blob, edits, header_only=name.endswith(".ply"))


def outcome(path) -> str:
    """'ok', 'UnderclothError' or the name of any other exception reading `path` as a scan."""
    try:
        read_scan(path)
    except UnderclothError as exc:
        if path.name not in str(exc):
            return "UnderclothError without the file name"
        return "UnderclothError"
    except Exception as exc:  # the outcome being measured
        return f"{type(exc).__name__}: {str(exc)[:80]}"
    return "ok"


def run_fuzz(folder, cases_per_file: int = CASES_PER_FILE, seed: int = 0) -> dict[str, list[str]]:
    """{outcome: [case names]} over `cases_per_file` mutations of each valid file."""
    results: dict[str, list[str]] = {}
    for name, (blob, boundaries) in _valid_files(folder).items():
        rng = np.random.default_rng([seed, len(name), sum(name.encode())])
        for case in range(cases_per_file):
            path = folder / f"case{case:04d}_{name}"
            path.write_bytes(mutate(rng, blob, name, boundaries))
            results.setdefault(outcome(path), []).append(path.name)
            path.unlink()
    return results


@pytest.mark.filterwarnings("ignore")
def test_mutated_scans_read_or_fail_clearly(tmp_path):
    results = run_fuzz(tmp_path)
    assert sum(map(len, results.values())) == 7 * CASES_PER_FILE
    assert len(results.get("ok", [])) > 0 and len(results.get("UnderclothError", [])) > 0
    bad = {k: v[:3] for k, v in results.items() if k not in ("ok", "UnderclothError")}
    assert not bad, bad
