"""Damaged scan files whose header and data disagree: each is refused with an UnderclothError naming the
file (none reads as something else, e.g. a mesh as a point cloud or a colour of 300 as 44)."""

import numpy as np
import pytest

from toolkit.errors import UnderclothError
from toolkit.scan import read_obj, read_ply, read_scan, write_ply

HEAD = b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
FACE = b"element face 1\nproperty list uchar int vertex_indices\n"
VERTS = b"0 0 0\n1 0 0\n0 1 0\n"


def _refused(tmp_path, name, blob, message):
    path = tmp_path / name
    path.write_bytes(blob)
    reader = read_obj if name.endswith(".obj") else read_ply
    with pytest.raises(UnderclothError, match=message) as info:
        reader(path)
    assert str(path) in str(info.value)


@pytest.mark.parametrize("name, blob, message", [
    ("nan_count.ply", HEAD + FACE + b"end_header\n" + VERTS + b"nan 0 1 2\n", "list length"),
    ("negative_count.ply", HEAD + FACE + b"end_header\n" + VERTS + b"-1 0 1 2\n", "list length"),
    ("half_count.ply", HEAD + FACE + b"end_header\n" + VERTS + b"2.5 0 1 2\n", "list length"),
    ("huge_count.ply", HEAD + FACE + b"end_header\n" + VERTS + b"99999999999 0 1 2\n", "list length"),
    ("float_count.ply", HEAD + b"element face 1\nproperty list float int vertex_indices\nend_header\n" + VERTS
     + b"3 0 1 2\n", "lengths must be integers"),
    ("colour_300.ply", b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n"
     b"property float z\nproperty uchar red\nend_header\n0 0 0 300\n", "holds 300.*uchar"),
    ("renamed_face.ply", HEAD + FACE.replace(b"face", b"fbce") + b"end_header\n" + VERTS + b"3 0 1 2\n",
     "element 'fbce' lists vertex indices"),
    ("trailing_lines.ply", HEAD + FACE + b"end_header\n" + VERTS + b"3 0 1 2\n3 0 1 2\n", "1 lines follow"),
    ("uchar_indices.ply", b"ply\nformat ascii 1.0\nelement vertex 300\nproperty float x\nproperty float y\n"
     b"property float z\nelement face 1\nproperty list uchar uchar vertex_indices\nend_header\n"
     + b"0 0 0\n" * 300 + b"3 0 1 2\n", "uchar cannot address 300 vertices"),
    ("huge_index.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 99999999999999999999\n", "not an integer"),
    ("colour_300.obj", b"v 0 0 0 300 0 0\nv 1 0 0 0 0 0\nv 0 1 0 0 0 0\n", "colours must lie"),
])
def test_damaged_text_files(tmp_path, name, blob, message):
    _refused(tmp_path, name, blob, message)


def test_damaged_binary_files(tmp_path):
    rng = np.random.default_rng(0)
    V, F = rng.normal(size=(300, 3)), rng.integers(0, 300, size=(40, 3))
    path = tmp_path / "mesh.ply"
    write_ply(path, V, F)
    blob = path.read_bytes()
    start = len(blob) - 13 * len(F)  # where the face list starts
    _refused(tmp_path, "cut_at_faces.ply", blob[:start], "truncated")
    _refused(tmp_path, "trailing.ply", blob + b"\x01\x02\x03", "3 bytes follow the last element")
    negative = bytearray(blob.replace(b"list uchar int", b"list char int"))
    negative[len(negative) - 13 * len(F)] = 0xFF  # the first face's length: -1 as a char
    _refused(tmp_path, "negative.ply", bytes(negative), "negative length")
    padded = tmp_path / "padded.ply"
    padded.write_bytes(blob + b"\n\x00")
    assert np.array_equal(read_ply(padded).faces, F)


def test_float_colours_out_of_range(tmp_path):
    path = tmp_path / "float_colours.ply"
    path.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
                     b"property float z\nproperty float red\nproperty float green\nproperty float blue\n"
                     b"end_header\n0 0 0 0.5 0.5 nan\n0 1.7 0 0.5 0.5 0.5\n0.3 0 0 0.5 0.5 0.5\n")
    with pytest.raises(UnderclothError, match="float_colours.ply.*colours"):
        read_scan(path, units="m")
