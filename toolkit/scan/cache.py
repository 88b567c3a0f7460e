"""Cleaned scans kept beside the results, so the stages of a sequence read and clean each scan once.

A frame's cache file (`ResultsLayout.cleaned_scan`, an uncompressed .npz: reading it takes a small
fraction of reading and cleaning the scan) holds the cleaned `Scan` and the key it was made with: the
source file's size and modification time, the units, the cleaning settings and a hash of the code that
reads and cleans scans (toolkit/scan/*.py). Any change of one of them cleans the scan again.
"""

from __future__ import annotations

import hashlib
import json
import zipfile
from functools import lru_cache
from pathlib import Path

import numpy as np

from toolkit.io_atomic import write_npz
from toolkit.scan.clean import read_clean_scan
from toolkit.scan.io import Scan


@lru_cache(maxsize=1)
def _code_hash() -> str:
    """SHA-256 of the scan reading and cleaning code (every module of toolkit/scan)."""
    h = hashlib.sha256()
    for path in sorted(Path(__file__).resolve().parent.glob("*.py")):
        h.update(path.name.encode() + path.read_bytes())
    return h.hexdigest()


def cache_key(path: Path, units: str, settings: dict) -> str:
    """The key a cleaned scan is valid for: source size and mtime, units, cleaning settings, code hash."""
    st = path.stat()
    return json.dumps({"size": st.st_size, "mtime_ns": st.st_mtime_ns, "units": units, "settings": settings,
                       "code": _code_hash()}, sort_keys=True)


def _read(path: Path, cache: Path, units: str, key: str) -> Scan | None:
    """The cached scan of the scan file `path` in `units` when `cache` exists and holds `key`, else None."""
    try:
        with np.load(cache, allow_pickle=False) as z:
            if str(z["key"]) != key:
                return None
            d = {k: z[k] for k in z.files}
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
        return None
    return Scan(points=d["points"], faces=d["faces"] if d["faces"].size else None, normals=d["normals"],
                colors=d["colors"] if d["colors"].size else None, path=str(path), units=units,
                source_index=d["source_index"], source_points=int(d["source_points"]),
                cleaning=dict(zip(d["cleaning_names"].tolist(), map(int, d["cleaning_counts"]))))


def cached_clean_scan(path: str | Path, cache: str | Path, units: str, settings: dict) -> Scan:
    """`read_clean_scan(path, units, settings)`, read from `cache` when it was written for the same source
    file, units, settings and code, else cleaned and written there."""
    path, cache = Path(path), Path(cache)
    key = cache_key(path, units, settings)
    scan = _read(path, cache, units, key)
    if scan is None:
        scan = read_clean_scan(path, units, settings)[0]
        names = list(scan.cleaning)
        write_npz(cache, compressed=False, key=np.array(key), points=scan.points,
                  faces=np.zeros((0, 3), np.int64) if scan.faces is None else scan.faces, normals=scan.normals,
                  colors=np.zeros((0, 3)) if scan.colors is None else scan.colors,
                  source_index=scan.source_index, source_points=np.int64(scan.source_points),
                  cleaning_names=np.array(names, dtype=str),
                  cleaning_counts=np.array([scan.cleaning[k] for k in names], dtype=np.int64))
    return scan
