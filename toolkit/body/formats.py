"""Readers for body model files: the project's npz, smplx-style npz and the official SMPL
`.pkl` (Python-2 chumpy pickles, read without chumpy)."""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from toolkit.body.model import SMPL_JOINT_NAMES, BodyModel
from toolkit.errors import UnderclothError

MODEL_KEYS = ("v_template", "f", "shapedirs", "J_regressor", "weights", "parents", "kintree_table",
              "posedirs", "gender", "joint_names", "source", "licence")
_SPARSE_FORMATS = {"csc_matrix": sp.csc_matrix, "csr_matrix": sp.csr_matrix, "coo_matrix": sp.coo_matrix}


def read_model_file(path: Path) -> BodyModel:
    """Dispatch on the file's suffix; every failure names the file."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".npz", ".pkl"):
        raise UnderclothError(f"{path}: unknown model format '{suffix}'; expected an SMPL .pkl or a .npz")
    try:
        data = _read_npz(path) if suffix == ".npz" else read_smpl_pickle(path)
        return _from_arrays(data, path)
    except UnderclothError:
        raise
    except Exception as exc:  # zip, pickle and array errors from numpy/scipy
        raise UnderclothError(f"{path}: cannot read model file ({type(exc).__name__}: {exc})") from exc


def _read_npz(path: Path) -> dict:
    """The model arrays of an npz; other entries (e.g. smplx's pickled dicts) are not read."""
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files if k in MODEL_KEYS}


class ChumpyArray:
    """Stand-in for chumpy's classes while unpickling: keeps the pickled state; `value` is the array."""

    def __setstate__(self, state):
        self.state = state if isinstance(state, dict) else {"x": state}

    @property
    def value(self) -> np.ndarray:
        if "x" not in self.state:
            raise ValueError("a chumpy expression without a stored value ('x'); save the model's arrays first")
        x = self.state["x"]
        return x.value if isinstance(x, ChumpyArray) else np.asarray(x)


class SparseState:
    """Stand-in for a pickled scipy sparse matrix of any scipy version; `value` rebuilds it."""

    fmt = "csc_matrix"

    def __setstate__(self, state):
        self.state = state

    @property
    def value(self) -> sp.spmatrix:
        s = self.state
        shape = tuple(int(n) for n in s.get("_shape", s.get("shape")))
        if self.fmt == "coo_matrix":
            row, col = s["coords"] if "coords" in s else (s["row"], s["col"])
            return sp.coo_matrix((s["data"], (row, col)), shape=shape)
        return _SPARSE_FORMATS[self.fmt]((s["data"], s["indices"], s["indptr"]), shape=shape)


def _sparse_class(name: str) -> type:
    return type(name, (SparseState,), {"fmt": name})


class _ModelUnpickler(pickle.Unpickler):
    """Maps chumpy classes to `ChumpyArray`, scipy sparse matrices to `SparseState` and
    numpy.core paths of old pickles to the current numpy."""

    def find_class(self, module: str, name: str):
        if module == "chumpy" or module.startswith("chumpy."):
            return ChumpyArray
        if module.startswith("scipy.sparse") and name in _SPARSE_FORMATS:
            return _sparse_class(name)
        if module.startswith("numpy.core"):
            try:
                return super().find_class("numpy._core" + module[len("numpy.core"):], name)
            except (ImportError, AttributeError):
                pass
        return super().find_class(module, name)


def _plain(obj):
    """Replace the unpickling stand-ins by numpy arrays / scipy matrices."""
    if isinstance(obj, (ChumpyArray, SparseState)):
        return obj.value
    return obj


def read_smpl_pickle(path: Path) -> dict:
    """The arrays of an official SMPL `.pkl` (chumpy pickle from Python 2), without chumpy."""
    with open(path, "rb") as fh:
        data = _ModelUnpickler(fh, encoding="latin1").load()
    if not isinstance(data, dict):
        raise UnderclothError(f"{path}: not an SMPL model pickle (holds a {type(data).__name__}, not a dict)")
    data = {str(k): _plain(v) for k, v in data.items() if str(k) in MODEL_KEYS}
    if "gender" not in data:
        data["gender"] = _gender_from_name(path.name)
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


def _from_arrays(data: dict, path: Path) -> BodyModel:
    required = ("v_template", "f", "shapedirs", "J_regressor", "weights")
    missing = [k for k in required if k not in data]
    if missing:
        raise UnderclothError(f"{path}: not a body model, missing arrays {missing}")
    parents = _parents(data, path)
    v_template = np.asarray(data["v_template"])
    names = tuple(str(n) for n in data["joint_names"]) if "joint_names" in data else (
        SMPL_JOINT_NAMES + tuple(f"joint{j}" for j in range(len(SMPL_JOINT_NAMES), len(parents))))[:len(parents)]
    return BodyModel(
        v_template=v_template, f=np.asarray(data["f"]), shapedirs=np.asarray(data["shapedirs"]),
        J_regressor=data["J_regressor"], weights=np.asarray(data["weights"]), parents=parents,
        posedirs=_posedirs(data.get("posedirs"), v_template.shape[0] if v_template.ndim == 2 else 0, path),
        gender=_scalar_str(data, "gender", "neutral"), joint_names=names,
        source=_scalar_str(data, "source", str(path)), licence=_scalar_str(data, "licence"),
        path=str(path),
    )


def model_summary(model: BodyModel) -> dict[str, str]:
    """What `undercloth model info` prints: sizes, pose correctives, gender, source, licence."""
    return {
        "file": model.path,
        "vertices": str(model.n_vertices),
        "faces": str(model.f.shape[0]),
        "joints": f"{model.n_joints} ({', '.join(model.joint_names)})",
        "shape coefficients": str(model.n_betas),
        "pose correctives": "yes" if model.posedirs is not None else "no",
        "gender": model.gender,
        "source": model.source or "unknown",
        "licence": model.licence or "unknown (see the file's own terms)",
    }
