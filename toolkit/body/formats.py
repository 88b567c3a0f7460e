"""Readers for body model files: the project's npz, smplx-style npz and the official SMPL
`.pkl` (Python-2 chumpy pickles, read without chumpy and without running code); each gives the
fields of a `toolkit.body.model.BodyModel` in its layout."""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np

from toolkit.body.smpl_pickle import read_smpl_pickle
from toolkit.errors import UnderclothError

MODEL_KEYS = ("v_template", "f", "shapedirs", "J_regressor", "weights", "parents", "kintree_table",
              "posedirs", "gender", "joint_names", "source", "licence")


def read_model_file(path: Path) -> dict:
    """The BodyModel fields (v_template, f, ..., parents, posedirs (N, 3, P) or None, gender, source,
    licence, joint_names if stored) of a model file, by suffix; every failure names the file."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".npz", ".pkl"):
        raise UnderclothError(f"{path}: unknown model format '{suffix}'; expected an SMPL .pkl or a .npz")
    try:
        data = _read_npz(path) if suffix == ".npz" else read_smpl_pickle(path, MODEL_KEYS)
        if suffix == ".pkl" and "gender" not in data:
            data["gender"] = _gender_from_name(path.name)
        return _fields(data, path)
    except UnderclothError:
        raise
    except Exception as exc:  # zip, pickle and array errors from numpy/scipy
        raise UnderclothError(f"{path}: cannot read model file ({type(exc).__name__}: {exc})") from exc


def _read_npz(path: Path) -> dict:
    """The model arrays of an npz; other entries (e.g. smplx's pickled dicts) are not read."""
    if not zipfile.is_zipfile(path):
        raise UnderclothError(f"{path}: not an npz archive (no zip directory); is it complete?")
    data = {}
    with np.load(path, allow_pickle=False) as z:
        for key in (k for k in z.files if k in MODEL_KEYS):
            try:
                data[key] = z[key]
            except ValueError:  # an object array: reading it would unpickle
                raise UnderclothError(f"{path}: entry '{key}' holds Python objects, not an array; "
                                      "model files must store plain arrays and strings") from None
    return data


def _gender_from_name(name: str) -> str:
    """SMPL's file names carry the gender (basicModel_f_..., SMPL_MALE.pkl)."""
    low = name.lower()
    if "female" in low or "_f_" in low:
        return "female"
    if "male" in low or "_m_" in low:
        return "male"
    return "neutral"


def _scalar_str(data: dict, key: str, default: str = "") -> str:
    if key not in data:
        return default
    v = np.asarray(data[key])
    return str(v.item() if v.ndim == 0 else v.reshape(-1)[0])


def _parents(data: dict, path: Path) -> np.ndarray:
    if "parents" in data:
        return np.asarray(data["parents"]).astype(np.int64).reshape(-1)
    if "kintree_table" in data:
        parents = np.asarray(data["kintree_table"])[0].astype(np.int64)
        parents[0] = -1  # SMPL stores the root's parent as 2**32 - 1
        return parents
    raise UnderclothError(f"{path}: missing kinematic tree ('parents' or 'kintree_table')")


def _posedirs(posedirs, n_vertices: int, path: Path) -> np.ndarray | None:
    """posedirs as (N, 3, P) from SMPL's (N, 3, P) or smplx's flattened (P, 3N) / (3N, P)."""
    if posedirs is None:
        return None
    posedirs = np.asarray(posedirs)
    if posedirs.ndim == 3:
        return posedirs
    if posedirs.ndim == 2 and posedirs.shape[1] == 3 * n_vertices:
        return posedirs.reshape(posedirs.shape[0], n_vertices, 3).transpose(1, 2, 0)
    if posedirs.ndim == 2 and posedirs.shape[0] == 3 * n_vertices:
        return posedirs.reshape(n_vertices, 3, posedirs.shape[1])
    raise UnderclothError(f"{path}: posedirs of shape {posedirs.shape} fits no layout for {n_vertices} vertices")


def _fields(data: dict, path: Path) -> dict:
    required = ("v_template", "f", "shapedirs", "J_regressor", "weights")
    missing = [k for k in required if k not in data]
    if missing:
        raise UnderclothError(f"{path}: not a body model, missing arrays {missing}")
    v_template = np.asarray(data["v_template"])
    fields = dict(
        v_template=v_template, f=np.asarray(data["f"]), shapedirs=np.asarray(data["shapedirs"]),
        J_regressor=data["J_regressor"], weights=np.asarray(data["weights"]), parents=_parents(data, path),
        posedirs=_posedirs(data.get("posedirs"), v_template.shape[0] if v_template.ndim == 2 else 0, path),
        gender=_scalar_str(data, "gender", "neutral"), source=_scalar_str(data, "source", str(path)),
        licence=_scalar_str(data, "licence"),
    )
    if "joint_names" in data:
        fields["joint_names"] = tuple(str(n) for n in np.asarray(data["joint_names"]).reshape(-1))
    return fields
