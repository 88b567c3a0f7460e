"""Scan reading and writing: PLY (ascii, both byte orders, meshes, point clouds, polygons), OBJ, bad files."""

import numpy as np
import pytest

from toolkit.errors import UnderclothError
from toolkit.scan import read_mesh, read_obj, read_ply, read_scan, write_obj, write_ply


def test_ellipsoid_fixture_is_outward(ellipsoid):
    V, F = ellipsoid()
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    assert (np.einsum("ij,ij->i", n, V[F].mean(axis=1)) > 0).all()


@pytest.mark.parametrize("binary", [True, False])
def test_ply_roundtrip_mesh_colours_normals(tmp_path, binary, ellipsoid):
    V, F = ellipsoid()
    rng = np.random.default_rng(0)
    C = rng.integers(0, 256, size=(len(V), 3)).astype(np.uint8)
    N = rng.normal(size=V.shape)
    path = tmp_path / "m.ply"
    write_ply(path, V * 1000, F, colors=C, normals=N, binary=binary)
    ply = read_ply(path)
    assert np.array_equal(ply.faces, F)
    assert np.allclose(np.column_stack([ply.vertex[a] for a in "xyz"]), V * 1000, rtol=0, atol=1e-9)
    assert np.array_equal(np.column_stack([ply.vertex[c] for c in ("red", "green", "blue")]), C)
    assert np.allclose(np.column_stack([ply.vertex[c] for c in ("nx", "ny", "nz")]), N)
    scan = read_scan(path, units="mm")
    assert np.allclose(scan.points, V, atol=1e-12)
    assert np.allclose(scan.colors * 255, C)
    assert scan.units == "mm" and scan.path == str(path)


def test_write_ply_float32_and_float_colours(tmp_path, ellipsoid):
    V, F = ellipsoid()
    path = tmp_path / "f.ply"
    write_ply(path, V.astype(np.float32), F, colors=np.full((len(V), 3), 0.5))
    head = path.read_bytes()[:300]
    assert b"property float x" in head and b"property uchar red" in head
    ply = read_ply(path)
    assert ply.vertex["x"].dtype == np.float32
    assert (ply.vertex["red"] == 128).all()


def test_big_endian_and_int_counts(tmp_path, ellipsoid):
    V, F = ellipsoid()
    header = ("ply\nformat binary_big_endian 1.0\ncomment hand made\nelement vertex %d\n"
              "property double x\nproperty double y\nproperty double z\n"
              "element face %d\nproperty list int int vertex_indices\nend_header\n" % (len(V), len(F)))
    frec = np.empty(len(F), dtype=[("n", ">i4"), ("i", ">i4", (3,))])
    frec["n"], frec["i"] = 3, F
    path = tmp_path / "be.ply"
    path.write_bytes(header.encode() + V.astype(">f8").tobytes() + frec.tobytes())
    Vr, Fr = read_mesh(path)
    assert np.array_equal(Vr, V) and np.array_equal(Fr, F)


def _quads_and_triangles():
    V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0]], float)
    polys = [[0, 1, 2, 3], [1, 4, 2]]
    return V, polys


@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian"])
def test_polygons_of_mixed_length_are_fanned(tmp_path, fmt):
    V, polys = _quads_and_triangles()
    header = ("ply\nformat %s 1.0\nelement vertex 5\nproperty float x\nproperty float y\nproperty float z\n"
              "element face 2\nproperty list uchar uint vertex_index\nproperty uchar flag\nend_header\n" % fmt)
    if fmt == "ascii":
        body = "".join(" ".join(map(str, v)) + "\n" for v in V)
        body += "".join(f"{len(p)} {' '.join(map(str, p))} 7\n" for p in polys)
        data = (header + body).encode()
    else:
        body = V.astype("<f4").tobytes()
        for p in polys:
            body += np.uint8(len(p)).tobytes() + np.asarray(p, "<u4").tobytes() + np.uint8(7).tobytes()
        data = header.encode() + body
    path = tmp_path / "poly.ply"
    path.write_bytes(data)
    _, F = read_mesh(path)
    assert sorted(map(tuple, F)) == sorted([(0, 1, 2), (0, 2, 3), (1, 4, 2)])


def test_two_index_faces_are_dropped(tmp_path):
    path = tmp_path / "edges.ply"
    path.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
                     b"property float z\nelement face 2\nproperty list uchar int vertex_indices\nend_header\n"
                     b"0 0 0\n1 0 0\n0 1 0\n2 0 1\n2 1 2\n")
    _, F = read_mesh(path, require_faces=False)
    assert F.shape == (0, 3)


def test_extra_element_after_faces(tmp_path, ellipsoid):
    V, F = ellipsoid(6, 8)
    path = tmp_path / "e.ply"
    write_ply(path, V, F)
    raw = path.read_bytes().replace(b"end_header\n", b"element edge 2\nproperty int vertex1\n"
                                    b"property int vertex2\nend_header\n")
    path.write_bytes(raw + np.array([0, 1, 1, 2], "<i4").tobytes())
    Vr, Fr = read_mesh(path)
    assert np.array_equal(Fr, F) and np.allclose(Vr, V)


def test_point_cloud_ply(tmp_path, ellipsoid):
    V, _ = ellipsoid()
    path = tmp_path / "pc.ply"
    write_ply(path, V)
    scan = read_scan(path)
    assert scan.faces is None and scan.units == "m"
    with pytest.raises(UnderclothError, match="no faces"):
        read_mesh(path)
    V2, F2 = read_mesh(path, require_faces=False)
    assert F2.shape == (0, 3) and np.allclose(V2, V)


def test_obj_keeps_vertex_order(tmp_path, ellipsoid):
    V, F = ellipsoid(8, 10)
    perm = np.random.default_rng(1).permutation(len(V))
    Vp = V[perm]
    Fp = np.argsort(perm)[F]
    path = tmp_path / "m.obj"
    write_obj(path, Vp, Fp)
    Vr, Fr = read_mesh(path)
    assert np.array_equal(Vr, Vp) and np.array_equal(Fr, Fp)


def test_obj_slashes_negative_indices_quads_colours(tmp_path):
    text = ("# comment\nv 0 0 0 1 0 0\nv 1 0 0 0 1 0\nv 1 1 0 0 0 1\nv 0 1 0 1 1 1\n"
            "vt 0 0\nvn 0 0 1\nvn 0 0 1\nvn 0 0 1\nvn 0 0 1\n"
            "f 1/1/1 2/1/2 3/1/3 4/1/4\nf -4//1 -2//3 -1//4\n")
    path = tmp_path / "q.obj"
    path.write_text(text)
    V, F, C, N = read_obj(path)
    assert F.tolist() == [[0, 1, 2], [0, 2, 3], [0, 2, 3]]
    assert np.allclose(C[1], [0, 1, 0]) and np.allclose(N, [0, 0, 1])


@pytest.mark.parametrize("content, message", [
    (b"", "empty"),
    (b"solid stl\n", "not a PLY"),
    (b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\n", "end_header"),
    (b"ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\nproperty float z\n"
     b"end_header\n", "no vertices"),
    (b"ply\nformat ascii 1.0\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n3 0 1 2\n",
     "no vertices"),
    (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty list uchar float x\nproperty float y\n"
     b"property float z\nend_header\n1 0 0 0\n", "is a list"),
    (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float y\nproperty float z\nend_header\n0 0\n",
     "no 'x'"),
    (b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
     b"element face 1\nproperty float vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n0\n", "list of integers"),
    (b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
     b"end_header\n0 0 0\n1 0 0\n", "truncated"),
    (b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\n"
     b"end_header\n0 0 0\n1 zero 0\n", "not a number"),
    (b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
     b"element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 9\n",
     "outside"),
    (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float x\nproperty float y\n"
     b"property float z\nend_header\n0 0 0 0\n", "twice"),
    (b"ply\nformat binary_middle_endian 1.0\nelement vertex 1\nproperty float x\nend_header\n", "format"),
    (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty quaternion x\nend_header\n", "header line"),
])
def test_bad_ply_files_name_the_file(tmp_path, content, message):
    path = tmp_path / "bad.ply"
    path.write_bytes(content)
    with pytest.raises(UnderclothError, match=message) as err:
        read_mesh(path, require_faces=False)
    assert str(path) in str(err.value)


def test_truncated_binary_ply(tmp_path, ellipsoid):
    V, F = ellipsoid()
    path = tmp_path / "t.ply"
    write_ply(path, V, F)
    full = path.read_bytes()
    for cut in (len(full) - 5, len(full) - 13 * len(F) - 10):
        path.write_bytes(full[:cut])
        with pytest.raises(UnderclothError, match="truncated") as err:
            read_mesh(path)
        assert str(path) in str(err.value)


def test_bad_obj_and_paths(tmp_path):
    empty = tmp_path / "e.obj"
    empty.write_text("")
    with pytest.raises(UnderclothError, match="empty"):
        read_mesh(empty)
    novert = tmp_path / "n.obj"
    novert.write_text("# nothing\nvt 0 0\n")
    with pytest.raises(UnderclothError, match="no vertices"):
        read_mesh(novert)
    badidx = tmp_path / "b.obj"
    badidx.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 7\n")
    with pytest.raises(UnderclothError, match="do not exist"):
        read_mesh(badidx)
    with pytest.raises(UnderclothError, match="no such file"):
        read_scan(tmp_path / "missing.ply")
    with pytest.raises(UnderclothError, match="directory"):
        (tmp_path / "dir.ply").mkdir()
        read_scan(tmp_path / "dir.ply")
    with pytest.raises(UnderclothError, match="unknown scan format"):
        read_scan(tmp_path / "x.stl")


def test_ascii_crlf_line_endings(tmp_path, ellipsoid):
    V, F = ellipsoid(5, 6)
    path = tmp_path / "a.ply"
    write_ply(path, V, F, binary=False)
    path.write_bytes(path.read_bytes().replace(b"\n", b"\r\n"))
    Vr, Fr = read_mesh(path)
    assert np.allclose(Vr, V) and np.array_equal(Fr, F)


@pytest.mark.parametrize("binary", [True, False])
def test_any_truncation_is_a_clear_error(tmp_path, binary, ellipsoid):
    V, F = ellipsoid(4, 5)
    path = tmp_path / "cut.ply"
    write_ply(path, V, F, colors=np.zeros((len(V), 3)), binary=binary)
    full = path.read_bytes()
    body = full.index(b"end_header") + len(b"end_header\n")
    for cut in list(range(0, body, 7)) + list(range(body, len(full) - 1, 5)):
        path.write_bytes(full[:cut])
        try:
            Vr, Fr = read_mesh(path, require_faces=False)
        except UnderclothError as err:
            assert str(path) in str(err)
        else:
            assert not binary and len(Vr) == len(V) and len(Fr) == len(F)
