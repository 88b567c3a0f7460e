"""Datasets in the project's layout (docs/data-layout.md): subjects, sequences, frames, lazy scans,
fps/units/kind, and ground truth when present.

    <root>/dataset.json                                   (optional for real BUFF)
    <root>/sequences/<subject>/<garment>_<action>/<garment>_<action>.<NNNNNN>.ply
    <root>/sequences/<subject>/<garment>_<action>/init_joints.npz          (optional)
    <root>/ground_truth/<subject>/<subject>_minimal.ply
    <root>/ground_truth/<subject>/<garment>_<action>/<garment>_<action>.<NNNNNN>.ply
    <root>/ground_truth/<subject>/<garment>_<action>/labels.<NNNNNN>.npy
    <root>/ground_truth/<subject>/<garment>_<action>/markers.npz

Everything returned is in metres (float64) except raw paths; `units` says what
the files hold.
"""

from __future__ import annotations

import json
import logging
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from toolkit.errors import UnderclothError, closest
from toolkit.fusion import sample_frames
from toolkit.scan import read_clean_scan, read_mesh, read_scan
from toolkit.scan.io import UNIT_SCALE, infer_units
from toolkit.specs import load_spec

log = logging.getLogger(__name__)

FRAME_RE = re.compile(r"^(?P<prefix>.+)\.(?P<frame>\d{6})\.(?P<ext>ply|obj)$", re.IGNORECASE)
DEFAULT_KIND = "buff"
GENDERS = ("female", "male", "neutral")
N_JOINTS = 24


def split_sequence_name(name: str) -> tuple[str, str]:
    """(garment, action) of a sequence folder name: the garment is the text before the first underscore."""
    garment, _, action = name.partition("_")
    return garment, action


def _frame_files(folder: Path, name: str) -> dict[int, Path]:
    """{frame number: file} of `<name>.<NNNNNN>.ply|obj` in folder (any prefix when none has `name`)."""
    found: dict[str, dict[int, Path]] = {}
    for p in folder.iterdir():
        m = FRAME_RE.match(p.name)
        if m and p.is_file():
            files = found.setdefault(m["prefix"], {})
            frame = int(m["frame"])
            if frame in files:
                raise UnderclothError(f"{folder}: frame {m['frame']} appears twice ({files[frame].name}, {p.name}); "
                                      "keep one file per frame")
            files[frame] = p
    if name in found:
        return found[name]
    if len(found) == 1:
        prefix, files = next(iter(found.items()))
        log.warning("%s: frame files are named '%s.NNNNNN', not after the folder '%s'", folder, prefix, name)
        return files
    if found:
        raise UnderclothError(f"{folder}: frame files with several prefixes ({', '.join(sorted(found))}); "
                              f"name them {name}.<NNNNNN>.ply")
    return {}


def _read_json(path: Path) -> dict:
    try:
        data = json.loads(path.read_text())
    except OSError as exc:
        raise UnderclothError(f"{path}: cannot read the file ({exc.strerror})") from exc
    except json.JSONDecodeError as exc:
        raise UnderclothError(f"{path}: not valid JSON ({exc})") from exc
    if not isinstance(data, dict):
        raise UnderclothError(f"{path}: expected a JSON object")
    return data


def _check_meta(meta: dict, path: Path) -> dict:
    """Check the keys of dataset.json this module reads; other keys are kept as they are."""
    def fail(key, problem):
        raise UnderclothError(f"{path}: key '{key}': {problem}")

    if "kind" in meta and not isinstance(meta["kind"], str):
        fail("kind", "expected a string such as \"buff\" or \"inria\"")
    if "units" in meta and meta["units"] not in UNIT_SCALE:
        fail("units", f"{meta['units']!r} is not one of {', '.join(UNIT_SCALE)}")
    if "fps" in meta and (isinstance(meta["fps"], bool) or not isinstance(meta["fps"], (int, float))
                          or not math.isfinite(meta["fps"]) or meta["fps"] <= 0):
        fail("fps", f"expected a positive number, got {meta['fps']!r}")
    bad = _non_finite(meta)
    if bad:
        fail(bad, "NaN and Infinity are not numbers; give a finite value")
    subjects = meta.get("subjects", {})
    if not isinstance(subjects, dict):
        fail("subjects", "expected an object {\"<subject>\": {\"gender\": ...}}")
    for subject, info in subjects.items():
        if not isinstance(info, dict):
            fail(f"subjects.{subject}", "expected an object such as {\"gender\": \"female\"}")
        if info.get("gender") is not None and info["gender"] not in GENDERS:
            fail(f"subjects.{subject}.gender", f"{info['gender']!r} is not one of {', '.join(GENDERS)}")
    return meta


def _non_finite(value, where: str = "") -> str | None:
    """The key path of the first NaN or infinite number in parsed JSON, or None."""
    if isinstance(value, float) and not math.isfinite(value):
        return where
    items = value.items() if isinstance(value, dict) else enumerate(value) if isinstance(value, list) else ()
    for key, item in items:
        found = _non_finite(item, f"{where}.{key}" if where and isinstance(key, str) else
                            f"{where}[{key}]" if where else str(key))
        if found is not None:
            return found
    return None


def _find_meta(folder: Path, levels: int) -> Path | None:
    """The nearest dataset.json in folder or up to `levels` folders above it."""
    for p in [folder, *folder.parents][:levels + 1]:
        if (p / "dataset.json").is_file():
            return p / "dataset.json"
    return None


class Dataset:
    """A dataset root in the layout, or a single sequence folder (`undercloth fit <sequence dir>`).

    kind, units and fps come from the arguments, else dataset.json, else (kind)
    'buff', (units) inferred from the first scan's size, (fps) the data spec;
    spec, when given, is the data spec already loaded for kind (a worker reopening
    a sequence gets it with the units and reads neither again).
    """

    def __init__(self, root: str | Path, units: str | None = None, kind: str | None = None,
                 fps: float | None = None, spec: dict | None = None):
        path = Path(root).expanduser()
        if not path.is_dir():
            raise UnderclothError(f"{path}: no such dataset folder")
        self.only: tuple[str, str] | None = None
        self._standalone: Path | None = None
        if (path / "sequences").is_dir():
            self.root: Path | None = path
            meta_path = path / "dataset.json" if (path / "dataset.json").is_file() else None
        elif _frame_files(path, path.name):
            in_layout = path.parent.parent.name == "sequences"
            self.root = path.parent.parent.parent if in_layout else None
            self.only = (path.parent.name, path.name)
            self._standalone = None if in_layout else path
            meta_path = _find_meta(path, 3)
        else:
            raise UnderclothError(f"{path}: not a dataset (no sequences/ folder) and not a sequence folder "
                                  "(no <garment>_<action>.<NNNNNN>.ply frames)")
        self.meta_path = meta_path
        self.meta = _check_meta(_read_json(meta_path), meta_path) if meta_path else {}
        self.kind = kind or self.meta.get("kind") or DEFAULT_KIND
        self._units = units or self.meta.get("units")
        self._fps = fps or self.meta.get("fps")
        self._spec = spec
        if meta_path is None:
            log.info("%s: no dataset.json; kind '%s'", path, self.kind)

    def __repr__(self) -> str:
        where = self.root if self.root is not None else self._standalone
        return f"Dataset({str(where)!r}, kind={self.kind!r})"

    @property
    def source(self) -> Path:
        """The path this dataset was opened from (a root, or a standalone sequence folder)."""
        return self._standalone if self._standalone is not None else self.root

    @property
    def spec(self) -> dict:
        """The data spec of this dataset's kind (weights, protocol; see toolkit.specs), loaded once."""
        if self._spec is None:
            self._spec = load_spec(self.kind)
        return self._spec

    @property
    def fps(self) -> float:
        """Frames per second (dataset.json, else the spec)."""
        return float(self._fps if self._fps is not None else self.spec["fps"])

    @property
    def units(self) -> str:
        """Units of the files: given, dataset.json, else inferred (and logged) from the first scan."""
        if self._units is None:
            first = self.sequences()[0]
            path = first.scan_path(first.frames[0])
            self._units = infer_units(read_mesh(path, require_faces=False)[0], path)
        return self._units

    @property
    def scale(self) -> float:
        """Factor from file units to metres."""
        return UNIT_SCALE[self.units]

    @property
    def has_ground_truth(self) -> bool:
        return self.root is not None and (self.root / "ground_truth").is_dir()

    def sequence_dir(self, subject: str, name: str) -> Path:
        """Folder holding the scans of a sequence."""
        if self._standalone is not None:
            return self._standalone
        return self.root / "sequences" / subject / name

    def ground_truth_dir(self, subject: str, name: str | None = None) -> Path | None:
        """ground_truth/<subject>[/<name>] if the dataset has ground truth, else None."""
        if not self.has_ground_truth:
            return None
        d = self.root / "ground_truth" / subject
        return d if name is None else d / name

    @property
    def subjects(self) -> list[str]:
        """Subject ids, sorted (folders under sequences/)."""
        if self.only is not None:
            return [self.only[0]]
        return sorted(p.name for p in (self.root / "sequences").iterdir() if p.is_dir())

    def sequence_names(self, subject: str) -> list[str]:
        """Sequence folder names of a subject, sorted."""
        if self.only is not None:
            return [self.only[1]] if subject == self.only[0] else []
        folder = self.root / "sequences" / subject
        if not folder.is_dir():
            raise UnderclothError(f"{folder}: no such subject; {_choices(subject, self.subjects, 'subjects')}")
        return sorted(p.name for p in folder.iterdir() if p.is_dir())

    def sequence(self, subject: str, name: str) -> "Sequence":
        """One sequence; an error naming the folder when it does not exist or holds no frames."""
        return Sequence(self, subject, name)

    def sequences(self, subject: str | None = None, name: str | None = None) -> list["Sequence"]:
        """All sequences (of one subject, or of every subject; only those named `name`), sorted by subject then
        name. An unknown subject or name is an error listing those there are, with the closest."""
        where = self.root / "sequences" if self.root is not None else self._standalone
        if subject is not None and subject not in self.subjects:
            raise UnderclothError(f"{where}: no subject {subject!r}; {_choices(subject, self.subjects, 'subjects')}")
        subjects = self.subjects if subject is None else [subject]
        names = {s: self.sequence_names(s) for s in subjects}
        seqs = [Sequence(self, s, n) for s in subjects for n in names[s] if name is None or n == name]
        if not seqs and name is not None:
            known = sorted({n for found in names.values() for n in found})
            of = f" of subject {subject}" if subject is not None else ""
            raise UnderclothError(f"{where}: no sequence {name!r}{of}; {_choices(name, known, 'sequences')}")
        if not seqs:
            raise UnderclothError(f"{where}: no sequences found")
        return seqs

    def gender(self, subject: str) -> str | None:
        """'female' | 'male' from dataset.json, else the data spec, else None (unknown)."""
        info = self.meta.get("subjects", {}).get(subject, {})
        if info.get("gender"):
            return info["gender"]
        return (self.spec.get("subjects", {}).get(subject) or {}).get("gender")

    def model_name(self, subject: str) -> str:
        """The shipped body model to fit this subject with: its gender, or 'neutral' when unknown."""
        return self.gender(subject) or "neutral"

    def minimal_body_path(self, subject: str) -> Path | None:
        """ground_truth/<subject>/<subject>_minimal.ply (or .obj) when present."""
        return _mesh_file(self.ground_truth_dir(subject), f"{subject}_minimal")

    def minimal_body(self, subject: str) -> tuple[np.ndarray, np.ndarray] | None:
        """The subject's naked rest-pose body (V (N, 3) metres, F (F, 3)), or None when absent."""
        return _mesh_in_metres(self.minimal_body_path(subject), self.scale)


class Sequence:
    """One sequence `<garment>_<action>` of a subject: frames, lazy scans and ground truth."""

    def __init__(self, dataset: Dataset, subject: str, name: str):
        self.dataset = dataset
        self.subject = subject
        self.name = name
        self.garment, self.action = split_sequence_name(name)
        self.path = dataset.sequence_dir(subject, name)
        if not self.path.is_dir():
            raise UnderclothError(f"{self.path}: no such sequence folder")
        self._files = _frame_files(self.path, name)
        if not self._files:
            raise UnderclothError(f"{self.path}: the sequence folder has no frames "
                                  f"(expected {name}.<NNNNNN>.ply files)")
        self.frames: list[int] = sorted(self._files)
        self._index = {f: i for i, f in enumerate(self.frames)}

    def __repr__(self) -> str:
        return f"Sequence({self.subject}/{self.name}, {len(self.frames)} frames)"

    def __len__(self) -> int:
        return len(self.frames)

    @property
    def fps(self) -> float:
        return self.dataset.fps

    @property
    def units(self) -> str:
        return self.dataset.units

    @property
    def kind(self) -> str:
        return self.dataset.kind

    @property
    def gender(self) -> str | None:
        return self.dataset.gender(self.subject)

    @property
    def gt_dir(self) -> Path | None:
        return self.dataset.ground_truth_dir(self.subject, self.name)

    def frame_index(self, frame: int) -> int:
        """Row of a frame number in per-sequence arrays (markers, init_joints)."""
        if frame not in self._index:
            raise UnderclothError(f"{self.path}: no frame {frame:06d} (frames {self.frames[0]:06d}.."
                                  f"{self.frames[-1]:06d})")
        return self._index[frame]

    def time(self, frame: int) -> float:
        """Time of a frame in seconds: its number / fps."""
        return frame / self.fps

    def frames_every(self, period_s: float) -> list[int]:
        """The first frame of each `period_s`-long window from the first frame (fusion sampling)."""
        return sample_frames(self.frames, self.fps, period_s)

    def scan_path(self, frame: int) -> Path:
        self.frame_index(frame)
        return self._files[frame]

    def load_scan(self, frame: int, clean: bool = False):
        """The frame's `Scan` in metres; with clean, cleaned with the spec's `cleaning:` settings
        (`read_clean_scan`; scan.source_index maps to the file, scan.cleaning counts the removals)."""
        if clean:
            return read_clean_scan(self.scan_path(frame), self.units, self.dataset.spec["cleaning"])[0]
        return read_scan(self.scan_path(frame), units=self.units)

    def scans(self, frames: list[int] | None = None, clean: bool = False):
        """Yield (frame, Scan) lazily, in frame order."""
        for frame in self.frames if frames is None else frames:
            yield frame, self.load_scan(frame, clean=clean)

    def gt_body_path(self, frame: int) -> Path | None:
        self.frame_index(frame)
        return _mesh_file(self.gt_dir, f"{self.name}.{frame:06d}")

    def gt_body(self, frame: int) -> tuple[np.ndarray, np.ndarray] | None:
        """The naked body posed in this frame (V (N, 3) metres, F), or None when absent."""
        return _mesh_in_metres(self.gt_body_path(frame), self.dataset.scale)

    def gt_labels_path(self, frame: int) -> Path | None:
        d = self.gt_dir
        self.frame_index(frame)
        if d is None or not (d / f"labels.{frame:06d}.npy").is_file():
            return None
        return d / f"labels.{frame:06d}.npy"

    def gt_labels(self, frame: int) -> np.ndarray | None:
        """(P,) int64 label per scan vertex of the frame file (0 skin, 1.. garments), or None when absent."""
        path = self.gt_labels_path(frame)
        if path is None:
            return None
        labels = _load_npy(path)
        if labels.ndim != 1 or labels.dtype.kind not in "iu":
            raise UnderclothError(f"{path}: expected a 1-D integer array, got {labels.dtype} {labels.shape}")
        return labels.astype(np.int64)

    def markers(self) -> dict | None:
        """Ground-truth markers {'positions': (F, L, 3) metres with NaN where unseen, 'names': (L,) str},
        one row per frame in order, or None when absent."""
        d = self.gt_dir
        if d is None or not (d / "markers.npz").is_file():
            return None
        path = d / "markers.npz"
        data = _load_npz(path, ("positions", "names"))
        pos = np.asarray(data["positions"], dtype=np.float64)
        names = np.asarray(data["names"]).astype(str)
        if pos.ndim != 3 or pos.shape[2] != 3 or pos.shape[1] != len(names):
            raise UnderclothError(f"{path}: 'positions' must be (frames, {len(names)}, 3), got {pos.shape}")
        self._check_rows(path, pos.shape[0])
        return {"positions": pos * self.dataset.scale, "names": names}

    def init_joints(self) -> np.ndarray | None:
        """Given joint positions for pose initialisation, (F, 24, 3) metres with NaN where unknown, or None."""
        path = self.path / "init_joints.npz"
        if not path.is_file():
            return None
        pos = np.asarray(_load_npz(path, ("positions",))["positions"], dtype=np.float64)
        if pos.ndim != 3 or pos.shape[1:] != (N_JOINTS, 3):
            raise UnderclothError(f"{path}: 'positions' must be (frames, {N_JOINTS}, 3) in SMPL joint order, "
                                  f"got {pos.shape}")
        self._check_rows(path, pos.shape[0])
        return pos * self.dataset.scale

    def _check_rows(self, path: Path, rows: int) -> None:
        if rows != len(self.frames):
            raise UnderclothError(f"{path}: {rows} rows but the sequence has {len(self.frames)} frames; "
                                  "one row per scan frame, in order")


def _choices(word: str, known: list[str], what: str) -> str:
    """The end of an error for an unknown name: the closest known one and the list ('did you mean b? subjects:
    a, b')."""
    close = closest(word, known)
    return (f"did you mean {close}? " if close else "") + f"{what}: {', '.join(known) or 'none'}"


def _mesh_file(folder: Path | None, stem: str) -> Path | None:
    """folder/<stem>.ply or .obj when it exists."""
    if folder is None:
        return None
    return next((folder / f"{stem}{ext}" for ext in (".ply", ".obj") if (folder / f"{stem}{ext}").is_file()), None)


def _mesh_in_metres(path: Path | None, scale: float) -> tuple[np.ndarray, np.ndarray] | None:
    """(V (N, 3) metres, F (F, 3)) of a mesh file, or None for no file."""
    if path is None:
        return None
    V, F = read_mesh(path)
    return V * scale, F


def _load_npy(path: Path) -> np.ndarray:
    try:
        return np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise UnderclothError(f"{path}: cannot read the array ({exc})") from exc


def _load_npz(path: Path, keys: tuple[str, ...]) -> dict:
    try:
        with np.load(path, allow_pickle=False) as data:
            missing = [k for k in keys if k not in data]
            if missing:
                raise UnderclothError(f"{path}: missing array(s) {', '.join(missing)}")
            return {k: data[k] for k in keys}
    except (OSError, ValueError) as exc:
        raise UnderclothError(f"{path}: cannot read the arrays ({exc})") from exc


@dataclass(frozen=True)
class SequenceRef:
    """A picklable handle that reopens a sequence in a worker process with what was decided once for it:
    dataset path, subject, name, the dataset's kind, units and its resolved data spec (a dict, defaults
    filled in), so a worker reads neither the spec nor a scan to infer units again."""

    path: str
    subject: str
    name: str
    kind: str
    units: str
    spec: dict

    @classmethod
    def of(cls, seq: Sequence) -> "SequenceRef":
        """The handle of an open sequence (its dataset's spec loaded and units decided here)."""
        ds = seq.dataset
        return cls(str(Path(ds.source).absolute()), seq.subject, seq.name, ds.kind, ds.units, ds.spec)

    def open(self) -> Sequence:
        return Dataset(self.path, units=self.units, kind=self.kind, spec=self.spec).sequence(self.subject, self.name)


def open_sequence(path: str | Path, units: str | None = None, kind: str | None = None) -> Sequence:
    """The one sequence in a sequence folder (for `undercloth fit <sequence dir>`)."""
    ds = Dataset(path, units=units, kind=kind)
    if ds.only is None:
        seqs = ds.sequences()
        if len(seqs) != 1:
            raise UnderclothError(f"{path}: a dataset with {len(seqs)} sequences; give one sequence folder "
                                  "(<root>/sequences/<subject>/<garment>_<action>)")
        return seqs[0]
    return ds.sequence(*ds.only)
