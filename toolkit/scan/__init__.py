"""Scans: PLY/OBJ reading and writing, units, outward normals, cleaning and downsampling.

`read_scan(path, units=None) -> Scan` (metres), `read_clean_scan(path, units, settings) -> (Scan, counts)`
(read and cleaned: far outliers, floor, turntable, debris removed, large scans sampled),
`read_mesh(path) -> (V, F)` (raw values, vertex order kept), `write_ply(path, points, faces, colors, normals)`.
"""

from toolkit.scan.clean import clean_scan, cleaning_settings, downsample, read_clean_scan
from toolkit.scan.io import Scan, check_units, infer_units, read_mesh, read_scan
from toolkit.scan.normals import estimate_point_normals, scan_normals
from toolkit.scan.obj import read_obj, write_obj
from toolkit.scan.ply import read_ply, write_ply

__all__ = ["Scan", "read_scan", "read_mesh", "write_ply", "read_ply", "read_obj", "write_obj",
           "clean_scan", "cleaning_settings", "read_clean_scan", "downsample", "infer_units", "check_units", "scan_normals", "estimate_point_normals"]
